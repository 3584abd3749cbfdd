"""Decoding a raw gateway byte stream: frame and error counts, frames per type and source, and with
a robot registry what the stream converts to (``swarm-fg decode``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["decode_bytes", "chunks_from_file"]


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


def decode_bytes(
    chunks: list[tuple[float, bytes]], protocol: str, config: Any = None, listing: bool = False
) -> dict[str, Any]:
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
        out["events"] = {
            k: cs[k]
            for k in ("scans", "detections", "odometry", "unknown_robots", "unknown_bins", "dropped_detections")
        }
    if listing:
        out["frame_list"] = lines
    return out


def chunks_from_file(path: Path, protocol: str | None) -> tuple[list[tuple[float, bytes]], str, Any]:
    """(host time s, bytes) chunks of a raw capture (.bin) or of a log's ``/raw_serial`` rx bytes (.mcap),
    the protocol (``protocol``, else the log's, else v2) and the log's configuration (None for .bin)."""
    from ..core.errors import InputError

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
