"""Reading a run log: :func:`read_log`, which recovers what it can from a damaged or truncated file."""

from __future__ import annotations

import json
import logging
import os
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

from mcap.records import Channel, Message, Schema

from ...core.errors import InputError, LogFormatError, SwarmFGError
from ...core.events import Command, GroundTruth, Odometry, PoseEstimate, RawSerial, RunConfig, Scan, event_fields_ok
from ...core.run import Gap, Recovery, RunLog
from ..mcap_recovery import DataScan, Summary, find_metadata, read_summary, summary_expected
from .schema import (
    BLOCK_FIELDS,
    CONFIG_METADATA,
    MCAP_MAGIC,
    PASSTHROUGH_PREFIXES,
    SCHEMAS,
    block_columns,
    decode_event,
)
from .streams import EventStream, build_odometry, build_truth

__all__ = ["Collector", "read_log"]

log = logging.getLogger(__name__)


def _read_file(p: Path) -> bytes:
    """The bytes of the log file ``p``. InputError for a missing file or one that is not a
    regular file (a device or FIFO such as /dev/zero would never end)."""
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
    head = raw[: len(MCAP_MAGIC)]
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


class Collector:
    """Gathers a log's records into streams; a chunk's messages are decoded in full before any is kept."""

    _KIND_OF: ClassVar[Mapping[type, str]] = {
        Odometry: "odometry",
        Scan: "scans",
        GroundTruth: "ground_truth",
        Command: "commands",
        RawSerial: "raw_serial",
    }

    def __init__(self, path: Path, out: RunLog) -> None:
        self.path = path
        self.out = out
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str]] = {}
        self.config: RunConfig | None = None
        self.streams = {k: EventStream() for k in ("odometry", "scans", "ground_truth", "commands", "raw_serial")}
        self.estimates: dict[str, EventStream] = {}
        self.n_messages = 0  #: swarm_fg messages kept
        self.n_records = 0  #: Message records read (any channel)
        self.orphans: dict[int, list[Any]] = {}  #: channel id -> messages on a channel never defined

    def define(self, record: Any) -> None:
        """Take a Schema or Channel record. LogFormatError for a channel of an unknown schema."""
        if isinstance(record, Schema):
            self.schemas[record.id] = record.name
        elif isinstance(record, Channel):
            name = self.schemas.get(record.schema_id, "")
            if name not in SCHEMAS and not name.startswith(PASSTHROUGH_PREFIXES):
                raise LogFormatError(f"{self.path}: channel {record.topic!r} has unknown schema {name!r}")
            self.channels[record.id] = (record.topic, name)

    def take(self, records: list[Any]) -> bool:
        """Take one chunk's records; False (and nothing of its messages kept) when a payload does not decode."""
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
            return ("block", block_columns(schema, payload))
        event = decode_event(schema, payload)
        if not event_fields_ok(event):  # a number field holding a string or a list: counted, the chunk kept
            return ("skip", f"{self.channels.get(record.channel_id, ('?',))[0]} (bad fields)")
        return ("event", event, record.sequence)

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
            st = (
                self.estimates.setdefault(ev.method, EventStream())
                if isinstance(ev, PoseEstimate)
                else self.streams[self._KIND_OF[type(ev)]]
            )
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
        out.odometry = self.streams["odometry"].finish(build_odometry, BLOCK_FIELDS["odometry"])
        columns = self.streams["odometry"].odometry_columns()
        if columns is not None:  # the estimators read these; the events wait until something asks
            out.set_odometry_columns(columns)
        out.ground_truth = self.streams["ground_truth"].finish(build_truth, BLOCK_FIELDS["ground_truth"])
        out.scans = self.streams["scans"].finish(None)
        out.commands = self.streams["commands"].finish(None)
        out.raw_serial = self.streams["raw_serial"].finish(None)
        out.estimates = {m: st.finish(None) for m, st in self.estimates.items()}


def _recovery(raw: bytes, scan: DataScan, summary: Summary | None, gaps: list[Gap], got: Collector) -> Recovery:
    """The Recovery report of a read: ``gaps`` in file order, ``got`` what was kept."""
    data_gaps = [g for g in gaps if not g.in_summary]
    summary_damaged = summary is None and summary_expected(raw)
    summary_damaged = summary_damaged or any(g.in_summary for g in gaps)
    messages_lost = None
    if summary is not None and summary.message_count is not None:
        messages_lost = max(0, summary.message_count - got.n_records)
    elif data_gaps and all(g.messages is not None for g in data_gaps):
        messages_lost = sum(g.messages for g in data_gaps)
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
        complete=complete,
        messages=got.n_messages,
        bytes_read=len(raw) if complete else scan.bytes_read,
        bytes_total=len(raw),
        reason=reason,
        damaged_chunks=sum(g.chunks or 0 for g in data_gaps),
        damaged_bytes=sum(g.length for g in data_gaps),
        truncated=scan.truncated,
        gaps=gaps,
        messages_lost=messages_lost,
        summary_damaged=summary_damaged,
        end_s=scan.last_time_s,
    )


def _config_copy(raw: bytes) -> RunConfig | None:
    """The run configuration from the writer's Metadata copy, when the /config chunk is lost."""
    found = find_metadata(raw, CONFIG_METADATA)
    if found is None or "json" not in found:
        return None
    try:
        return RunConfig.from_dict(json.loads(found["json"]))
    except (ValueError, SwarmFGError, RecursionError):
        return None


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
    got = Collector(p, out)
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
        got.config = _config_copy(raw)
    if got.config is None:
        raise LogFormatError(f"{p}: no readable /config message; not a swarm_fg log or damaged at its start")
    out.config = got.config
    got.finish()
    gaps = ([magic_gap] if magic_gap else []) + scan.gaps
    out.recovery = _recovery(raw, scan, summary, gaps, got)
    if not out.recovery.complete:
        log.warning("%s: %s", p, out.recovery.describe())
    return out
