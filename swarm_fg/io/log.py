"""Recorded runs as MCAP files with JSON-schema'd JSON channels.

Channels (topic -> schema):

* ``/config`` -> ``swarm_fg.RunConfig`` (one message at the start)
* ``/raw_serial`` -> ``swarm_fg.RawSerial`` (bytes base64-encoded, before decoding)
* ``/odometry`` -> ``swarm_fg.Odometry``
* ``/scans`` -> ``swarm_fg.Scan`` (detections nested, each with its own time)
* ``/ground_truth`` -> ``swarm_fg.GroundTruth``
* ``/commands`` -> ``swarm_fg.Command``
* ``/estimates/<method>`` -> ``swarm_fg.PoseEstimate``
* ``/odometry_blocks`` -> ``swarm_fg.OdometryBlock`` and ``/ground_truth_blocks`` ->
  ``swarm_fg.GroundTruthBlock`` (only from a writer made with ``blocks=True``): many events of
  one robot per message, each field a column of little-endian float64 values, base64-encoded
  (``seq`` is int64: the writer's running event number, which orders events with equal times
  exactly as a per-event log would). This keeps high-rate streams (MRCLAM: ~600k events) fast
  to write and read; :func:`read_log` returns the same events either way.

Channels whose schema name starts with ``foxglove.`` or ``swarm_fg.viz.`` (visualisation:
``/scene``, ``/status``) are skipped by the reader; any other unknown schema is an error. A
file whose writer died (no summary, a partial last chunk) is read up to its last complete
record; a damaged chunk is skipped whole and reading goes on at the next intact one;
:class:`Recovery` says what was lost and where.
A block writer that is killed also loses its open blocks (at most ``block_span_s`` of odometry
and ground truth per robot).

Every message carries the writer's running event number in the MCAP ``sequence`` field; the
reader sorts each stream by (time, sequence), so ties keep the order they were written in.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import repeat
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from ..core.errors import InputError, LogFormatError, SwarmFGError
from ..core.events import (
    Command,
    Detection,
    Event,
    GroundTruth,
    Odometry,
    PoseEstimate,
    RawSerial,
    RunConfig,
    Scan,
    merge_events,
)
from .mcap_recovery import DataScan, Gap, Summary, read_summary, summary_expected

__all__ = ["LogWriter", "LazyEvents", "RunLog", "Recovery", "read_log", "write_log", "write_run", "MCAP_MAGIC"]

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
_PASSTHROUGH_PREFIXES = ("foxglove.", "swarm_fg.viz.")  # visualisation channels (swarm_fg.viz.foxglove_stream)

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_OPT_NUM = {"type": ["number", "null"]}
_OPT_INT = {"type": ["integer", "null"]}
_STR = {"type": "string"}


def _object(name: str, props: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {"title": name, "type": "object", "properties": props, "required": required}


_DETECTION_SCHEMA = _object(
    "swarm_fg.Detection",
    {"t": _NUM, "range_m": _NUM, "bearing_rad": _NUM, "target": _OPT_INT, "bin": _OPT_INT,
     "magnitude": _OPT_NUM, "quality": _OPT_NUM},
    ["t", "range_m", "bearing_rad", "target"],
)

SCHEMAS: dict[str, dict[str, Any]] = {
    "swarm_fg.RunConfig": _object(
        "swarm_fg.RunConfig",
        {"robots": {"type": "array"}, "landmarks": {"type": "array"}, "source": _STR,
         "scenario": {"type": ["string", "null"]}, "seed": _OPT_INT, "duration_s": _OPT_NUM,
         "params": {"type": "object"}},
        ["robots"],
    ),
    "swarm_fg.Odometry": _object(
        "swarm_fg.Odometry",
        {"t": _NUM, "robot": _INT, "v_mps": _NUM, "omega_radps": _NUM, "v_left_mps": _OPT_NUM, "v_right_mps": _OPT_NUM},
        ["t", "robot", "v_mps", "omega_radps"],
    ),
    "swarm_fg.Scan": _object(
        "swarm_fg.Scan",
        {"t": _NUM, "robot": _INT, "t_start": _OPT_NUM, "detections": {"type": "array", "items": _DETECTION_SCHEMA}},
        ["t", "robot", "detections"],
    ),
    "swarm_fg.GroundTruth": _object(
        "swarm_fg.GroundTruth",
        {"t": _NUM, "robot": _INT, "x_m": _NUM, "y_m": _NUM, "theta_rad": _NUM},
        ["t", "robot", "x_m", "y_m", "theta_rad"],
    ),
    "swarm_fg.Command": _object(
        "swarm_fg.Command",
        {"t": _NUM, "robot": _INT, "name": _STR, "right_speed": _INT, "left_speed": _INT},
        ["t", "robot", "name"],
    ),
    "swarm_fg.RawSerial": _object(
        "swarm_fg.RawSerial",
        {"t": _NUM, "data_base64": _STR, "direction": _STR, "protocol": _STR},
        ["t", "data_base64"],
    ),
    "swarm_fg.PoseEstimate": _object(
        "swarm_fg.PoseEstimate",
        {"t": _NUM, "robot": _INT, "x_m": _NUM, "y_m": _NUM, "theta_rad": _NUM, "method": _STR,
         "cov": {"type": "array", "items": _NUM}},
        ["t", "robot", "x_m", "y_m", "theta_rad", "method"],
    ),
}

_B64 = {"type": "string", "contentEncoding": "base64"}


def _block_schema(name: str, columns: dict[str, str], optional: tuple[str, ...] = ()) -> dict[str, Any]:
    props: dict[str, Any] = {"robot": _INT, "n": {"type": "integer", "description": "number of events"}}
    for col, what in columns.items():
        props[col] = dict(_B64, description=f"{what}: n little-endian float64, base64")
    props["seq"] = dict(_B64, description="writer's event numbers: n little-endian int64, base64")
    required = ["robot", "n", *[c for c in columns if c not in optional], "seq"]
    return _object(name, props, required)


SCHEMAS["swarm_fg.OdometryBlock"] = _block_schema(
    "swarm_fg.OdometryBlock",
    {"t": "start of validity, s", "v_mps": "forward speed, m/s", "omega_radps": "yaw rate, rad/s CCW",
     "v_left_mps": "left wheel speed, m/s (absent when unknown)", "v_right_mps": "right wheel speed, m/s (absent when unknown)"},
    optional=("v_left_mps", "v_right_mps"),
)
SCHEMAS["swarm_fg.GroundTruthBlock"] = _block_schema(
    "swarm_fg.GroundTruthBlock",
    {"t": "time, s", "x_m": "world x, m", "y_m": "world y, m", "theta_rad": "heading, rad CCW"},
)

_LE = sys.byteorder == "little"


def _b64_array(values: list[float] | list[int], dtype: str) -> str:
    return base64.b64encode(np.asarray(values, dtype=dtype).tobytes()).decode("ascii")


def _array_b64(text: str, dtype: str, n: int) -> np.ndarray:
    a = np.frombuffer(base64.b64decode(text), dtype=dtype)
    if a.shape != (n,):
        raise ValueError(f"block column holds {a.size} values, expected {n}")
    return a


_TOPIC_OF_TYPE = {
    Odometry: ("/odometry", "swarm_fg.Odometry"),
    Scan: ("/scans", "swarm_fg.Scan"),
    GroundTruth: ("/ground_truth", "swarm_fg.GroundTruth"),
    Command: ("/commands", "swarm_fg.Command"),
    RawSerial: ("/raw_serial", "swarm_fg.RawSerial"),
}


def _detection_dict(d: Detection) -> dict[str, Any]:
    return {"t": d.t, "range_m": d.range_m, "bearing_rad": d.bearing_rad, "target": d.target, "bin": d.bin,
            "magnitude": d.magnitude, "quality": d.quality}


def _encode(event: Event) -> dict[str, Any]:
    if isinstance(event, Odometry):
        return {"t": event.t, "robot": event.robot, "v_mps": event.v_mps, "omega_radps": event.omega_radps,
                "v_left_mps": event.v_left_mps, "v_right_mps": event.v_right_mps}
    if isinstance(event, GroundTruth):
        return {"t": event.t, "robot": event.robot, "x_m": event.x_m, "y_m": event.y_m, "theta_rad": event.theta_rad}
    if isinstance(event, RawSerial):
        return {"t": event.t, "data_base64": base64.b64encode(event.data).decode("ascii"),
                "direction": event.direction, "protocol": event.protocol}
    if isinstance(event, Scan):
        return {"t": event.t, "robot": event.robot, "t_start": event.t_start,
                "detections": [_detection_dict(d) for d in event.detections]}
    if isinstance(event, PoseEstimate):  # (a batch writes thousands: asdict's deep copy was most of the write)
        return {"t": event.t, "robot": event.robot, "x_m": event.x_m, "y_m": event.y_m, "theta_rad": event.theta_rad,
                "method": event.method, "cov": list(event.cov)}
    return dataclasses.asdict(event)


def _decode(schema: str, d: dict[str, Any]) -> Event:
    if schema == "swarm_fg.Odometry":
        return Odometry(**d)
    if schema == "swarm_fg.Scan":
        return Scan(d["t"], d["robot"], tuple(Detection(**x) for x in d["detections"]), d.get("t_start"))
    if schema == "swarm_fg.GroundTruth":
        return GroundTruth(**d)
    if schema == "swarm_fg.Command":
        return Command(**d)
    if schema == "swarm_fg.RawSerial":
        return RawSerial(d["t"], base64.b64decode(d["data_base64"]), d.get("direction", "rx"), d.get("protocol", "legacy"))
    if schema == "swarm_fg.PoseEstimate":
        return PoseEstimate(d["t"], d["robot"], d["x_m"], d["y_m"], d["theta_rad"], d["method"], tuple(d.get("cov", ())))
    raise LogFormatError(f"unknown schema {schema!r}")


#: largest MCAP log time (u64 ns)
_MAX_LOG_TIME_NS = 2**64 - 1


def _log_time_ns(t: float) -> int:
    """MCAP log time of an event at ``t`` s: ns, clamped to the u64 range (the payload keeps ``t`` exactly).
    Raises InputError for a time that is not a finite number."""
    if not math.isfinite(t):
        raise InputError(f"cannot log an event at time {t!r}: event times must be finite seconds")
    return min(_MAX_LOG_TIME_NS, max(0, int(round(t * 1e9))))


class LogWriter:
    """Writes one run into an MCAP file as events arrive.

    Chunks are small (``chunk_size`` bytes) and flushed to the OS as soon as they are written,
    and the chunk being filled is closed once ``flush_interval_s`` seconds (wall clock) have
    passed since the last one, and right after the ``/config`` message: a writer that is killed
    loses at most that long of a slow stream (an estimates-only live log never fills a chunk).
    Use as a context manager.

    With ``blocks=True`` odometry and ground truth are gathered per robot into block messages
    (``/odometry_blocks``, ``/ground_truth_blocks``), each closed after ``block_span_s`` seconds
    of data or ``block_max`` events, and at :meth:`close`; a killed writer then also loses the
    open blocks. Other events are written one per message either way.

    The log is written to ``PATH.partial`` and renamed onto ``path`` by :meth:`close`
    (:class:`swarm_fg.core.atomic.AtomicOutput`: locked against a second writer, an existing file
    that is not a swarm_fg log refused); a killed writer leaves ``PATH.partial``, which
    :func:`read_log` reads. Leaving the ``with`` block by an exception throws the file away (the
    old ``path`` is kept), or, with ``live=True`` (a recording that cannot be made again), keeps
    it finished as ``PATH.partial``. ``close(discard=True)`` throws it away.
    """

    def __init__(self, path: str | os.PathLike[str], config: RunConfig, chunk_size: int = 64 * 1024,
                 blocks: bool = False, block_span_s: float = 1.0, block_max: int = 4096,
                 flush_interval_s: float = 2.0, live: bool = False) -> None:
        from mcap.writer import CompressionType, Writer

        from ..core.atomic import AtomicOutput

        self.path = Path(path)
        self.live = live
        self._closed = True
        self._file = AtomicOutput(self.path, "mcap")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._closed = False
        try:
            self._writer.start(profile="", library="swarm_fg")
        except BaseException:
            self.close(discard=True)
            raise
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._seq = 0
        self._last_flush = time.monotonic()
        self.blocks = blocks
        self.block_span_s = float(block_span_s)
        self.block_max = int(block_max)
        #: open blocks: (kind, robot, has_wheels) -> rows (t, *fields, seq)
        self._open: dict[tuple[str, int, bool], list[tuple]] = {}
        self.messages_written = 0  #: MCAP messages written so far (a block counts once)
        self.events_written = 0  #: events accepted so far (incl. those in open blocks)
        self.flush_interval_s = float(flush_interval_s)
        try:
            self._write_json("/config", "swarm_fg.RunConfig", config.to_dict(), 0.0)
            self._flush_chunk()
        except BaseException:
            self.close(discard=True)
            raise

    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channel_ids.get(topic)
        if cid is None:
            sid = self._schema_ids.get(schema)
            if sid is None:
                sid = self._writer.register_schema(schema, "jsonschema", json.dumps(SCHEMAS[schema]).encode())
                self._schema_ids[schema] = sid
            cid = self._writer.register_channel(topic, "json", sid)
            self._channel_ids[topic] = cid
        return cid

    def _write_json(self, topic: str, schema: str, payload: dict[str, Any], t: float, seq: int | None = None) -> None:
        t_ns = _log_time_ns(t)
        if seq is None:
            seq = self._seq
            self._seq += 1
        self._writer.add_message(self._channel(topic, schema), t_ns, json.dumps(payload, separators=(",", ":")).encode(),
                                 t_ns, seq & 0xFFFFFFFF)
        self._file.flush()  # a no-op unless a chunk was just completed
        self.messages_written += 1
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush_chunk()

    def _flush_chunk(self) -> None:
        """Close the chunk being filled (if it holds a message) and hand everything to the OS."""
        self._writer.flush()
        self._file.flush()
        self._last_flush = time.monotonic()

    def write(self, event: Event) -> None:
        """Append one event (any :data:`~swarm_fg.core.events.Event`)."""
        self.events_written += 1
        if isinstance(event, PoseEstimate):
            self._write_json(f"/estimates/{event.method}", "swarm_fg.PoseEstimate", _encode(event), event.t)
            return
        if self.blocks:
            if isinstance(event, Odometry) and (event.v_left_mps is None) == (event.v_right_mps is None):
                # (a block holds both wheel speeds or neither: one alone goes out as a per-event message)
                wheels = event.v_left_mps is not None
                row = ((event.t, event.v_mps, event.omega_radps, event.v_left_mps, event.v_right_mps, self._seq) if wheels
                       else (event.t, event.v_mps, event.omega_radps, self._seq))
                self._add_row(("odometry", event.robot, wheels), row)
                return
            if isinstance(event, GroundTruth):
                self._add_row(("ground_truth", event.robot, False),
                              (event.t, event.x_m, event.y_m, event.theta_rad, self._seq))
                return
        topic, schema = _TOPIC_OF_TYPE[type(event)]
        self._write_json(topic, schema, _encode(event), event.t)

    def _add_row(self, key: tuple[str, int, bool], row: tuple) -> None:
        self._seq += 1
        rows = self._open.get(key)
        if rows is None:
            self._open[key] = [row]
            return
        rows.append(row)
        if len(rows) >= self.block_max or row[0] - rows[0][0] >= self.block_span_s:
            self._flush_block(key)

    def _flush_block(self, key: tuple[str, int, bool]) -> None:
        rows = self._open.pop(key, None)
        if not rows:
            return
        kind, robot, _ = key
        cols = list(zip(*rows))
        self._write_block(kind, robot, cols[:-1], cols[-1])

    def _write_block(self, kind: str, robot: int, columns: Sequence, seq: Sequence[int]) -> None:
        """One block message of ``kind`` ("odometry" / "ground_truth"): ``columns`` in
        ``_BLOCK_FIELDS[kind]`` order (the optional wheel speeds may be left off), each (n,);
        ``seq`` (n,) the events' running numbers (the message takes the first)."""
        topic, schema = _BLOCK_TOPIC[kind]
        payload: dict[str, Any] = {"robot": int(robot), "n": len(seq)}
        for name, col in zip(_BLOCK_FIELDS[kind], columns):
            payload[name] = _b64_array(col, "<f8")
        payload["seq"] = _b64_array(seq, "<i8")
        self._write_json(topic, schema, payload, float(np.min(columns[0])), seq=int(seq[0]))

    def _write_numbered(self, item: Event | tuple, seq: int | np.ndarray) -> None:
        """For :func:`write_run`: one event with its given running number ``seq``, or a block
        ``(kind, robot, columns)`` with its events' numbers ``seq`` (n,); keeps the counters."""
        if isinstance(item, tuple):
            kind, robot, columns = item
            self._write_block(kind, robot, columns, seq)
            self.events_written += len(seq)
            last = int(seq[-1])
        else:
            topic, schema = _TOPIC_OF_TYPE[type(item)]
            self._write_json(topic, schema, _encode(item), item.t, seq=int(seq))
            self.events_written += 1
            last = int(seq)
        self._seq = max(self._seq, last + 1)

    def flush_blocks(self) -> None:
        """Write every open block now (in the order their first events arrived)."""
        for key in sorted(self._open, key=lambda k: self._open[k][0][-1]):
            self._flush_block(key)

    def write_all(self, events: Iterator[Event] | list[Event]) -> None:
        """Append many events."""
        for e in events:
            self.write(e)

    def write_raw_channel(self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
                          message_encoding: str, data: bytes, t: float) -> None:
        """Append a message on a channel with a foreign schema (e.g. ``foxglove.SceneUpdate``)."""
        cid = self._channel_ids.get(topic)
        if cid is None:
            sid = self._schema_ids.get(schema_name)
            if sid is None:
                sid = self._writer.register_schema(schema_name, schema_encoding, schema_data)
                self._schema_ids[schema_name] = sid
            cid = self._writer.register_channel(topic, message_encoding, sid)
            self._channel_ids[topic] = cid
        t_ns = _log_time_ns(t)
        self._writer.add_message(cid, t_ns, data, t_ns, self._seq & 0xFFFFFFFF)
        self._seq += 1
        self._file.flush()
        self.messages_written += 1
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush_chunk()

    def close(self, discard: bool = False, keep_partial: bool = False) -> None:
        """Finish the file (open blocks, summary and footer) and rename it onto the target; with
        ``discard`` remove it instead, with ``keep_partial`` leave it finished as ``PATH.partial``.
        Safe to call twice; a write error discards the file."""
        if self._closed:
            return
        self._closed = True
        if discard:
            self._file.discard()
            return
        try:
            self.flush_blocks()
            self._writer.finish()
        except BaseException:
            self._file.keep() if keep_partial else self._file.discard()
            raise
        self._file.keep() if keep_partial else self._file.commit()

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.close(discard=not self.live, keep_partial=self.live)


