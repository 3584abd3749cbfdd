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

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "decode", help="decode a raw gateway byte stream and count frames and errors", description=__doc__
    )
    p.add_argument(
        "input", help="raw bytes as read from the gateway (.bin), or a swarm_fg log (.mcap) with /raw_serial"
    )
    p.add_argument(
        "--protocol",
        choices=("legacy", "v2"),
        default=None,
        help="framing of the stream (default: v2 for .bin, the recorded protocol for .mcap)",
    )
    p.add_argument("--registry", default=None, help="robots TOML file: also convert to events and count them")
    p.add_argument("--json", action="store_true", help="print the counts as one JSON object")
    p.add_argument("--list", action="store_true", help="also print one line per decoded frame")
    p.set_defaults(func=run)


def _no_frames_hint(path: Path, chunks: list[tuple[float, bytes]], protocol: str) -> None:
    """Say on stderr that a non-empty stream gave no frame, and whether the other protocol
    decodes it (a wrong --protocol is the usual cause)."""
    import sys

    from ..app.decode import decode_bytes

    other = "legacy" if protocol == "v2" else "v2"
    n_other = decode_bytes(chunks, other)["frames"]
    hint = (
        f"it decodes as {other} ({n_other} frames): try --protocol {other}"
        if n_other
        else f"nor as {other}: not a gateway capture?"
    )
    print(
        f"swarm-fg decode: warning: no {protocol} frames in the {sum(len(d) for _, d in chunks)} bytes of {path}; "
        f"{hint}",
        file=sys.stderr,
    )


def run(args: argparse.Namespace) -> int:
    from ..app.decode import chunks_from_file, decode_bytes
    from ._paths import input_file

    path = Path(args.input)
    input_file(path, "the input")
    chunks, protocol, config = chunks_from_file(path, args.protocol)
    if args.registry:
        from ..io.serial_transport import load_registry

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
    print(
        "  by source       "
        + ", ".join(f"{k}: {v}" for k, v in sorted(out["by_source"].items(), key=lambda kv: int(kv[0])))
    )
    if "events" in out:
        print("  events          " + ", ".join(f"{k} {v}" for k, v in out["events"].items()))
    return 0
