"""One run in memory: :class:`RunLog`, its typed event streams, however the run was made.

A log read from disk (:func:`swarm_fg.io.log.read_log`), an MRCLAM import, a simulation
(:meth:`RunLog.from_events` of its events) or a test's hand-made streams all give the same
type, and every estimator takes it. :class:`Recovery` (with its :class:`Gap` records) is the
reader's account of a damaged or truncated file; here it is plain data. :class:`LazyEvents` is
a stream whose event objects are created on first use (a reader that holds the columns).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .events import Command, Event, GroundTruth, Odometry, PoseEstimate, RawSerial, RunConfig, Scan, merge_events
from .validate import check_keyframes, check_time_bins, check_ukf_outputs

__all__ = ["Gap", "LazyEvents", "Recovery", "RunLog", "check_run_work", "log_extent"]


@dataclass
class Gap:
    """A stretch of the file whose data could not be read.

    ``start``/``end`` are byte offsets (end exclusive: where readable data resumes).
    ``chunks`` counts the chunks known to lie in it (from the summary's chunk index, or chunk
    headers found intact while scanning), None when unknown; ``messages`` the messages they
    held (from their message indexes), None when unknown. ``t_before_s``/``t_after_s`` are the
    log times (s) of the last message read before the gap and the first after it (or the lost
    chunks' own time bounds at the start or end of the log); None when unknown.
    """

    start: int
    end: int
    reason: str
    chunks: int | None = None
    messages: int | None = None
    t_before_s: float | None = None
    t_after_s: float | None = None
    in_summary: bool = False  #: after the data section (summary or footer): no data in it

    @property
    def length(self) -> int:
        """Bytes in the gap."""
        return self.end - self.start

    @property
    def lost_s(self) -> float | None:
        """Log time spanned by the gap, s (0 for a gap known to hold no chunk); None when unknown."""
        if self.in_summary or self.chunks == 0:
            return 0.0
        if self.t_before_s is None or self.t_after_s is None:
            return None
        return max(0.0, self.t_after_s - self.t_before_s)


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
            return (
                f"truncated log: recovered {self.messages:,} messages{end} from the first {self.bytes_read:,} of "
                f"{self.bytes_total:,} bytes{also}{why}"
            )
        parts = parts or ["every chunk read"]
        return f"damaged log: {'; '.join(parts)}; {self.messages:,} messages recovered{lost}{why}"

    def _describe_gaps(self) -> str:
        """ "N damaged chunks (bytes at offset, ...) skipped, about T s of data lost (spans)"."""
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
            spans = [
                f"{g.t_before_s:.1f}-{g.t_after_s:.1f} s"
                for g in gaps[:3]
                if g.t_before_s is not None and g.t_after_s is not None
            ]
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

    def __init__(
        self, length: int, build: Callable[[], list[Event]], columns: dict[str, np.ndarray] | None = None
    ) -> None:
        self._length = int(length)
        self._build: Callable[[], list[Event]] | None = build
        self._events: list[Event] | None = None
        #: the same events as columns in stream order, when the reader had them (odometry: ``t``,
        #: ``robot``, ``v_mps``, ``omega_radps``; ground truth: ``t``, ``robot``, ``x_m``, ``y_m``,
        #: ``theta_rad``; each (N,)): :func:`swarm_fg.io.log.write_run` writes blocks from them without the events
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
    """One run: its config and its event streams, each sorted by time; what every estimator reads."""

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

    @classmethod
    def from_events(cls, config: RunConfig, events: Iterable[Event]) -> RunLog:
        """A run of ``config`` holding ``events`` (any mix of event types, e.g. a simulation's):
        each type goes to its stream (estimates by method), each stream sorted by time (a stable
        sort: ties keep their order, as a written and re-read log keeps them). InputError for
        an object that is not an event."""
        streams: dict[type, list] = {Odometry: [], Scan: [], GroundTruth: [], Command: [], RawSerial: []}
        estimates: dict[str, list[PoseEstimate]] = {}
        for e in events:
            if isinstance(e, PoseEstimate):
                estimates.setdefault(e.method, []).append(e)
                continue
            stream = streams.get(type(e))
            if stream is None:
                raise InputError(f"not an event: {type(e).__name__}")
            stream.append(e)

        def by_time(es: list) -> list:
            return sorted(es, key=_time)

        return cls(
            config,
            odometry=by_time(streams[Odometry]),
            scans=by_time(streams[Scan]),
            ground_truth=by_time(streams[GroundTruth]),
            commands=by_time(streams[Command]),
            raw_serial=by_time(streams[RawSerial]),
            estimates={m: by_time(es) for m, es in estimates.items()},
        )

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


def _time(e: Event) -> float:
    return e.t


def log_extent(log: RunLog) -> tuple[int, float]:
    """(robots, time span s) of a run log: its configured robots and the span of its streams."""
    ends = [
        t for stream in (log.odometry, log.scans, log.ground_truth) if len(stream) for t in (stream[0].t, stream[-1].t)
    ]
    span = max(ends) - min(ends) if ends else 0.0
    return max(1, len(log.config.robot_ids)), span


def check_run_work(
    log: RunLog,
    *,
    keyframe_interval_s: float | None = None,
    dt_s: float | None = None,
    ukf_interval_s: float | None = None,
    error: type[Exception] = InputError,
) -> None:
    """Refuse estimating or scoring ``log`` when the keyframes, evaluation times or UKF outputs
    the given intervals ask for exceed their limits."""
    robots, span = log_extent(log)
    if keyframe_interval_s is not None:
        check_keyframes(robots, span, keyframe_interval_s, error=error)
    if dt_s is not None:
        check_time_bins(span, dt_s, error=error)
    if ukf_interval_s is not None:
        check_ukf_outputs(robots, span, ukf_interval_s, error=error)