@dataclass
class Recovery:
    """How completely a log was read, and where data was lost (byte offsets, log times in s)."""

    complete: bool  #: True when the file ended with a valid footer and nothing in it was damaged
    messages: int  #: messages recovered
    bytes_read: int  #: bytes up to the end of the last record read
    bytes_total: int  #: size of the file
    reason: str = ""  #: why reading stopped early, or the first damaged record's fault
    damaged_chunks: int = 0  #: chunks known to be skipped whole: framing, compression or checksum failed
    damaged_bytes: int = 0  #: bytes of the data section in the gaps
    truncated: bool = False  #: the data section is cut short (no DataEnd record: the writer died, or the file was cut)
    gaps: list[Gap] = field(default_factory=list)  #: unreadable stretches of the file, in file order
    messages_lost: int | None = None  #: messages in the summary's statistics not read; None when unknown
    summary_damaged: bool = False  #: the summary section or footer is damaged (the data section is read without it)
    end_s: float | None = None  #: log time of the last message read, s

    @property
    def data_gaps(self) -> list[Gap]:
        """The gaps inside the data section (the ones that can hold messages)."""
        return [g for g in self.gaps if not g.in_summary]

    @property
    def seconds_lost(self) -> float | None:
        """Log time spanned by the data gaps, s; None when a gap's span is unknown."""
        spans = [g.lost_s for g in self.data_gaps]
        return None if None in spans else float(sum(spans))  # type: ignore[arg-type]

    def describe(self) -> str:
        """One line for users."""
        if self.complete:
            return f"{self.messages} messages"
        parts = [self._describe_gaps()] if self.data_gaps else []
        if self.summary_damaged or any(g.in_summary for g in self.gaps):
            parts.append("summary section damaged" + ("" if parts or self.truncated else ", every chunk read"))
        lost = f" ({self.messages_lost:,} lost)" if self.messages_lost else ""
        why = f" ({self.reason})" if self.reason else ""
        if self.truncated:
            end = f", up to {self.end_s:.1f} s" if self.end_s is not None else ""
            also = f"; {'; '.join(parts)}" if parts else ""
            return (f"truncated log: recovered {self.messages:,} messages{end} from the first {self.bytes_read:,} of "
                    f"{self.bytes_total:,} bytes{also}{why}")
        parts = parts or ["every chunk read"]
        return f"damaged log: {'; '.join(parts)}; {self.messages:,} messages recovered{lost}{why}"

    def _describe_gaps(self) -> str:
        """"N damaged chunks (bytes at offset, ...) skipped, about T s of data lost (spans)"."""
        gaps = self.data_gaps
        where = ", ".join(f"{g.length:,} bytes at {g.start}" for g in gaps[:3]) + (", ..." if len(gaps) > 3 else "")
        if any(g.chunks is None for g in gaps) or not self.damaged_chunks:
            what = f"{len(gaps)} damaged region{'s' if len(gaps) != 1 else ''}"
        else:
            what = f"{self.damaged_chunks} damaged chunk{'s' if self.damaged_chunks != 1 else ''}"
        lost = self.seconds_lost
        if lost == 0.0 and all(g.chunks == 0 for g in gaps):
            time_lost = "no data lost"
        else:
            spans = [f"{g.t_before_s:.1f}-{g.t_after_s:.1f} s" for g in gaps[:3]
                     if g.t_before_s is not None and g.t_after_s is not None]
            amount = f"about {lost:.1f} s of data lost" if lost is not None else "an unknown time of data lost"
            time_lost = amount + (f" ({', '.join(spans)})" if spans else "")
        return f"{what} ({where}) skipped, {time_lost}"


