"""Initialisation from a stream of scans: the earliest window that determines the configuration.

A window starts at the first scan and grows scan by scan (in arrival order). Every detection of
another *robot* becomes a :class:`RelObservation`; self-detections (target == observer),
detections of landmarks and detections without an identity (``target is None``) are dropped.
As soon as every robot has seen at least one other robot (needed for its heading) and the
paper's count holds, windows are tried: that first window, then the whole window (if even
that does not determine everyone, it is the answer), then a bisection between them for the
earliest "ok" (adding observations never makes a swarm less determined), so at most about
log2(scans) + 2 solves. One
round (every robot's first half-sweep, about 1.05 s) usually suffices.

The robots move during the window, so the poses are a blend over it (a small error the
smoother removes later). ``t_ref`` is the arrival time of the last scan used: the moment the
estimate became available, the time a causal tracker can start from.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from ..core.errors import InputError
from ..core.events import RunConfig, Scan
from .direct import direct_estimate
from .rigidity import paper_count_ok
from .types import DirectResult, RelObservation

__all__ = ["initialize_from_scans", "observations_from_scans"]


def _scan_observations(scan: Scan, robots: frozenset[int]) -> list[RelObservation]:
    """Robot-to-robot observations of one scan, self-detections included (direct_estimate counts and drops them)."""
    return [
        RelObservation(scan.robot, d.target, d.range_m, d.bearing_rad)
        for d in scan.detections
        if d.target is not None and d.target in robots and d.is_usable()
    ]


def observations_from_scans(config: RunConfig, scans: Sequence[Scan]) -> list[RelObservation]:
    """All robot-to-robot observations in ``scans`` (self, landmark and unidentified detections dropped)."""
    robots = frozenset(config.robot_ids)
    out: list[RelObservation] = []
    for scan in scans:
        if scan.robot in robots:
            out.extend(ob for ob in _scan_observations(scan, robots) if ob.observer != ob.target)
    return out


def initialize_from_scans(
    config: RunConfig, scans: Sequence[Scan], max_window_s: float = 10.0, **kwargs: object
) -> tuple[float, DirectResult]:
    """Direct estimate from the earliest window of scans that determines all robots.

    Returns ``(t_ref, result)``: ``t_ref`` (s) is the arrival time of the last scan used. If no
    window of at most ``max_window_s`` (s, from the first scan's arrival) determines every
    robot, the result for the whole window is returned (status "under_determined", the robots
    still unconstrained listed). A registry robot that neither sees nor is seen anywhere in the
    window does not hold the others back: the earliest window that determines the rest is used,
    and that robot is listed unconstrained (status "under_determined"), to join when it appears.
    ``kwargs`` go to :func:`direct_estimate` (sigmas, loss, n_starts...).
    Raises InputError when there are no scans or ``max_window_s`` is negative.
    """
    if max_window_s < 0:
        raise InputError(f"max_window_s must be >= 0, got {max_window_s}")
    ids_set = set(config.robot_ids)
    ordered = sorted((s for s in scans if s.robot in ids_set and s.is_finite()), key=lambda s: s.t)
    if not ordered:
        raise InputError("no scans from the run's robots to initialise from")
    robots = frozenset(config.robot_ids)
    t_first = ordered[0].t
    window = [scan for scan in ordered if scan.t - t_first <= max_window_s]
    # a registry robot that neither sees nor is seen in the whole window (switched off, out of range) cannot be
    # determined by it: the others are not kept waiting for it; it is reported unconstrained and joins later
    per_scan = [_scan_observations(scan, robots) for scan in window]
    present = {r for obs in per_scan for ob in obs if ob.observer != ob.target for r in (ob.observer, ob.target)}
    ids = tuple(r for r in config.robot_ids if r in present) if present else config.robot_ids
    absent = [r for r in config.robot_ids if r not in ids]
    observations: list[RelObservation] = []
    ends: list[int] = []  # observation count after each scan
    gate = len(window)  # first scan index after which the cheap necessary conditions hold
    pairs: set[tuple[int, int]] = set()
    observers: set[int] = set()
    for k, obs in enumerate(per_scan):
        for ob in obs:
            observations.append(ob)
            if ob.observer != ob.target:
                pairs.add((ob.observer, ob.target))
                observers.add(ob.observer)
        ends.append(len(observations))
        if gate == len(window) and len(observers) == len(ids) and paper_count_ok(len(ids), len(pairs)):
            gate = k

    def solve(k: int) -> DirectResult:
        return direct_estimate(ids, observations[: ends[k]], **kwargs)  # type: ignore[arg-type]

    def reported(res: DirectResult) -> DirectResult:
        if not absent or res.status == "failed":
            return res
        return dataclasses.replace(
            res,
            status="under_determined",
            unconstrained=tuple(sorted({*res.unconstrained, *absent})),
            message=f"{res.message}; robots {absent} neither saw nor were seen in the first {max_window_s:g} s",
        )

    last = len(window) - 1
    if gate < last:
        first = solve(gate)
        if first.status == "ok":
            return window[gate].t, reported(first)
    full = solve(last)
    if full.status != "ok" or gate >= last:
        return window[last].t, reported(full)
    # more observations never make a swarm less determined: bisect for the earliest window
    lo, hi, best = gate + 1, last, full
    while lo < hi:
        mid = (lo + hi) // 2
        res = solve(mid)
        if res.status == "ok":
            hi, best = mid, res
        else:
            lo = mid + 1
    return window[hi].t, reported(best)
