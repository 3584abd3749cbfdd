"""Spatial partitions of a swarm for a distributed simulation: which robots advance together in
one process, and which robots' packets must be sent to which other partitions.

Positions ``robot -> (x_m, y_m)`` in the world frame (x forward, y left), metres.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..core.errors import InputError

__all__ = ["bisect_partition", "edge_routes", "partition_members"]


def _checked(positions: Mapping[int, Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    ids = np.array(sorted(positions), dtype=np.int64)
    xy = np.array([[float(positions[int(i)][0]), float(positions[int(i)][1])] for i in ids]).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        raise InputError("robot positions must be finite to partition the swarm")
    return ids, xy


def bisect_partition(positions: Mapping[int, Sequence[float]], parts: int) -> dict[int, int]:
    """Split the robots into ``parts`` spatially compact groups of near-equal size by recursive
    coordinate bisection (each cut across the wider extent, at the count that gives each side
    its share of the parts); returns robot -> partition index in ``range(parts)``."""
    if parts < 1:
        raise InputError(f"partitions must be >= 1, got {parts}")
    if parts > len(positions):
        raise InputError(f"cannot split {len(positions)} robots into {parts} partitions")
    ids, xy = _checked(positions)
    out: dict[int, int] = {}

    def split(idx: np.ndarray, n: int, first: int) -> None:
        if n == 1:
            for i in idx:
                out[int(ids[i])] = first
            return
        pts = xy[idx]
        axis = int(np.argmax(np.ptp(pts, axis=0)))
        order = idx[np.lexsort((ids[idx], pts[:, axis]))]
        n_left = n // 2
        cut = round(len(idx) * n_left / n)
        split(order[:cut], n_left, first)
        split(order[cut:], n - n_left, first + n_left)

    split(np.arange(len(ids)), parts, 0)
    return out


def partition_members(assignment: Mapping[int, int]) -> dict[int, list[int]]:
    """partition -> its robot ids (sorted)."""
    out: dict[int, list[int]] = {}
    for rid, p in sorted(assignment.items()):
        out.setdefault(p, []).append(rid)
    return out


def edge_routes(
    positions: Mapping[int, Sequence[float]], assignment: Mapping[int, int], reach_m: float
) -> dict[int, tuple[int, ...]]:
    """robot -> the other partitions with a robot within ``reach_m`` (m) of it (its packets must
    go there); robots with none are left out. Robots without a position are left out too."""
    if not reach_m > 0:
        raise InputError(f"reach must be > 0 m, got {reach_m}")
    known = {r: p for r, p in positions.items() if r in assignment}
    if not known:
        return {}
    ids, xy = _checked(known)
    part = np.array([assignment[int(i)] for i in ids])
    tree = cKDTree(xy)
    out: dict[int, tuple[int, ...]] = {}
    for i, near in enumerate(tree.query_ball_point(xy, reach_m)):
        others = sorted({int(part[j]) for j in near} - {int(part[i])})
        if others:
            out[int(ids[i])] = tuple(others)
    return out