class LazyEvents(Sequence):
    """A time-ordered event list of known length whose events are created on first use.

    A reader that has a stream as columns already (an MRCLAM folder: ~600k odometry and truth
    rows) hands the estimators :meth:`RunLog.odometry_by_robot` directly; creating the event
    objects too would cost more than the batch's own odometry integration, so they wait until
    something iterates or indexes the stream. ``len()`` and truth tests never build them.
    """

    def __init__(self, length: int, build: Callable[[], list[Event]],
                 columns: dict[str, np.ndarray] | None = None) -> None:
        self._length = int(length)
        self._build: Callable[[], list[Event]] | None = build
        self._events: list[Event] | None = None
        #: the same events as columns in stream order, when the reader had them (odometry: ``t``,
        #: ``robot``, ``v_mps``, ``omega_radps``; ground truth: ``t``, ``robot``, ``x_m``, ``y_m``,
        #: ``theta_rad``; each (N,)): :func:`write_run` writes blocks from them without the events
        self.columns = columns

    def _materialised(self) -> list[Event]:
        if self._events is None:
            assert self._build is not None
            self._events, self._build = self._build(), None
            if len(self._events) != self._length:
                raise AssertionError(f"LazyEvents built {len(self._events)} events, announced {self._length}")
        return self._events

    def __len__(self) -> int:
        return self._length

    def __getitem__(self, index):
        return self._materialised()[index]

    def __iter__(self) -> Iterator[Event]:
        return iter(self._materialised())

    def __eq__(self, other: object) -> bool:
        if isinstance(other, (list, tuple, LazyEvents)):
            return len(other) == self._length and list(self) == list(other)
        return NotImplemented

    def __reduce__(self):
        # pickled (e.g. sent to a worker process) as the plain list: the builder may be a closure
        return (list, (self._materialised(),))

    def __repr__(self) -> str:
        state = "built" if self._events is not None else "not built yet"
        return f"LazyEvents({self._length} events, {state})"


