"""Live estimation with iSAM2: one incremental update per keyframe tick.

:class:`IncrementalSmoother` feeds events to a :class:`swarm_fg.graph.builder.GraphBuilder` and
hands each tick's increment (fresh factors and values only, never a factor twice) to
``gtsam.ISAM2`` or, with ``settings.fixed_lag_s``, to ``gtsam.IncrementalFixedLagSmoother``
(bounded memory). After each update it records every robot's live pose (the keyframe just
created, i.e. the latest smoothed keyframe composed with the odometry since) with its
world-frame covariance, and the update's wall-clock latency. The sequence of these live poses
is the causal estimate; :meth:`IncrementalSmoother.smoothed_estimate` gives the smoother's
final keyframe trajectories (equal to the batch solution in full-smoother mode).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Iterable

import gtsam
import numpy as np

from ..errors import EstimationError
from ..estimate import RobotTrajectory, SwarmEstimate
from ..events import Detection, Event, RunConfig
from ..graph.builder import GraphBuilder, GraphIncrement
from ..graph.factors import landmark_key
from .settings import EstimatorSettings

__all__ = ["IncrementalSmoother", "TickResult", "world_covariance", "robust_threshold"]

log = logging.getLogger(__name__)


def world_covariance(theta_rad: float, cov_tangent: np.ndarray) -> np.ndarray:
    """Rotate a Pose2 tangent-frame covariance (x, y, theta) into the world frame (3, 3)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    j = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = j @ np.asarray(cov_tangent) @ j.T
    return 0.5 * (out + out.T)


def robust_threshold(kernel: str, k: float) -> float:
    """Factor error (gtsam loss) above which a measurement counts as down-weighted (|e|_whitened > k)."""
    if kernel == "huber":
        return 0.5 * k * k
    if kernel == "cauchy":
        return 0.5 * k * k * math.log(2.0)
    return 0.5 * 9.0  # no kernel: flag beyond 3 sigma


@dataclass
class TickResult:
    """One live update: time ``t`` (s), live poses (3,) and world covariances (3, 3) per robot,
    detections used with outlier flags, update latency (s) and status figures."""

    t: float
    poses: dict[int, np.ndarray]
    covs: dict[int, np.ndarray]
    detections: tuple[tuple[int, Detection], ...]
    outliers: tuple[bool, ...]
    latency_s: float
    status: dict[str, Any] = field(default_factory=dict)


