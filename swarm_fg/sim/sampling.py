"""Sweep sampling: for every observer-target pair, the half-sweep sample nearest the target.

Within one odometry step every robot's twist is constant, so the poses at each sample's own
time are exact arcs (:func:`swarm_fg.sim.kinematics.arc`). :func:`sample_range` evaluates a run
of samples of every robot at once and keeps, per pair, the sample whose sensor direction is
nearest the target's (jittered) direction in :class:`SweepState`.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.convert import wrap_angle
from .hardware import SAMPLE_PERIOD_S, sensor_directions_deg, wrap_deg
from .kinematics import arc

__all__ = ["SweepState", "Pairs", "last_sample_before", "sample_range"]


class SweepState:
    """Per-observer bookkeeping of the current half-sweep: the best sample per target so far."""

    def __init__(self, n: int) -> None:
        self.delta = np.full((n, n), np.inf)  # |angle to nearest sensor direction| at best sample, deg
        self.t = np.zeros((n, n))
        self.dist = np.zeros((n, n))
        self.bearing = np.zeros((n, n))  # true bearing at the best sample, rad CCW
        self.row_deg = np.zeros((n, n))  # sensor direction of the best sample, deg CW
        self.los_deg = np.zeros((n, n))  # direction target -> observer in the target's frame, deg CCW
        self.jitter = np.zeros((n, n))  # per-sweep bearing jitter, deg
        self.t_start = np.full(n, np.nan)

    def reset(self, i: int, t_start: float, jitter: np.ndarray) -> None:
        """Start observer ``i``'s next half-sweep at ``t_start`` with bearing offsets ``jitter`` (deg)."""
        self.delta[i] = np.inf
        self.t_start[i] = t_start
        self.jitter[i] = jitter


class Pairs:
    """Observer -> target pairs that can be within range during a step, grouped by observer (CSR)."""

    def __init__(self, near: np.ndarray) -> None:
        self.obs, self.tgt = np.nonzero(near)  # row-major: sorted by observer
        self.degree = np.count_nonzero(near, axis=1)
        self.start = np.cumsum(self.degree) - self.degree
        self.n = len(near)


def last_sample_before(phase: np.ndarray, t_limit: float) -> np.ndarray:
    """Per robot, the index of its last sweep sample with time ``phase + k * T < t_limit``."""
    k = np.floor((t_limit - phase) / SAMPLE_PERIOD_S).astype(np.int64)
    k = np.where(phase + (k + 1) * SAMPLE_PERIOD_S < t_limit, k + 1, k)
    return np.where(phase + k * SAMPLE_PERIOD_S >= t_limit, k - 1, k)


def sample_range(
    pairs: Pairs,
    first: np.ndarray,
    last: np.ndarray,
    phase: np.ndarray,
    t_tick: float,
    pose: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    sweeps: SweepState,
    max_range_m: float,
) -> None:
    """Sweep samples ``first[i]..last[i]`` of every robot i (all in the current half-sweep of i).

    The samples fall in the odometry step starting at ``t_tick``, with poses ``pose`` (N, 3) and
    true twists ``v``, ``w`` (N,): every robot's pose at a sample's time is an exact arc. For
    each observer-target pair the sample whose sensor direction is nearest the target's
    (jittered) direction is kept in ``sweeps`` if it beats the sweep's best so far.
    """
    count = np.maximum(last - first + 1, 0)
    per_obs = count * pairs.degree
    total = int(per_obs.sum())
    if total == 0:
        return
    # expand (observer, sample k, target) triples
    obs_of = np.repeat(np.arange(pairs.n), per_obs)
    local = np.arange(total) - np.repeat(np.cumsum(per_obs) - per_obs, per_obs)
    deg = pairs.degree[obs_of]
    k = local // deg
    po = obs_of
    pt = pairs.tgt[pairs.start[obs_of] + local % deg]
    sample = first[po] + k
    t_obs = phase[po] + sample * SAMPLE_PERIOD_S
    dt = t_obs - t_tick
    both = np.concatenate([po, pt])
    x, y, th = arc(pose[both], v[both], w[both], np.concatenate([dt, dt]))
    p = len(po)
    dx, dy = x[p:] - x[:p], y[p:] - y[:p]
    dist = np.hypot(dx, dy)
    world = np.arctan2(dy, dx)
    bearing = world - th[:p]
    dir_cw = -np.degrees(bearing) + sweeps.jitter[po, pt]
    s0, s1 = sensor_directions_deg(sample)
    d0 = np.abs(wrap_deg(dir_cw - s0))
    d1 = np.abs(wrap_deg(dir_cw - s1))
    use1 = d1 < d0
    delta = np.where(use1, d1, d0)
    cand = np.nonzero(dist <= max_range_m)[0]
    if len(cand) == 0:
        return
    # best sample per pair among this call's samples, then against the sweep so far
    key = po[cand] * pairs.n + pt[cand]
    order = np.lexsort((delta[cand], key))
    ks = key[order]
    best = cand[order[np.concatenate([[True], ks[1:] != ks[:-1]])]]
    best = best[delta[best] < sweeps.delta[po[best], pt[best]]]
    if len(best) == 0:
        return
    o, j = po[best], pt[best]
    sweeps.delta[o, j] = delta[best]
    sweeps.t[o, j] = t_obs[best]
    sweeps.dist[o, j] = dist[best]
    sweeps.bearing[o, j] = wrap_angle(bearing[best])
    sweeps.row_deg[o, j] = np.where(use1, s1, s0)[best] % 360.0
    sweeps.los_deg[o, j] = np.degrees(world[best] + math.pi - th[p:][best])