@dataclass
class RunLog:
    """Everything read from one log, sorted by time within each stream."""

    config: RunConfig
    odometry: list[Odometry] = field(default_factory=list)
    scans: list[Scan] = field(default_factory=list)
    ground_truth: list[GroundTruth] = field(default_factory=list)
    commands: list[Command] = field(default_factory=list)
    raw_serial: list[RawSerial] = field(default_factory=list)
    estimates: dict[str, list[PoseEstimate]] = field(default_factory=dict)
    recovery: Recovery | None = None
    skipped_channels: dict[str, int] = field(default_factory=dict)  #: topic -> messages skipped
    # odometry_by_robot() of a reader that had the columns anyway (not an init field: a copy made
    # with dataclasses.replace, whose odometry may differ, recomputes them)
    _odometry_columns: dict | None = field(default=None, init=False, repr=False, compare=False)

    def sensor_events(self) -> Iterator[Event]:
        """Odometry and scans merged in time order: what an estimator consumes."""
        return merge_events(self.odometry, self.scans)

    def set_odometry_columns(self, columns: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
        """Give :meth:`odometry_by_robot`'s result ready-made (a reader that has it); the columns
        must hold exactly :attr:`odometry`."""
        self._odometry_columns = columns

    def odometry_by_robot(self) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Each robot's odometry as columns (t s, v m/s, omega rad/s; each (N,), time order)."""
        if self._odometry_columns is not None:
            return self._odometry_columns
        rows: dict[int, list[tuple[float, float, float]]] = {}
        for e in self.odometry:
            rows.setdefault(e.robot, []).append((e.t, e.v_mps, e.omega_radps))
        out = {}
        for rid, r in rows.items():
            a = np.array(r, dtype=float).reshape(-1, 3)
            out[rid] = (a[:, 0], a[:, 1], a[:, 2])
        return out

    def all_events(self) -> Iterator[Event]:
        """Every stream (not estimates) merged in time order."""
        return merge_events(self.odometry, self.scans, self.ground_truth, self.commands, self.raw_serial)


class _Stream:
    """Events of one type gathered while reading: per-event messages and column blocks."""

    def __init__(self) -> None:
        self.events: list[Event] = []
        self.seqs: list[int] = []
        self.blocks: list[tuple[int, list[np.ndarray | None], np.ndarray]] = []  # robot, columns, seq

    def finish(self, build: Any, names: tuple[str, ...] = ()) -> list[Any] | LazyEvents:
        """All events sorted by (t, seq); ``build(robot, columns)`` turns a block into events.
        With blocks, the events are created on first use (:class:`LazyEvents`); a stream held in
        blocks of one shape only also keeps its columns (``names``: the block's fields, ``t``
        first) as :attr:`LazyEvents.columns`."""
        if not self.blocks:
            if any(self.seqs):
                order = sorted(range(len(self.events)), key=lambda i: (self.events[i].t, self.seqs[i]))
                return [self.events[i] for i in order]
            return sorted(self.events, key=lambda e: e.t)
        n = sum(len(b[2]) for b in self.blocks) + len(self.events)
        return LazyEvents(n, lambda: self._from_blocks(build), columns=self._columns(names))

    def _columns(self, names: tuple[str, ...]) -> dict[str, np.ndarray] | None:
        shapes = {tuple(c is None for c in blk[1]) for blk in self.blocks}
        if self.events or len(shapes) != 1 or not names:
            return None
        present = [j for j, missing in enumerate(next(iter(shapes))) if not missing]
        t = np.concatenate([b[1][0] for b in self.blocks])
        order = np.lexsort((np.concatenate([b[2] for b in self.blocks]), t))
        out = {"t": t[order], "robot": np.concatenate([np.full(len(b[2]), b[0], dtype=np.int64) for b in self.blocks])[order]}
        for j in present[1:]:
            out[names[j]] = np.concatenate([b[1][j] for b in self.blocks])[order]
        return out

    def odometry_columns(self) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
        """An odometry stream held in blocks only as :meth:`RunLog.odometry_by_robot`'s columns
        (per robot (t, v, omega), sorted by (t, seq) like the events); None with per-event
        messages too."""
        if self.events or not self.blocks:
            return None
        parts: dict[int, list[tuple[np.ndarray, ...]]] = {}
        for robot, cols, seq in self.blocks:
            parts.setdefault(robot, []).append((cols[0], cols[1], cols[2], seq))
        out = {}
        for robot, ps in parts.items():
            t, v, w, seq = (np.concatenate(c) for c in zip(*ps))
            order = np.lexsort((seq, t))
            out[robot] = (t[order], v[order], w[order])
        return out

    def _from_blocks(self, build: Any) -> list[Any]:
        by_shape: dict[tuple[bool, ...], list[tuple[int, list[np.ndarray | None], np.ndarray]]] = {}
        for blk in self.blocks:
            by_shape.setdefault(tuple(c is None for c in blk[1]), []).append(blk)
        built: list[Any] = []
        keys_t: list[np.ndarray] = []
        keys_s: list[np.ndarray] = []
        for group in by_shape.values():
            robots = np.concatenate([np.full(len(b[2]), b[0], dtype=np.int64) for b in group])
            cols = [None if group[0][1][j] is None else np.concatenate([b[1][j] for b in group])
                    for j in range(len(group[0][1]))]
            built.extend(build(robots.tolist(), [None if c is None else c.tolist() for c in cols]))
            keys_t.append(cols[0])
            keys_s.append(np.concatenate([b[2] for b in group]))
        if self.events:
            built.extend(self.events)
            keys_t.append(np.array([e.t for e in self.events], dtype=float))
            keys_s.append(np.array(self.seqs, dtype=np.int64))
        t_all = np.concatenate(keys_t)
        s_all = np.concatenate(keys_s)
        order = np.lexsort((s_all, t_all))
        return [built[i] for i in order.tolist()]


def _build_odometry(robots: list[int], cols: list[list[float] | None]) -> list[Odometry]:
    t, v, w, vl, vr = cols
    n = len(t)
    return list(map(Odometry, t, robots, v, w, vl if vl is not None else repeat(None, n),
                    vr if vr is not None else repeat(None, n)))


def _build_truth(robots: list[int], cols: list[list[float] | None]) -> list[GroundTruth]:
    t, x, y, th = cols
    return list(map(GroundTruth, t, robots, x, y, th))


#: a block message's columns per stream, in message order (the wheel speeds are optional)
_BLOCK_FIELDS = {"odometry": ("t", "v_mps", "omega_radps", "v_left_mps", "v_right_mps"),
                 "ground_truth": ("t", "x_m", "y_m", "theta_rad")}
_BLOCK_TOPIC = {"odometry": ("/odometry_blocks", "swarm_fg.OdometryBlock"),
                "ground_truth": ("/ground_truth_blocks", "swarm_fg.GroundTruthBlock")}


def _block_columns(schema: str, d: dict[str, Any]) -> tuple[str, int, list[np.ndarray | None], np.ndarray]:
    n = int(d["n"])
    if schema == "swarm_fg.OdometryBlock":
        kind, optional = "odometry", ("v_left_mps", "v_right_mps")
    else:
        kind, optional = "ground_truth", ()
    names = _BLOCK_FIELDS[kind]
    cols = [None if (name in optional and name not in d) else _array_b64(d[name], "<f8", n) for name in names]
    return kind, int(d["robot"]), cols, _array_b64(d["seq"], "<i8", n)


def _read_file(p: Path) -> bytes:
    """The bytes of the log file ``p``. InputError for a missing file or one that is not a
    regular file (a device or FIFO such as /dev/zero would never end)."""
    import stat

    try:
        mode = p.stat().st_mode
    except FileNotFoundError:
        raise InputError(f"no such log file: {p}") from None
    except OSError as exc:
        raise InputError(f"cannot read log {p}: {exc.strerror}") from None
    if not stat.S_ISREG(mode):
        raise InputError(f"cannot read log {p}: not a regular file")
    try:
        return p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read log {p}: {exc.strerror}") from None


def _magic_gap(raw: bytes) -> Gap | None:
    """None when ``raw`` starts with the MCAP magic; a Gap over it when exactly one of its bytes
    is wrong and the rest looks like MCAP (a Header record follows, or the file ends with the
    magic). Raises LogFormatError otherwise."""
    head = raw[:len(MCAP_MAGIC)]
    if head == MCAP_MAGIC:
        return None
    wrong = sum(a != b for a, b in zip(head, MCAP_MAGIC)) + len(MCAP_MAGIC) - len(head)
    if wrong == 1 and len(raw) > len(MCAP_MAGIC) and (raw[len(MCAP_MAGIC)] == 0x01 or raw.endswith(MCAP_MAGIC)):
        return Gap(0, len(MCAP_MAGIC), "damaged magic bytes", chunks=0, messages=0)
    raise LogFormatError("not an MCAP log (bad magic bytes)")


#: what decoding a message's payload raises when its content is not what its schema says
_PAYLOAD_FAULTS = (ValueError, KeyError, TypeError, IndexError, AttributeError, RecursionError, SwarmFGError)


def _guess_schema(data: bytes) -> str | None:
    """The swarm_fg schema a message payload fits (its keys hold the schema's required ones and
    no others), when exactly one fits; else None. For messages whose channel definition was lost."""
    try:
        payload = json.loads(data)
    except (ValueError, RecursionError):
        return None
    if not isinstance(payload, dict):
        return None
    keys = set(payload)
    fits = [name for name, s in SCHEMAS.items() if set(s["required"]) <= keys <= set(s["properties"])]
    return fits[0] if len(fits) == 1 else None


class _Collector:
    """Gathers a log's records into streams; a chunk's messages are decoded in full before any is kept."""

    _KIND_OF = {Odometry: "odometry", Scan: "scans", GroundTruth: "ground_truth", Command: "commands",
                RawSerial: "raw_serial"}

    def __init__(self, path: Path, out: RunLog) -> None:
        self.path = path
        self.out = out
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str]] = {}
        self.config: RunConfig | None = None
        self.streams = {k: _Stream() for k in ("odometry", "scans", "ground_truth", "commands", "raw_serial")}
        self.estimates: dict[str, _Stream] = {}
        self.n_messages = 0  #: swarm_fg messages kept
        self.n_records = 0  #: Message records read (any channel)
        self.orphans: dict[int, list[Any]] = {}  #: channel id -> messages on a channel never defined

    def define(self, record: Any) -> None:
        """Take a Schema or Channel record. LogFormatError for a channel of an unknown schema."""
        from mcap.records import Channel, Schema

        if isinstance(record, Schema):
            self.schemas[record.id] = record.name
        elif isinstance(record, Channel):
            name = self.schemas.get(record.schema_id, "")
            if name not in SCHEMAS and not name.startswith(_PASSTHROUGH_PREFIXES):
                raise LogFormatError(f"{self.path}: channel {record.topic!r} has unknown schema {name!r}")
            self.channels[record.id] = (record.topic, name)

    def take(self, records: list[Any]) -> bool:
        """Take one chunk's records; False (and nothing of its messages kept) when a payload does not decode."""
        from mcap.records import Message

        decoded = []
        for record in records:
            if isinstance(record, Message):
                try:
                    decoded.append(self._decode(record))
                except _PAYLOAD_FAULTS:
                    return False
            else:
                self.define(record)
        for item in decoded:
            self._keep(item)
        return True

    def _decode(self, record: Any, schema: str | None = None) -> tuple:
        """A message as an item for :meth:`_keep`."""
        if schema is None:
            if record.channel_id not in self.channels:
                return ("orphan", record)
            topic, schema = self.channels[record.channel_id]
            if schema not in SCHEMAS:
                return ("skip", topic)
        payload = json.loads(record.data)
        if schema == "swarm_fg.RunConfig":
            return ("config", RunConfig.from_dict(payload))
        if schema.endswith("Block"):
            return ("block", _block_columns(schema, payload))
        return ("event", _decode(schema, payload), record.sequence)

    def _keep(self, item: tuple) -> None:
        """Add a decoded message to its stream."""
        what = item[0]
        self.n_records += 1
        if what == "orphan":
            self.orphans.setdefault(item[1].channel_id, []).append(item[1])
            return
        if what == "skip":
            self.out.skipped_channels[item[1]] = self.out.skipped_channels.get(item[1], 0) + 1
            return
        self.n_messages += 1
        if what == "config":
            self.config = item[1]
        elif what == "block":
            kind, robot, cols, seq = item[1]
            self.streams[kind].blocks.append((robot, cols, seq))
        else:
            ev, seq = item[1], item[2]
            st = (self.estimates.setdefault(ev.method, _Stream()) if isinstance(ev, PoseEstimate)
                  else self.streams[self._KIND_OF[type(ev)]])
            st.events.append(ev)
            st.seqs.append(seq)

    def adopt_orphans(self) -> None:
        """Decode messages whose channel definition was lost (in a damaged chunk, with no intact
        summary) by the schema their payload fits; the rest count as skipped under ``?``."""
        for records in self.orphans.values():
            schema = _guess_schema(records[0].data)
            for record in records:
                item: tuple = ("skip", "?")
                if schema is not None:
                    try:
                        item = self._decode(record, schema)
                    except _PAYLOAD_FAULTS:
                        pass
                self.n_records -= 1  # counted once already, as an orphan
                self._keep(item)
        self.orphans.clear()

    def finish(self) -> None:
        """Hand the streams to the RunLog (sorted; block streams as lazy events)."""
        out = self.out
        out.odometry = self.streams["odometry"].finish(_build_odometry, _BLOCK_FIELDS["odometry"])
        columns = self.streams["odometry"].odometry_columns()
        if columns is not None:  # the estimators read these; the events wait until something asks
            out.set_odometry_columns(columns)
        out.ground_truth = self.streams["ground_truth"].finish(_build_truth, _BLOCK_FIELDS["ground_truth"])
        out.scans = self.streams["scans"].finish(None)
        out.commands = self.streams["commands"].finish(None)
        out.raw_serial = self.streams["raw_serial"].finish(None)
        out.estimates = {m: st.finish(None) for m, st in self.estimates.items()}


