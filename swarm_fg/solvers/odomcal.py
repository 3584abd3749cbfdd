"""Online odometry-scale calibration for the live smoother, outside the graph (an outer loop).

Some robots' odometry is biased: MRCLAM's iRobot Creates report v and omega some 5-10 % too
large. Estimating the scale as a graph variable (``self_calibrate_odometry``,
:mod:`swarm_fg.graph.selfcal`) ties one variable to every keyframe of its robot, so iSAM2's
cliques grow with the run. This module estimates the same per-robot (forward, angular) scale
from the smoother's *own* recent trajectory instead, and scales the odometry fed to the graph:

* every ``interval_s`` the smoothed keyframes of each robot from the last ``window_s`` seconds
  (all but the newest ``settle_s``, which measurements have not corrected yet) are cut into
  chords of ``chord_s``; for each chord the smoothed motion (translation in the chord start's
  frame, heading change) is compared with the motion the graph was given (the already scaled
  odometry, from the builder's track);
* the least-squares ratios ``sum(s . f) / sum(f . f)`` (translations; heading changes alike) say
  how much longer the given odometry is than what the measurements allow; the robot's scale is
  multiplied by ``ratio ** gain`` (limited per step and overall);
* odometry events that arrive afterwards carry the new scale: the correction is causal and the
  graph never changes retroactively.

A fixed point of this loop is a scale at which the measurements no longer pull the trajectory
away from the odometry, the unbiased scale in expectation; the pull is partial (the odometry
keeps its weight), so the loop converges over several windows rather than in one step. No
truth is used. Robots that have not moved or turned enough in the window keep their scale.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..core.events import Odometry
from ..graph.factors import pose_key

__all__ = ["OdometryScaleSettings", "OnlineOdometryScale", "from_settings", "smoother_inputs"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OdometryScaleSettings:
    """How the online odometry scale is estimated (SI units).

    The live tracker takes ``gain`` and ``window_s`` from its EstimatorSettings
    (``odometry_scale_online_gain`` 0.1, ``odometry_scale_online_window_s`` 120 s: the design
    values, see docs/mrclam.md) and the rest from here; the defaults here are a quicker loop
    for direct use.
    """

    interval_s: float = 10.0
    """Time between scale updates, s."""
    window_s: float = 60.0
    """Smoothed keyframes of the last this many seconds are compared with the odometry, s."""
    settle_s: float = 5.0
    """The newest keyframes (this many seconds) are left out: measurements have not corrected them yet, s."""
    chord_s: float = 5.0
    """Length of the keyframe chords compared (longer chords average the per-keyframe noise), s."""
    gain: float = 0.5
    """Fraction (as an exponent) of the measured ratio applied per update (< 1: damped loop)."""
    max_step: float = 0.02
    """Largest relative change of a scale per update."""
    bounds: tuple[float, float] = (0.8, 1.2)
    """Scales are kept within these bounds (dimensionless)."""
    min_distance_m: float = 1.0
    """Least distance driven in the window's chords before the forward scale is updated, m."""
    min_turn_rad: float = 1.5
    """Least angle turned in the window's chords before the angular scale is updated, rad."""
    initial: tuple[float, float] = (1.0, 1.0)
    """(forward, angular) scale every robot starts with."""
    estimate_omega_bias: bool = False
    """Also estimate a constant angular-rate offset (rad/s) per robot: true omega = angular scale *
    omega + offset (a heading drift while driving straight)."""
    max_omega_bias_radps: float = 0.01
    """Bound on the angular-rate offset, rad/s."""


