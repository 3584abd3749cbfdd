"""Recorded runs as MCAP files with JSON-schema'd JSON channels.

Channels (topic -> schema):

* ``/config`` -> ``swarm_fg.RunConfig`` (one message at the start)
* ``/raw_serial`` -> ``swarm_fg.RawSerial`` (bytes base64-encoded, before decoding)
* ``/odometry`` -> ``swarm_fg.Odometry``
* ``/scans`` -> ``swarm_fg.Scan`` (detections nested, each with its own time)
* ``/ground_truth`` -> ``swarm_fg.GroundTruth``
* ``/commands`` -> ``swarm_fg.Command``
* ``/estimates/<method>`` -> ``swarm_fg.PoseEstimate``

Channels whose schema name starts with ``foxglove.`` (visualisation) are skipped by the
reader; any other unknown schema is an error. A file whose writer died (no summary, a
partial last chunk) is read up to its last complete record; :class:`Recovery` says how much.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import logging
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from ..errors import InputError, LogFormatError
from ..events import (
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

__all__ = ["LogWriter", "RunLog", "Recovery", "read_log", "write_log", "MCAP_MAGIC"]

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
_PASSTHROUGH_PREFIXES = ("foxglove.",)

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

_TOPIC_OF_TYPE = {
    Odometry: ("/odometry", "swarm_fg.Odometry"),
    Scan: ("/scans", "swarm_fg.Scan"),
    GroundTruth: ("/ground_truth", "swarm_fg.GroundTruth"),
    Command: ("/commands", "swarm_fg.Command"),
    RawSerial: ("/raw_serial", "swarm_fg.RawSerial"),
}


def _encode(event: Event) -> dict[str, Any]:
    if isinstance(event, RawSerial):
        return {"t": event.t, "data_base64": base64.b64encode(event.data).decode("ascii"),
                "direction": event.direction, "protocol": event.protocol}
    if isinstance(event, Scan):
        return {"t": event.t, "robot": event.robot, "t_start": event.t_start,
                "detections": [dataclasses.asdict(d) for d in event.detections]}
    d = dataclasses.asdict(event)
    if isinstance(event, PoseEstimate):
        d["cov"] = list(event.cov)
    return d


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


class LogWriter:
    """Writes one run into an MCAP file as events arrive.

    Chunks are small (``chunk_size`` bytes) and flushed to the OS as soon as they are written,
    so a writer that is killed loses at most the chunk it was filling. Use as a context manager.
    """

    def __init__(self, path: str | os.PathLike[str], config: RunConfig, chunk_size: int = 64 * 1024) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise InputError(f"cannot write log {self.path}: {exc.strerror}") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="swarm_fg")
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._closed = False
        self._t0 = 0.0
        self.messages_written = 0
        self._write_json("/config", "swarm_fg.RunConfig", config.to_dict(), 0.0)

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

    def _write_json(self, topic: str, schema: str, payload: dict[str, Any], t: float) -> None:
        t_ns = max(0, int(round(t * 1e9)))
        self._writer.add_message(self._channel(topic, schema), t_ns, json.dumps(payload, separators=(",", ":")).encode(), t_ns)
        self._file.flush()  # a no-op unless a chunk was just completed
        self.messages_written += 1

    def write(self, event: Event) -> None:
        """Append one event (any :data:`~swarm_fg.events.Event`)."""
        if isinstance(event, PoseEstimate):
            self._write_json(f"/estimates/{event.method}", "swarm_fg.PoseEstimate", _encode(event), event.t)
            return
        topic, schema = _TOPIC_OF_TYPE[type(event)]
        self._write_json(topic, schema, _encode(event), event.t)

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
        t_ns = max(0, int(round(t * 1e9)))
        self._writer.add_message(cid, t_ns, data, t_ns)
        self._file.flush()
        self.messages_written += 1

    def close(self) -> None:
        """Finish the file (summary and footer). Safe to call twice."""
        if not self._closed:
            self._writer.finish()
            self._file.flush()
            self._file.close()
            self._closed = True

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class Recovery:
    """How completely a log was read."""

    complete: bool  #: True when the file ended with a valid footer
    messages: int  #: messages recovered
    bytes_read: int  #: bytes up to the end of the last complete record
    bytes_total: int  #: size of the file
    reason: str = ""  #: why reading stopped early, when it did

    def describe(self) -> str:
        """One line for users."""
        if self.complete:
            return f"{self.messages} messages"
        return (f"truncated log: recovered {self.messages} messages from the first {self.bytes_read} of "
                f"{self.bytes_total} bytes ({self.reason})")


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

    def sensor_events(self) -> Iterator[Event]:
        """Odometry and scans merged in time order: what an estimator consumes."""
        return merge_events(self.odometry, self.scans)

    def all_events(self) -> Iterator[Event]:
        """Every stream (not estimates) merged in time order."""
        return merge_events(self.odometry, self.scans, self.ground_truth, self.commands, self.raw_serial)


def read_log(path: str | os.PathLike[str]) -> RunLog:
    """Read a run log; recovers what it can from a truncated file (see ``RunLog.recovery``).

    Raises LogFormatError for a file that is not MCAP, has unknown schemas or lacks the
    ``/config`` message; InputError for a missing file.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"no such log file: {p}") from None
    except OSError as exc:
        raise InputError(f"cannot read log {p}: {exc.strerror}") from None
    if not raw.startswith(MCAP_MAGIC):
        raise LogFormatError(f"{p} is not an MCAP log (bad magic bytes)")

    stream = io.BytesIO(raw)
    reader = StreamReader(stream, skip_magic=False, record_size_limit=len(raw))
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    config: RunConfig | None = None
    out = RunLog(config=RunConfig(robots=()))
    complete = False
    reason = ""
    n_messages = 0
    last_good = len(MCAP_MAGIC)
    try:
        for record in reader.records:
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                name = schemas.get(record.schema_id, "")
                if name not in SCHEMAS and not name.startswith(_PASSTHROUGH_PREFIXES):
                    raise LogFormatError(f"{p}: channel {record.topic!r} has unknown schema {name!r}")
                channels[record.id] = (record.topic, name)
            elif isinstance(record, Message):
                topic, schema = channels.get(record.channel_id, ("?", ""))
                if schema not in SCHEMAS:
                    out.skipped_channels[topic] = out.skipped_channels.get(topic, 0) + 1
                    continue
                payload = json.loads(record.data)
                n_messages += 1
                if schema == "swarm_fg.RunConfig":
                    config = RunConfig.from_dict(payload)
                    continue
                ev = _decode(schema, payload)
                if isinstance(ev, Odometry):
                    out.odometry.append(ev)
                elif isinstance(ev, Scan):
                    out.scans.append(ev)
                elif isinstance(ev, GroundTruth):
                    out.ground_truth.append(ev)
                elif isinstance(ev, Command):
                    out.commands.append(ev)
                elif isinstance(ev, RawSerial):
                    out.raw_serial.append(ev)
                elif isinstance(ev, PoseEstimate):
                    out.estimates.setdefault(ev.method, []).append(ev)
            elif isinstance(record, Footer):
                complete = True
            last_good = stream.tell()
    except LogFormatError:
        raise
    except (McapError, EOFError, struct.error, ValueError, KeyError, TypeError, IndexError) as exc:
        reason = f"{type(exc).__name__}: {exc}".strip()
        if not reason or reason.endswith(":"):
            reason = type(exc).__name__
    if config is None:
        raise LogFormatError(f"{p}: no readable /config message; not a swarm_fg log or damaged at its start")
    out.config = config
    for lst in (out.odometry, out.scans, out.ground_truth, out.commands, out.raw_serial, *out.estimates.values()):
        lst.sort(key=lambda e: e.t)
    out.recovery = Recovery(complete, n_messages, last_good if not complete else len(raw), len(raw), reason)
    if not complete:
        log.warning("%s: %s", p, out.recovery.describe())
    return out


def write_log(path: str | os.PathLike[str], config: RunConfig, events: list[Event] | Iterator[Event]) -> int:
    """Write a whole run at once; returns the number of messages written."""
    with LogWriter(path, config) as w:
        w.write_all(events)
        return w.messages_written