def _recovery(raw: bytes, scan: DataScan, summary: Summary | None, gaps: list[Gap], got: _Collector) -> Recovery:
    """The Recovery report of a read: ``gaps`` in file order, ``got`` what was kept."""
    data_gaps = [g for g in gaps if not g.in_summary]
    summary_damaged = summary is None and summary_expected(raw)
    summary_damaged = summary_damaged or any(g.in_summary for g in gaps)
    messages_lost = None
    if summary is not None and summary.message_count is not None:
        messages_lost = max(0, summary.message_count - got.n_records)
    elif data_gaps and all(g.messages is not None for g in data_gaps):
        messages_lost = sum(g.messages for g in data_gaps)  # type: ignore[misc]
    elif not data_gaps and not scan.truncated:
        messages_lost = 0
    if messages_lost == 0:
        for g in data_gaps:  # the statistics prove that no gap held a message
            g.chunks, g.messages = g.chunks or 0, 0
    reason = next((g.reason for g in gaps), "") or scan.data_crc_fault
    if not reason and summary_damaged:
        reason = "summary section or footer damaged"
    complete = scan.footer_ok and not gaps and not scan.data_crc_fault and not summary_damaged
    return Recovery(
        complete=complete, messages=got.n_messages, bytes_read=len(raw) if complete else scan.bytes_read,
        bytes_total=len(raw), reason=reason, damaged_chunks=sum(g.chunks or 0 for g in data_gaps),
        damaged_bytes=sum(g.length for g in data_gaps), truncated=scan.truncated, gaps=gaps,
        messages_lost=messages_lost, summary_damaged=summary_damaged,
        end_s=scan.last_time_s)