@dataclass
class OnlineOdometryScale:
    """Per-robot (forward, angular) odometry scale, estimated from the smoother's trajectory.

    :meth:`apply` scales an incoming :class:`Odometry`; :meth:`update` re-estimates the scales
    at time ``t`` from keyframe estimates. ``history`` holds (t, robot, forward, angular) rows.
    """

    settings: OdometryScaleSettings = field(default_factory=OdometryScaleSettings)
    scales: dict[int, tuple[float, float]] = field(default_factory=dict)
    omega_bias: dict[int, float] = field(default_factory=dict)
    history: list[tuple[float, int, float, float]] = field(default_factory=list)
    t_next: float | None = None

    def scale_of(self, robot: int) -> tuple[float, float]:
        """Current (forward, angular) scale of ``robot``."""
        return self.scales.get(robot, self.settings.initial)

    def apply(self, event: Odometry) -> Odometry:
        """``event`` with its twist scaled by the robot's current scale (m/s, rad/s)."""
        corr = self._correction(event.robot)
        if corr is None:
            return event
        a, b, c = corr
        # the constructor, not dataclasses.replace, which is much dearer (this runs per odometry sample)
        return Odometry(
            event.t, event.robot, event.v_mps * a, event.omega_radps * b + c, event.v_left_mps, event.v_right_mps
        )

    def apply_arrays(self, robot: int, v_mps: np.ndarray, omega_radps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A block of ``robot``'s twists ((N,) m/s and rad/s) scaled like :meth:`apply`."""
        corr = self._correction(robot)
        if corr is None:
            return v_mps, omega_radps
        a, b, c = corr
        return v_mps * a, omega_radps * b + c

    def _correction(self, robot: int) -> tuple[float, float, float] | None:
        """(forward scale, angular scale, angular-rate offset rad/s) of ``robot``, None when identity."""
        a, b = self.scale_of(robot)
        c = self.omega_bias.get(robot, 0.0)
        return None if (a == 1.0 and b == 1.0 and c == 0.0) else (a, b, c)

    def due(self, t: float) -> bool:
        """True when an update is due at time ``t`` (s)."""
        if self.t_next is None:
            self.t_next = t + self.settings.interval_s
            return False
        return t >= self.t_next

    def update(
        self,
        t: float,
        robots: dict[
            int,
            tuple[
                list[float], Callable[[int], np.ndarray | None], Callable[[float, float], tuple[float, float, float]]
            ],
        ],
    ) -> None:
        """Re-estimate the scales at time ``t`` (s).

        ``robots`` maps a robot id to (keyframe times (K,) in s, ``pose(k) -> (3,) | None`` the
        smoothed world pose of keyframe k, ``given(t0, t1) -> (dx, dy, dtheta)`` the odometry
        motion the graph was given between two times, in the frame at t0).
        """
        s = self.settings
        self.t_next = t + s.interval_s
        n_chord = 1
        for rid, (kf_t, pose, given) in robots.items():
            t_hi = t - s.settle_s
            t_lo = t - s.window_s
            k_lo = bisect.bisect_left(kf_t, t_lo)
            k_hi = bisect.bisect_right(kf_t, t_hi) - 1
            if k_hi - k_lo < 2:
                continue
            # chord length in keyframes (keyframes are ~evenly spaced)
            dt_kf = (kf_t[k_hi] - kf_t[k_lo]) / max(k_hi - k_lo, 1)
            n_chord = max(1, int(round(s.chord_s / max(dt_kf, 1e-6))))
            sf = ff = sth = fth = 0.0
            sdt = fdt = dtdt = 0.0
            dist = turn = 0.0
            k = k_lo
            p0 = pose(k)
            while k + n_chord <= k_hi and p0 is not None:
                p1 = pose(k + n_chord)
                if p1 is None:
                    break
                c, sn = math.cos(p0[2]), math.sin(p0[2])
                dx, dy = p1[0] - p0[0], p1[1] - p0[1]
                smx, smy = c * dx + sn * dy, -sn * dx + c * dy
                smth = math.remainder(p1[2] - p0[2], 2.0 * math.pi)
                gx, gy, gth = given(kf_t[k], kf_t[k + n_chord])
                sf += smx * gx + smy * gy
                ff += gx * gx + gy * gy
                sth += smth * gth
                fth += gth * gth
                dtc = kf_t[k + n_chord] - kf_t[k]
                sdt += smth * dtc
                fdt += gth * dtc
                dtdt += dtc * dtc
                dist += math.hypot(gx, gy)
                turn += abs(gth)
                k += n_chord
                p0 = p1
            a, b = self.scale_of(rid)
            a_new, b_new = a, b
            if dist >= s.min_distance_m and ff > 0:
                a_new = self._step(a, sf / ff)
            c_old = c_new = self.omega_bias.get(rid, 0.0)
            if turn >= s.min_turn_rad and fth > 0:
                ratio = sth / fth
                if s.estimate_omega_bias:
                    # smoothed dtheta = ratio * given dtheta + offset * dt, least squares
                    det = fth * dtdt - fdt * fdt
                    if det > 1e-12 * max(fth * dtdt, 1e-300):
                        ratio = (sth * dtdt - sdt * fdt) / det
                        offset = (fth * sdt - fdt * sth) / det
                        step = s.gain * offset
                        lim = s.max_step * 0.1  # rad/s per update
                        step = min(max(step, -lim), lim)
                        c_new = min(max(c_old + step, -s.max_omega_bias_radps), s.max_omega_bias_radps)
                        self.omega_bias[rid] = c_new
                b_new = self._step(b, ratio)
            if (a_new, b_new) != (a, b) or c_new != c_old:
                self.scales[rid] = (a_new, b_new)
                self.history.append((float(t), int(rid), float(a_new), float(b_new)))
                log.debug("t=%.1f robot %d odometry scale (%.3f, %.3f)", t, rid, a_new, b_new)

    def _step(self, current: float, ratio: float) -> float:
        s = self.settings
        if not ratio > 0 or not math.isfinite(ratio):
            return current
        factor = ratio**s.gain
        factor = min(max(factor, 1.0 - s.max_step), 1.0 + s.max_step)
        return float(min(max(current * factor, s.bounds[0]), s.bounds[1]))

    def summary(self) -> dict[int, tuple[float, float]]:
        """Final (forward, angular) scale per robot that was updated."""
        return {int(r): (float(a), float(b)) for r, (a, b) in sorted(self.scales.items())}


def from_settings(selfcal) -> OnlineOdometryScale | None:
    """The online estimator a :class:`~swarm_fg.graph.settings.SelfCalSettings` asks for
    (``odometry_scale_online``), else None."""
    if not selfcal.odometry_scale_online:
        return None
    return OnlineOdometryScale(
        OdometryScaleSettings(
            gain=float(selfcal.odometry_scale_online_gain), window_s=float(selfcal.odometry_scale_online_window_s)
        )
    )


def smoother_inputs(
    smoother,
) -> dict[
    int, tuple[list[float], Callable[[int], np.ndarray | None], Callable[[float, float], tuple[float, float, float]]]
]:
    """What :meth:`OnlineOdometryScale.update` needs from a live
    :class:`swarm_fg.solvers.live.IncrementalSmoother`: per robot in the graph its keyframe
    times, its smoothed keyframe poses (None for keyframes not in the graph; with a fixed lag,
    keyframes that left the window keep their last estimate) and the odometry motion the graph
    was given (the builder's track)."""

    b = smoother.builder
    out = {}
    for rid in b.connected_robots():
        r = b.robots[rid]

        def pose(k: int, r=r, rid=rid) -> np.ndarray | None:
            if k < r.first_in_graph or k >= len(r.kf_t):
                return None
            # the smoother's estimate, or (fixed lag) the last one before the keyframe left the window
            return b.estimates.get(pose_key(rid, k))

        out[rid] = (r.kf_t, pose, r.track.delta)
    return out