class IncrementalSmoother:
    """Causal iSAM2 (or fixed-lag) estimator over a time-ordered event stream.

    ``keep_graph=True`` also accumulates every factor and initial value handed to iSAM2 (for
    starting batch LM from this result, and for checks).
    """

    def __init__(self, config: RunConfig, settings: EstimatorSettings | None = None, keep_graph: bool = False) -> None:
        self.config = config
        self.settings = s = settings or EstimatorSettings()
        self.builder = GraphBuilder(config, s, live=True)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(s.relinearize_threshold)
        params.relinearizeSkip = s.relinearize_skip
        self.fixed_lag = s.fixed_lag_s is not None
        if self.fixed_lag:
            self._smoother = gtsam.IncrementalFixedLagSmoother(float(s.fixed_lag_s), params)
            self._isam = None
            self.builder.key_exists = lambda key: self._smoother.getISAM2().valueExists(key)
        else:
            self._smoother = None
            self._isam = gtsam.ISAM2(params)
        self.keep_graph = keep_graph
        self.all_factors = gtsam.NonlinearFactorGraph()
        self.all_values = gtsam.Values()
        self.results: list[TickResult] = []
        self.factors_added = 0
        self.updates = 0
        self._threshold = robust_threshold(s.robust, s.huber_k)
        self._any_update = False

    # -------------------------------------------------------------- feeding
    def feed(self, event: Event) -> list[TickResult]:
        """Take one event (time-ordered); returns the live updates of the ticks it completed."""
        out = []
        for t in self.builder.due_ticks(event.t):
            r = self._run_tick(t)
            if r is not None:
                out.append(r)
        self.builder.feed(event)
        return out

    def feed_all(self, events: Iterable[Event]) -> None:
        """Feed many events."""
        for e in events:
            self.feed(e)

    def finish(self, extra_iterations: int = 3) -> TickResult | None:
        """Run the last (partial) tick and let the smoother converge (full mode)."""
        res = None
        inc = self.builder.finish_tick()
        if inc is not None:
            res = self._apply(inc)
        if self._isam is not None and self._any_update:
            for _ in range(extra_iterations):
                self._isam.update()
        return res

    def _run_tick(self, t: float) -> TickResult | None:
        return self._apply(self.builder.tick(t))

    # -------------------------------------------------------------- updating
    def _apply(self, inc: GraphIncrement) -> TickResult | None:
        t0, c0 = time.perf_counter(), time.process_time()
        if not inc.empty:
            n_new = inc.factors.size()
            try:
                if self.fixed_lag:
                    stamps = gtsam.FixedLagSmootherKeyTimestampMap()
                    for key, kt in inc.key_times.items():
                        stamps.insert((key, float(kt)))
                    self._smoother.update(inc.factors, inc.values, stamps)
                else:
                    self._isam.update(inc.factors, inc.values)
            except RuntimeError as exc:
                raise EstimationError(f"iSAM2 update at t={inc.t:.3f} s failed: {exc}") from None
            self.factors_added += n_new
            self.updates += 1
            self._any_update = True
            if self.keep_graph:
                self.all_factors.push_back(inc.factors)
                self.all_values.insert(inc.values)
            for key in self.builder.refresh_keys(inc.t):
                self.builder.set_estimate(key, self._pose(key))
        if not inc.keyframes:
            return None
        poses: dict[int, np.ndarray] = {}
        covs: dict[int, np.ndarray] = {}
        for kf in inc.keyframes:
            p = self._pose(kf.key)
            poses[kf.robot] = p
            if self.settings.live_covariance:
                covs[kf.robot] = world_covariance(p[2], self._marginal(kf.key))
        outliers = tuple(self._is_outlier(inc, i) for i in inc.detection_factor_index)
        latency = time.perf_counter() - t0  # update, estimates, covariances: until the sinks can draw
        latency_cpu = time.process_time() - c0
        status = {
            "latency_s": latency,
            "latency_cpu_s": latency_cpu,
            "robots_connected": len(self.builder.connected_robots()),
            "factors": self.factors_added,
            "pending_detections": self.builder.pending_count(),
            "reference_robot": self.builder.reference_robot,
        }
        res = TickResult(inc.t, poses, covs, tuple(inc.detections), outliers, latency, status)
        self.results.append(res)
        return res

    def _pose(self, key: int) -> np.ndarray:
        src = self._smoother if self.fixed_lag else self._isam
        p = src.calculateEstimatePose2(key)
        return np.array([p.x(), p.y(), p.theta()])

    def _marginal(self, key: int) -> np.ndarray:
        src = self._smoother if self.fixed_lag else self._isam
        try:
            return np.asarray(src.marginalCovariance(key))
        except RuntimeError:
            return np.full((3, 3), np.nan)

    def _is_outlier(self, inc: GraphIncrement, index: int) -> bool:
        f = inc.factors.at(index)
        v = gtsam.Values()
        for key in f.keys():
            if gtsam.Symbol(key).chr() == ord("l"):
                src = self._smoother if self.fixed_lag else self._isam
                v.insert(key, np.asarray(src.calculateEstimatePoint2(key)))
            elif gtsam.Symbol(key).chr() in (ord("c"), ord("o")):  # self-calibration scales (graph.selfcal)
                src = self._smoother if self.fixed_lag else self._isam
                v.insert(key, np.asarray(src.calculateEstimateVector(key)))
            else:
                p = self._pose(key)
                v.insert(key, gtsam.Pose2(*p))
        return bool(f.error(v) > self._threshold)

    # -------------------------------------------------------------- results
    @property
    def factor_count(self) -> int:
        """Number of factors the smoother holds (equals :attr:`factors_added` in full mode)."""
        if self.fixed_lag:
            return int(self._smoother.getFactors().nrFactors())
        return int(self._isam.getFactorsUnsafe().nrFactors())

    def causal_estimate(self, method: str = "isam2") -> SwarmEstimate:
        """Each robot's live pose as known at each update time (the causal estimate)."""
        by_robot: dict[int, list[tuple[float, np.ndarray, np.ndarray | None]]] = {}
        for r in self.results:
            for rid, p in r.poses.items():
                by_robot.setdefault(rid, []).append((r.t, p, r.covs.get(rid)))
        trajs = {}
        for rid, rows in by_robot.items():
            t = np.array([row[0] for row in rows])
            poses = np.array([row[1] for row in rows])
            cov = None
            if all(row[2] is not None for row in rows):
                cov = np.array([row[2] for row in rows])
            trajs[rid] = RobotTrajectory(rid, t, poses, cov)
        lat = [r.latency_s for r in self.results]
        info = self.info()
        if self.builder.scale_keys and self._any_update:  # self-calibration (swarm_fg.graph.selfcal)
            from ..graph.selfcal import read_scales

            values = self.current_values()
            src = self._smoother.getISAM2() if self.fixed_lag else self._isam

            def _cov(key):
                try:
                    return np.asarray(src.marginalCovariance(key))
                except RuntimeError:
                    return None
            info.update(read_scales(self.config.robot_ids, values.exists, values.atVector, _cov))
        if self.builder.associator is not None:
            info["association"] = self.builder.associator.summary()
        info["latency_s"] = lat
        info["latency_cpu_s"] = [r.status["latency_cpu_s"] for r in self.results]
        info["update_times_s"] = [r.t for r in self.results]
        return SwarmEstimate(method, trajs, float(np.sum(lat)) if lat else 0.0, info)

    def smoothed_estimate(self, method: str = "isam2_smoothed", covariance: bool = False) -> SwarmEstimate:
        """The smoother's current estimate of every keyframe in the graph (full mode: all of them)."""
        trajs = {}
        for rid in self.builder.connected_robots() + [r for r in self.builder.robots if not self.builder.robots[r].connected]:
            kfs = [kf for kf in self.builder.keyframes_of(rid)]
            if self.fixed_lag:
                isam = self._smoother.getISAM2()
                kfs = [kf for kf in kfs if isam.valueExists(kf.key)]
            if not kfs:
                continue
            poses = np.array([self._pose(kf.key) for kf in kfs])
            cov = None
            if covariance:
                cov = np.array([world_covariance(p[2], self._marginal(kf.key)) for kf, p in zip(kfs, poses)])
            trajs[rid] = RobotTrajectory(rid, np.array([kf.t for kf in kfs]), poses, cov)
        return SwarmEstimate(method, trajs, float("nan"), self.info())

    def current_values(self) -> gtsam.Values:
        """All current variable estimates (full mode)."""
        if self.fixed_lag:
            return self._smoother.calculateEstimate()
        return self._isam.calculateEstimate()

    def landmark_estimate(self, landmark_id: int) -> np.ndarray | None:
        """Current estimate (2,) of a landmark in the graph, else None."""
        key = landmark_key(landmark_id)
        src = self._smoother.getISAM2() if self.fixed_lag else self._isam
        if not src.valueExists(key):
            return None
        return np.asarray(src.calculateEstimatePoint2(key))

    def info(self) -> dict[str, Any]:
        """JSON-able figures: counts of detections used/dropped, factors, robots joined or not."""
        b = self.builder
        joined = b.connected_robots()
        return {
            "counts": dict(b.counts),
            "factors_added": self.factors_added,
            "updates": self.updates,
            "keyframes": int(sum(len(b.keyframes_of(r)) for r in joined)),
            "robots_estimated": joined,
            "robots_not_placed": sorted(set(self.config.robot_ids) - set(joined)),
            "reference_robot": b.reference_robot,
            "pending_detections": b.pending_count(),
            "fixed_lag_s": self.settings.fixed_lag_s,
        }
