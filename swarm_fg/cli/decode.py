"""``swarm-fg decode RAW``: decode a raw gateway byte stream (.bin) or a log's raw serial channel (.mcap).

Prints frame and error counts (``frames``, ``crc_errors``, ``bytes_skipped``,
``sequence_gaps``, ``resyncs``, frames per type and source); with a robot registry (or the
log's own configuration) also what the stream converts to (scans, detections, odometry).
When bytes gave no frame at all, a warning on stderr says whether the other protocol decodes
them. Exit code 0 whenever the input was read (the counts are the answer, even all zero);
2 for an input that cannot be read.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

__all__ = ["register", "run", "decode_bytes"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("decode", help="decode a raw gateway byte stream and count frames and errors", description=__doc__)
    p.add_argument("input", help="raw bytes as read from the gateway (.bin), or a swarm_fg log (.mcap) with /raw_serial")
    p.add_argument("--protocol", choices=("legacy", "v2"), default=None,
                   help="framing of the stream (default: v2 for .bin, the recorded protocol for .mcap)")
    p.add_argument("--registry", default=None, help="robots TOML file: also convert to events and count them")
    p.add_argument("--json", action="store_true", help="print the counts as one JSON object")
    p.add_argument("--list", action="store_true", help="also print one line per decoded frame")
    p.set_defaults(func=run)


def _frame_line(f: Any, protocol: str) -> tuple[str, int, str]:
    """(type name, source, one-line description) of a decoded frame."""
    if protocol == "v2":
        from ..protocol import v2

        try:
            name = v2.MsgType(f.type).name
        except ValueError:
            name = f"0x{f.type:02x}"
        msg = v2.parse_message(f)
        return name, f.src, f"seq {f.seq} t_us {f.t_us} {msg!r}"
    from ..protocol import legacy

    if isinstance(f, legacy.TargetList):
        return "TARGET_LIST", f.sender, f"{len(f.occupied)} targets {f.occupied!r}"
    if isinstance(f, legacy.ReplyFrame):
        try:
            cmd = legacy.Cmd(f.cmd).name
        except ValueError:
            cmd = f"0x{f.cmd:02x}"
        return f"REPLY_{cmd}", f.sender, f"{len(f.payload)} bytes"
    return "STATUS", f.sender, repr(f)


def decode_bytes(chunks: list[tuple[float, bytes]], protocol: str, config: Any = None, listing: bool = False) -> dict[str, Any]:
    """Counts for a stream given as (host time s, bytes) chunks; ``config`` adds conversion counts."""
    from ..core.progress import progress
    from ..protocol import legacy, v2
    from ..protocol.stream import StreamConverter

    dec: Any = v2.V2Decoder() if protocol == "v2" else legacy.LegacyDecoder()
    conv = StreamConverter(config, protocol) if config is not None else None
    by_type: dict[str, int] = {}
    by_source: dict[str, int] = {}
    lines: list[str] = []
    n_bytes = 0
    for t, data in progress(chunks, total=len(chunks), desc="decode", unit="chunk"):
        n_bytes += len(data)
        for f in dec.feed(data):
            name, src, text = _frame_line(f, protocol)
            by_type[name] = by_type.get(name, 0) + 1
            by_source[str(src)] = by_source.get(str(src), 0) + 1
            if listing:
                lines.append(f"{t:10.4f}  {name:<12} src {src:<3} {text}")
        if conv is not None:
            conv.feed(data, t)
    s = dec.stats
    out: dict[str, Any] = {"protocol": protocol, "bytes": n_bytes}
    out.update({k: v for k, v in s.items() if k != "buffered_bytes"})
    out["trailing_bytes"] = s.get("buffered_bytes", 0)
    out["by_type"] = by_type
    out["by_source"] = by_source
    if conv is not None:
        cs = conv.stats
        out["events"] = {k: cs[k] for k in ("scans", "detections", "odometry", "unknown_robots", "unknown_bins", "dropped_detections")}
    if listing:
        out["frame_list"] = lines
    return out


def _chunks_from_file(path: Path, protocol: str | None) -> tuple[list[tuple[float, bytes]], str, Any]:
    from ..core.errors import InputError

    from ._paths import input_file

    input_file(path, "the input")
    if path.suffix == ".mcap":
        from ..io.log import read_log

        log = read_log(path)
        rx = [r for r in log.raw_serial if r.direction == "rx"]
        if not rx:
            raise InputError(f"{path} has no raw serial bytes (/raw_serial) to decode")
        proto = protocol or rx[0].protocol
        return [(r.t, r.data) for r in rx], proto, log.config
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    step = 4096
    return [(0.0, data[i : i + step]) for i in range(0, len(data), step)], protocol or "v2", None


def _no_frames_hint(path: Path, chunks: list[tuple[float, bytes]], protocol: str) -> None:
    """Say on stderr that a non-empty stream gave no frame, and whether the other protocol
    decodes it (a wrong --protocol is the usual cause)."""
    import sys

    other = "legacy" if protocol == "v2" else "v2"
    n_other = decode_bytes(chunks, other)["frames"]
    hint = (f"it decodes as {other} ({n_other} frames): try --protocol {other}" if n_other
            else f"nor as {other}: not a gateway capture?")
    print(f"swarm-fg decode: warning: no {protocol} frames in the {sum(len(d) for _, d in chunks)} bytes of {path}; "
          f"{hint}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    path = Path(args.input)
    chunks, protocol, config = _chunks_from_file(path, args.protocol)
    if args.registry:
        from ..io.serial_transport import load_registry
        from ._paths import input_file

        input_file(args.registry, "--registry")

        config = load_registry(args.registry)
    if config is not None and not config.robots:
        config = None
    out = decode_bytes(chunks, protocol, config, listing=args.list)
    if out["bytes"] and not out["frames"]:
        _no_frames_hint(path, chunks, protocol)
    out = {"input": str(path), **out}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for line in out.pop("frame_list", []):
        print(line)
    print(f"{path}: {out['bytes']} bytes, protocol {protocol}")
    print(f"  frames          {out['frames']}")
    print(f"  crc_errors      {out['crc_errors']}")
    print(f"  bytes_skipped   {out['bytes_skipped']}")
    print(f"  resyncs         {out['resyncs']}")
    print(f"  sequence_gaps   {out['sequence_gaps']}")
    print("  by type         " + ", ".join(f"{k} {v}" for k, v in sorted(out["by_type"].items())))
    print("  by source       " + ", ".join(f"{k}: {v}" for k, v in sorted(out["by_source"].items(), key=lambda kv: int(kv[0]))))
    if "events" in out:
        print("  events          " + ", ".join(f"{k} {v}" for k, v in out["events"].items()))
    return 0