def read_log(path: str | os.PathLike[str]) -> RunLog:
    """Read a run log; recovers what it can from a damaged or truncated file (see ``RunLog.recovery``).

    Per-event and block channels give the same events; each stream is sorted by time (ties in
    the order they were written). A damaged chunk is skipped whole and reading goes on at the
    next chunk (:class:`~swarm_fg.io.mcap_recovery.DataScan`). Raises LogFormatError for a file
    that is not MCAP, has unknown schemas or lacks the ``/config`` message; InputError for a
    missing file or one that is not a regular file.
    """
    p = Path(path)
    raw = _read_file(p)
    try:
        magic_gap = _magic_gap(raw)
    except LogFormatError:
        raise LogFormatError(f"{p} is not an MCAP log (bad magic bytes)") from None

    out = RunLog(config=RunConfig(robots=()))
    got = _Collector(p, out)
    # channels and schemas from the summary section first, when the file has an intact one: a damaged chunk may hold
    # the only in-data definition of a channel whose later messages are intact
    summary = read_summary(raw)
    if summary is not None:
        for record in (*summary.schemas, *summary.channels):
            got.define(record)

    scan = DataScan(raw, summary)
    for chunk in scan:
        if not got.take(chunk.records):
            scan.reject(chunk, "a message payload does not decode")
    got.adopt_orphans()
    if got.config is None:
        raise LogFormatError(f"{p}: no readable /config message; not a swarm_fg log or damaged at its start")
    out.config = got.config
    got.finish()
    gaps = ([magic_gap] if magic_gap else []) + scan.gaps
    out.recovery = _recovery(raw, scan, summary, gaps, got)
    if not out.recovery.complete:
        log.warning("%s: %s", p, out.recovery.describe())
    return out


