"""Writing a whole :class:`~swarm_fg.core.run.RunLog` as a block log: :func:`write_run`, which
writes streams held as columns straight into their blocks."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from ...core.events import Event
from ...core.run import LazyEvents, RunLog
from .schema import BLOCK_FIELDS
from .writer import LogWriter

__all__ = ["write_run"]


def write_run(
    path: str | os.PathLike[str],
    run: RunLog,
    progress: Callable[[int], None] | None = None,
    block_span_s: float = 1.0,
    block_max: int = 4096,
) -> int:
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
    times = [
        odo_cols["t"],
        np.array([e.t for e in run.scans], dtype=float),
        truth_cols["t"],
        np.array([e.t for e in run.commands], dtype=float),
        np.array([e.t for e in run.raw_serial], dtype=float),
    ]
    which = np.concatenate([np.full(len(t), i) for i, t in enumerate(times)])
    order = np.lexsort((which, np.concatenate(times)))  # stable: a stream's own order is kept
    seq_all = np.empty(len(order), dtype=np.int64)
    seq_all[order] = np.arange(1, len(order) + 1)
    bounds = np.cumsum([0] + [len(t) for t in times])
    seqs = [seq_all[bounds[i] : bounds[i + 1]] for i in range(len(times))]

    messages: list[tuple[float, int, Any, Any]] = []  # (log time, first seq, event or block, its seq(s))
    for kind, cols, seq in (("odometry", odo_cols, seqs[0]), ("ground_truth", truth_cols, seqs[2])):
        fields = [cols[name] for name in BLOCK_FIELDS[kind] if name in cols]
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
            w.write_numbered(item, seq)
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
