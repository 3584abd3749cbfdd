"""The reader's streams: events of one type gathered from per-event messages and column blocks,
handed over time-ordered (block streams as :class:`~swarm_fg.core.run.LazyEvents`)."""

from __future__ import annotations

from itertools import repeat
from typing import Any

import numpy as np

from ...core.events import Event, GroundTruth, Odometry
from ...core.run import LazyEvents

__all__ = ["EventStream", "build_odometry", "build_truth"]


class EventStream:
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
        out = {
            "t": t[order],
            "robot": np.concatenate([np.full(len(b[2]), b[0], dtype=np.int64) for b in self.blocks])[order],
        }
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
            cols = [
                None if group[0][1][j] is None else np.concatenate([b[1][j] for b in group])
                for j in range(len(group[0][1]))
            ]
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


def build_odometry(robots: list[int], cols: list[list[float] | None]) -> list[Odometry]:
    t, v, w, vl, vr = cols
    n = len(t)
    return list(
        map(
            Odometry,
            t,
            robots,
            v,
            w,
            vl if vl is not None else repeat(None, n),
            vr if vr is not None else repeat(None, n),
        )
    )


def build_truth(robots: list[int], cols: list[list[float] | None]) -> list[GroundTruth]:
    t, x, y, th = cols
    return list(map(GroundTruth, t, robots, x, y, th))