def write_run(path: str | os.PathLike[str], run: RunLog, progress: Callable[[int], None] | None = None,
              block_span_s: float = 1.0, block_max: int = 4096) -> int:
    """Write a run's streams (not its estimates) as a block log; returns the MCAP messages written.

    Read back, the log equals ``write_log(path, run.config, run.all_events(), blocks=True)``'s:
    the same events in the same order, the same blocks and sequence numbers. Odometry and ground
    truth held as columns (:attr:`LazyEvents.columns`: an MRCLAM import, a block log read by
    :func:`read_log`) go into their blocks straight from the columns, without creating their
    events (dataset 6: ~590k); otherwise every event is written through :class:`LogWriter`.
    Messages are written in time order. ``progress(n)`` is told the events each message carried.
    """
    tick = progress or (lambda _n: None)
    odo_cols = _columns_of(run.odometry)
    truth_cols = _columns_of(run.ground_truth)
    if odo_cols is None or truth_cols is None:
        with LogWriter(path, run.config, blocks=True, block_span_s=block_span_s, block_max=block_max) as w:
            for e in run.all_events():
                w.write(e)
                tick(1)
        return w.messages_written

    # each event's running number, as the per-event writer would give it: the merged order of
    # all_events (time, then stream), after the /config message's 0
    per_event = [run.scans, run.commands, run.raw_serial]
    times = [odo_cols["t"], np.array([e.t for e in run.scans], dtype=float), truth_cols["t"],
             np.array([e.t for e in run.commands], dtype=float), np.array([e.t for e in run.raw_serial], dtype=float)]
    which = np.concatenate([np.full(len(t), i) for i, t in enumerate(times)])
    order = np.lexsort((which, np.concatenate(times)))  # stable: a stream's own order is kept
    seq_all = np.empty(len(order), dtype=np.int64)
    seq_all[order] = np.arange(1, len(order) + 1)
    bounds = np.cumsum([0] + [len(t) for t in times])
    seqs = [seq_all[bounds[i]:bounds[i + 1]] for i in range(len(times))]

    messages: list[tuple[float, int, Any, Any]] = []  # (log time, first seq, event or block, its seq(s))
    for kind, cols, seq in (("odometry", odo_cols, seqs[0]), ("ground_truth", truth_cols, seqs[2])):
        fields = [cols[name] for name in _BLOCK_FIELDS[kind] if name in cols]
        for robot, rows in _robot_rows(cols["robot"]):
            t = cols["t"][rows]
            for a, b in _block_spans(t, block_span_s, block_max):
                part = rows[a:b]
                messages.append((float(t[a]), int(seq[part[0]]), (kind, robot, [f[part] for f in fields]), seq[part]))
    for events, seq in zip(per_event, (seqs[1], seqs[3], seqs[4])):
        messages.extend((e.t, s_, e, s_) for e, s_ in zip(events, seq.tolist()))
    messages.sort(key=lambda m: (m[0], m[1]))

    with LogWriter(path, run.config, blocks=True, block_span_s=block_span_s, block_max=block_max) as w:
        for _, _, item, seq in messages:
            w._write_numbered(item, seq)
            tick(1 if isinstance(seq, int) else len(seq))
    return w.messages_written


def _columns_of(events: Sequence[Event]) -> dict[str, np.ndarray] | None:
    """A stream's columns (:attr:`LazyEvents.columns`; an empty stream has empty ones), or None."""
    if isinstance(events, LazyEvents) and events.columns is not None:
        return events.columns
    if len(events) == 0:
        return {"t": np.empty(0), "robot": np.empty(0, dtype=np.int64)}
    return None


def _robot_rows(robot: np.ndarray) -> Iterator[tuple[int, np.ndarray]]:
    """(robot, its row indices in stream order) for each robot of a ``robot`` column."""
    order = np.argsort(robot, kind="stable")
    ids, starts = np.unique(robot[order], return_index=True)
    ends = list(starts[1:]) + [len(order)]
    for rid, a, b in zip(ids.tolist(), starts.tolist(), ends):
        yield int(rid), order[a:b]


def _block_spans(t: np.ndarray, span_s: float, max_rows: int) -> Iterator[tuple[int, int]]:
    """[a, b) row ranges of one robot's blocks, closed as :class:`LogWriter` closes them: by the
    first row at least ``span_s`` after the block's first (included) or at ``max_rows`` rows."""
    n = len(t)
    a = 0
    while a < n:
        k = int(np.searchsorted(t, t[a] + span_s, side="left"))
        # the writer tests t[k] - t[a] >= span; t[k] >= t[a] + span can differ in the last bit
        while k > a + 1 and t[k - 1] - t[a] >= span_s:
            k -= 1
        while k < n and t[k] - t[a] < span_s:
            k += 1
        b = min(max(k, a + 1) + 1, a + max(max_rows, 2), n)  # the writer checks from a block's 2nd row
        yield a, b
        a = b


def write_log(path: str | os.PathLike[str], config: RunConfig, events: list[Event] | Iterator[Event],
              blocks: bool = False) -> int:
    """Write a whole run at once; returns the number of MCAP messages written.

    ``blocks=True`` stores odometry and ground truth in block messages (see :class:`LogWriter`).
    """
    with LogWriter(path, config, blocks=blocks) as w:
        w.write_all(events)
    return w.messages_written
