"""Live estimation with iSAM2: one incremental update per keyframe tick.

:class:`IncrementalSmoother` feeds events to a :class:`swarm_fg.graph.builder.GraphBuilder` and
hands each tick's increment (fresh factors and values only, never a factor twice) to
``gtsam.ISAM2`` or, with ``settings.isam2.fixed_lag_s``, to a fixed-lag smoother
(:mod:`swarm_fg.solvers.lag_smoother`, bounded memory) that by default marginalises what left
the window once the update's estimate is out, before the next event is fed
(``isam2.marginalize_between_updates``; if a tick follows with no event between, at its start). After each update it records every robot's live pose (the keyframe just
created, i.e. the latest smoothed keyframe composed with the odometry since) with its
world-frame covariance, and the update's wall-clock latency. The sequence of these live poses
is the causal estimate; :meth:`IncrementalSmoother.smoothed_estimate` gives the smoother's
final keyframe trajectories (equal to the batch solution in full-smoother mode).

A tick's latency covers what the tick must do: its keyframes and their odometry factors, the
detections that could not be built before it, the update and reading the estimates. The
factors of a scan's detections are built as the scan arrives (``settings.isam2.build_on_arrival``,
:meth:`swarm_fg.graph.builder.GraphBuilder.build_arrived`, in batches of
``ARRIVAL_BATCH_DETECTIONS``, each as it comes in the last ``ARRIVAL_FLUSH_S`` before the
tick) wherever the tick cannot change them, and each robot's keyframe of the next tick at its
last odometry sample before it (``GraphBuilder.prepare_ahead``): the same factors, with that
work (``arrival_build_cpu_s``) done between ticks. Outlier flags are computed for views only
(a :class:`swarm_fg.solvers.tracker.LiveTracker` without sinks skips them). The NIS of each
update's new detection factors (:mod:`swarm_fg.graph.residuals`; status ``nis_update``,
``nis_recent``, ``nis_run``; ``info["consistency"]``) is taken after the latency is measured, at
every update a view watches and at one update per ``NIS_SAMPLE_S`` otherwise.

Cost choices (why, with the measurements: ``docs/design-notes.md``, "Estimator settings"): the
live covariances of one update come from one computation for all robots, optionally rate-limited
per robot (``isam2.live_covariance_interval_s``): with a fixed lag, eliminating the rest of the
window (:func:`swarm_fg.solvers.marginals.window_marginals`); with the full smoother, a single
joint marginal query on the Bayes tree (per-key queries each rebuild the shortcuts iSAM2's
update invalidated). In fixed-lag mode iSAM2 reuses freed factor slots, and the builder forgets
odometry and estimates older than the lag and placement window, so memory stays bounded.

Why one module of ~580 lines: it is one class, the smoother's update loop, whose steps (feed,
tick, update, read live poses and covariances, fixed-lag fallback) share its state; the builder,
the marginals and the odometry scale loop it drives already live in their own modules.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import gtsam
import numpy as np

from ..core.errors import EstimationError, InputError
from ..core.estimate import RobotTrajectory, SwarmEstimate
from ..core.events import Detection, Event, Odometry, RunConfig, Scan
from ..graph.builder import ARRIVAL_BATCH_DETECTIONS, ARRIVAL_FLUSH_S, GraphBuilder
from ..graph.increment import TIME_TOLERANCE_S, GraphIncrement
from ..graph.residuals import NisStats, RunningNis, nis_of
from ..graph.selfcal import read_scales
from ..graph.settings import EstimatorSettings
from . import odomcal as _odomcal
from .lag_smoother import lag_smoother
from .marginals import window_marginals
from .sigma_learning import OnlineSigmas, keyframe_gap_s

_LANDMARK_CHR = ord("l")
#: the live status's recent NIS covers the updates of this many seconds
NIS_WINDOW_S = 30.0
#: without a view, NIS is taken at one update per this many seconds (s)
NIS_SAMPLE_S = 5.0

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
    if kernel == "gemanmcclure":
        return 0.25 * k * k
    if kernel == "tukey":
        return k * k / 6.0 * (1.0 - 1e-9)  # the loss saturates at k^2/6 from |e| = k on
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


class _Timings:
    """Per-update figures packed in one float64 array (5 columns, 40 bytes an update): time (s),
    latency wall and CPU (s), the iSAM2 update's CPU (s), the oldest covariance's age (s)."""

    NAMES = ("update_times_s", "latency_s", "latency_cpu_s", "update_cpu_s", "covariance_age_s")

    def __init__(self) -> None:
        self._rows = np.empty((256, len(self.NAMES)))
        self.count = 0

    def add(self, *row: float) -> None:
        """Append one update's row (in :attr:`NAMES` order)."""
        if self.count == len(self._rows):
            self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
        self._rows[self.count] = row
        self.count += 1

    @property
    def nbytes(self) -> int:
        """Bytes held (the array, grown by doubling)."""
        return int(self._rows.nbytes)

    def columns(self) -> dict[str, list[float]]:
        """Each column as a list of floats, by name."""
        return {name: self._rows[: self.count, j].tolist() for j, name in enumerate(self.NAMES)}


class IncrementalSmoother:
    """Causal iSAM2 (or fixed-lag) estimator over a time-ordered event stream.

    ``keep_graph=True`` also accumulates every factor and initial value handed to iSAM2 (for
    starting batch LM from this result, and for checks). ``update_interval_s > 0`` gathers the
    keyframe ticks' increments and updates once that much time (s) has passed since the last
    update (and at :meth:`finish`): fewer, larger updates for a batch initialisation; results
    then come per update, not per tick.
    """

    def __init__(
        self,
        config: RunConfig,
        settings: EstimatorSettings | None = None,
        keep_graph: bool = False,
        update_interval_s: float = 0.0,
        keep_history: bool = True,
    ) -> None:
        self.config = config
        #: keep every update's poses and covariances for :meth:`causal_estimate`; False (a port
        #: session, whose recording holds them): only each robot's newest and the per-update timings
        self.keep_history = keep_history
        self._timings = _Timings()
        self._latest: dict[int, tuple[float, np.ndarray, np.ndarray | None]] = {}
        self.update_interval_s = float(update_interval_s)
        self._pending: GraphIncrement | None = None
        #: compute each update's outlier flags (for views; a LiveTracker without sinks turns
        #: them off, and feed_log does while it runs: nobody sees those updates' flags)
        self.flag_outliers = True
        self._last_update_t: float | None = None
        self.settings = s = settings or EstimatorSettings()
        # an increment built at a tick reaches the smoother at the next update, up to so much later
        self.builder = GraphBuilder(
            config, s, live=True, update_delay_s=max(0.0, self.update_interval_s - s.odometry.keyframe_interval_s)
        )
        #: build a scan's factors as it arrives, not at the tick (settings.isam2.build_on_arrival; feed only)
        self.build_on_arrival = s.isam2.build_on_arrival
        # ... and each keyframe at its robot's last odometry sample before the tick (with an update
        # per tick: the estimates it starts from are those of the last update)
        self.builder.prepare_ahead = s.isam2.build_on_arrival and self.update_interval_s == 0.0
        self._scan_build_cpu_s = 0.0  # CPU s building scans' factors on arrival
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(s.isam2.relinearize_threshold)
        params.relinearizeSkip = s.isam2.relinearize_skip
        self.fixed_lag = s.isam2.fixed_lag_s is not None
        if self.fixed_lag:
            # marginalised factors leave empty slots in iSAM2's graph: reuse them (bounded memory)
            params.findUnusedFactorSlots = True
            self._smoother = lag_smoother(float(s.isam2.fixed_lag_s), params, s.isam2.marginalize_between_updates)
            self._isam = None
            self.builder.key_exists = lambda key: (
                self._smoother.value_exists(key) or (self._pending is not None and self._pending.values.exists(key))
            )
        else:
            self._smoother = None
            self._isam = gtsam.ISAM2(params)
        self.keep_graph = keep_graph
        self.all_factors = gtsam.NonlinearFactorGraph()
        self.all_values = gtsam.Values()
        self.all_detection_index: list[int] = []  # keep_graph: the detection factors' indices in all_factors
        self._last_values = gtsam.Values()  # keep_graph with fixed lag: see current_values
        #: every update's time, poses, covariances and status (detections/outliers only in what feed
        #: returns); without keep_history the newest update only
        self.results: list[TickResult] = []
        self.factors_added = 0
        self.updates = 0
        self._threshold = robust_threshold(s.noise.robust, s.noise.huber_k)
        self._any_update = False
        self._cov_cache: dict[int, tuple[float, np.ndarray]] = {}  # robot -> (time, tangent cov) of its last marginal
        self._pose_cache: dict[int, np.ndarray] = {}  # key -> estimate since the last update
        self.covariance_updates = 0
        #: isam2.live_covariance_between_updates: the last update's keyframes (robot, key) whose
        #: marginals are still to be taken, and the CPU s those took (outside every latency)
        self._cov_after: tuple[float, list[tuple[int, int]]] | None = None
        self.between_updates_cov_cpu_s = 0.0
        #: fixed lag: the last update's marginalisation (SplitLagSmoother.marginalize) is still to
        #: be done, once its estimate is out; and the CPU s those took (outside the latencies)
        self._marginalize_due = False
        self.marginalize_cpu_s = 0.0
        #: online odometry-scale outer loop (settings.selfcal.odometry_scale_online), None when off
        self.odometry_scale = _odomcal.from_settings(s.selfcal)
        self.builder.estimates.fetch = self._estimate_of
        #: online sensor-sigma learning (settings.isam2.learn_sigmas_every_s), None when off
        self.sigmas = None
        if s.isam2.learn_sigmas_every_s > 0:
            # under a fixed lag a detection is predicted after half the lag, and every half lag,
            # while its keyframes are still in the window
            lag = s.isam2.fixed_lag_s
            settle = 2.0 if lag is None else min(2.0, 0.5 * lag)
            self.sigmas = OnlineSigmas(
                s.isam2.learn_sigmas_every_s, settle_s=settle, predict_every_s=None if lag is None else settle
            )
        #: NIS of each update's new detection factors at the estimate just after it (graph.residuals)
        self.nis = RunningNis(NIS_WINDOW_S)
        #: compute it at all (off for the causal smoother that only starts batch LM)
        self.compute_nis = True
        self._next_nis_t = -math.inf

    @property
    def arrival_build_cpu_s(self) -> float:
        """CPU time (s) spent building factors ahead of their ticks (scans' detections as they
        arrive, keyframes at their robots' last odometry sample before the tick): outside the
        ticks' latencies."""
        return self._scan_build_cpu_s + self.builder.prepare_cpu_s

    # -------------------------------------------------------------- feeding
    def feed(self, event: Event) -> list[TickResult]:
        """Take one event (time-ordered); returns the live updates of the ticks it completed."""
        self._between_updates()
        out = self._advance(event.t)
        if self.odometry_scale is not None and isinstance(event, Odometry):
            event = self.odometry_scale.apply(event)
        if isinstance(event, Scan):
            self._take_scan(event)
        else:
            self.builder.feed(event)
        if self.build_on_arrival:
            if isinstance(event, Scan):
                c0 = time.process_time()
                self.builder.build_arrived(event.t, ARRIVAL_BATCH_DETECTIONS, ARRIVAL_FLUSH_S)
                self._scan_build_cpu_s += time.process_time() - c0
            elif isinstance(event, Odometry):
                if self.builder.scans_waiting_odometry:  # the stream moved past their detections
                    c0 = time.process_time()
                    self.builder.build_arrived(event.t, ARRIVAL_BATCH_DETECTIONS, ARRIVAL_FLUSH_S)
                    self._scan_build_cpu_s += time.process_time() - c0
        return out

    def feed_all(self, events: Iterable[Event]) -> None:
        """Feed many events."""
        for e in events:
            self.feed(e)

    def feed_log(
        self,
        odometry: Mapping[int, tuple[np.ndarray, np.ndarray, np.ndarray]],
        scans: Sequence[Scan],
        on_progress: Callable[[int], None] | None = None,
    ) -> None:
        """Feed a whole log at once: the same updates as :meth:`feed_all` of its time-ordered
        events, with each robot's odometry between two ticks integrated as one numpy block.

        ``odometry`` maps a robot id to (t (N,) s, v (N,) m/s, omega (N,) rad/s), times
        increasing; ``scans`` time-ordered. ``on_progress(n)`` is told how many events were
        consumed since its last call. The updates' outlier flags (for sinks, which a whole-log
        feed has none of) are not computed.
        """
        flag, self.flag_outliers = self.flag_outliers, False
        try:
            self._feed_log(odometry, scans, on_progress)
        finally:
            self.flag_outliers = flag

    def _feed_log(
        self,
        odometry: Mapping[int, tuple[np.ndarray, np.ndarray, np.ndarray]],
        scans: Sequence[Scan],
        on_progress: Callable[[int], None] | None,
    ) -> None:
        eps = TIME_TOLERANCE_S
        scan_t = np.fromiter((sc.t for sc in scans), dtype=float, count=len(scans))
        if len(scan_t) > 1 and np.any(np.diff(scan_t) < 0.0):
            i = int(np.flatnonzero(np.diff(scan_t) < 0.0)[0])
            raise InputError(
                f"the scans are not in time order: t={scan_t[i + 1]} s after t={scan_t[i]} s "
                "(each stream of a run must be sorted by time)"
            )
        streams = {
            rid: (np.asarray(t, dtype=float), np.asarray(v, dtype=float), np.asarray(w, dtype=float))
            for rid, (t, v, w) in odometry.items()
        }
        shifted = {rid: st[0] + eps for rid, st in streams.items()}
        pos = {rid: 0 for rid in streams}
        n_scans, js = len(scans), 0

        def take_odometry(rid: int, k: int) -> int:
            """Feed robot ``rid``'s samples from its position up to (not including) index ``k``; how many."""
            t, v, w = streams[rid]
            i = pos[rid]
            if k <= i:
                return 0
            vb, wb = v[i:k], w[i:k]
            if self.odometry_scale is not None:
                vb, wb = self.odometry_scale.apply_arrays(rid, vb, wb)
            self.builder.feed_odometry_block(rid, t[i:k], vb, wb)
            pos[rid] = k
            return k - i

        while True:
            self._between_updates()
            heads = [st[0][pos[rid]] for rid, st in streams.items() if pos[rid] < len(st[0])]
            if js < n_scans:
                heads.append(scans[js].t)
            if not heads:
                return
            t_e = float(min(heads))
            self._advance(t_e)
            t_tick = self.builder.next_tick_time
            if t_tick is None:
                t_tick = t_e + 2.0 * eps  # the very first event: just the events at its time
            done = 0
            for rid in streams:
                # the samples that do not make the next tick due (it is due once t + eps >= its time)
                done += take_odometry(rid, int(np.searchsorted(shifted[rid], t_tick, side="left")))
            while js < n_scans and scans[js].t + eps < t_tick:
                self._take_scan(scans[js])
                js += 1
                done += 1
            if not done:
                # eps is below the float spacing of times past ~1e7 s (a host or Unix clock), so t + eps == t: take
                # the events at t_e themselves, or this loop would never move on
                for rid, st in streams.items():
                    done += take_odometry(rid, int(np.searchsorted(st[0], t_e, side="right")))
                while js < n_scans and scans[js].t <= t_e:
                    self._take_scan(scans[js])
                    js += 1
                    done += 1
            if on_progress is not None and done:
                on_progress(done)

    def _take_scan(self, scan: Scan) -> None:
        self.builder.feed(scan)
        if self.sigmas is not None:
            self.sigmas.note(scan)

    def _advance(self, t: float) -> list[TickResult]:
        """Run the ticks due before an event at time ``t`` (s) and, after them, the online
        odometry-scale update when due; returns the ticks' live updates."""
        out = []
        for t_tick in self.builder.due_ticks(t):
            r = self._run_tick(t_tick)
            if r is not None:
                out.append(r)
        if self.odometry_scale is not None and out and self.odometry_scale.due(out[-1].t):
            self.odometry_scale.update(out[-1].t, _odomcal.smoother_inputs(self))
        if self.sigmas is not None and out and self.sigmas.due(out[-1].t):
            self._learn_sigmas(out[-1].t)
        return out

    def _learn_sigmas(self, t: float) -> None:
        """Re-fit the sensor sigmas at run time ``t`` (s) from the settled detections' residuals at
        the current estimate, and build the next detections with them."""
        max_gap = keyframe_gap_s(self.settings.odometry.keyframe_interval_s)
        horizon = self.sigmas.horizon(t)
        t_min = math.inf if horizon is None else horizon - max_gap  # nothing to predict: no keyframes
        keyframes = {}
        for rid in self.builder.connected_robots():
            held = [
                (kf.t, self._pose(kf.key))
                for kf in self.builder.keyframes_of(rid)
                if kf.t >= t_min and self._held.valueExists(kf.key)
            ]
            if held:
                keyframes[rid] = (np.array([h[0] for h in held]), np.array([h[1] for h in held]))
        fit = self.sigmas.update(t, self.builder.odometry_tracks(), keyframes, self.builder.landmarks or None, max_gap)
        if fit is not None:
            self.builder.set_sensor_noise(fit.applied_to(self.builder.settings.noise))

    def finish(self, extra_iterations: int = 3) -> TickResult | None:
        """Run the last (partial) tick and let the smoother converge (full mode)."""
        res = None
        inc = self.builder.finish_tick()
        if self._pending is not None:
            inc = self._pending if inc is None else self._pending.absorb(inc)
            self._pending = None
        if inc is not None:
            res = self._apply(inc)
        if self._isam is not None and self._any_update:
            for _ in range(extra_iterations):
                self._isam.update()
            self._pose_cache = {}
        return res

    def _run_tick(self, t: float) -> TickResult | None:
        t0, c0 = time.perf_counter(), time.process_time()  # latency includes building the tick's factors
        inc = self.builder.tick(t)
        if self.update_interval_s > 0.0:
            # several ticks' increments in one update (batch initialisation: the fixed-lag update
            # re-eliminates the whole window, so its cost is per update, not per factor)
            self._pending = inc if self._pending is None else self._pending.absorb(inc)
            if self._last_update_t is not None and t < self._last_update_t + self.update_interval_s - TIME_TOLERANCE_S:
                return None
            inc, self._pending = self._pending, None
            self._last_update_t = t
        return self._apply(inc, t0, c0)

    # -------------------------------------------------------------- updating
    def _apply(self, inc: GraphIncrement, t0: float | None = None, c0: float | None = None) -> TickResult | None:
        if t0 is None or c0 is None:
            t0, c0 = time.perf_counter(), time.process_time()
        self._pose_cache = {}  # estimates change with every update
        update_cpu = 0.0
        if not inc.empty:
            n_new = inc.factors.size()
            cu = time.process_time()
            try:
                if self.fixed_lag:
                    self._marginalize_owed()  # the last update's, if no event came between the two
                    self._smoother.update(inc.factors, inc.values, inc.key_times)
                    self._marginalize_due = True
                else:
                    self._isam.update(inc.factors, inc.values)
            except RuntimeError as exc:
                raise EstimationError(f"iSAM2 update at t={inc.t:.3f} s failed: {exc}") from None
            update_cpu = time.process_time() - cu
            self.factors_added += n_new
            self.updates += 1
            self._any_update = True
            if self.keep_graph:
                self._keep_increment(inc)
            self.builder.estimates.invalidate()
            if self.fixed_lag and self.odometry_scale is not None:
                # keep the estimates of keyframes about to leave the window: the scale loop
                # compares a longer stretch of smoothed trajectory than the lag holds
                for key in self.builder.keyframes_leaving(inc.t):
                    self.builder.estimates.get(key)
        if not inc.keyframes:
            return None
        poses: dict[int, np.ndarray] = {}
        covs: dict[int, np.ndarray] = {}
        for kf in inc.keyframes:
            poses[kf.robot] = self._pose(kf.key)
        cov_age = None
        if self.settings.isam2.live_covariance:
            covs, cov_age = self._live_covariances(inc.t, inc.keyframes, poses)
        # NIS at every update a view watches (the flags need the same values), else sampled every
        # NIS_SAMPLE_S: it costs ~13 % of a whole-log replay's CPU at every update (MRCLAM)
        want_nis = self.compute_nis and (self.flag_outliers or inc.t >= self._next_nis_t - TIME_TOLERANCE_S)
        # the detections' values inside the latency only when the flags (for a view) need them
        det_factors, det_values, det_judged = (
            self._detection_values(inc) if inc.detection_factor_index and self.flag_outliers else ([], None, [])
        )
        outliers = self._outlier_flags(det_factors, det_values, det_judged) if self.flag_outliers and det_judged else ()
        latency = (
            time.perf_counter() - t0
        )  # the tick's factors, update, estimates, covariances: until the sinks can draw
        latency_cpu = time.process_time() - c0
        # consistency figures (outside the latency: for reporting, not for drawing)
        if want_nis and not self.flag_outliers and inc.detection_factor_index:
            det_factors, det_values, det_judged = self._detection_values(inc)
        tick_nis = nis_of(det_factors, det_values) if want_nis and det_factors else NisStats()
        if want_nis:
            self.nis.add(inc.t, tick_nis)
            self._next_nis_t = inc.t + NIS_SAMPLE_S
        recent = self.nis.recent()
        status = {
            "latency_s": latency,
            "latency_cpu_s": latency_cpu,
            "update_cpu_s": update_cpu,  # the iSAM2 / fixed-lag update alone (CPU), inside latency_cpu_s
            "robots_connected": len(self.builder.connected_robots()),
            "factors": self.factors_added,
            "pending_detections": self.builder.pending_count(),
            "reference_robot": self.builder.reference_robot,
        }
        # NIS per dof of the inlier detection factors at the estimate (graph.residuals; ~0.95 when
        # the measurement sigmas are right): this update's, the last NIS_WINDOW_S, the run so far;
        # a figure without factors behind it is left out
        for name, value in (
            ("nis_update", tick_nis.nis_mean),
            ("nis_recent", recent.nis_mean),
            ("nis_run", self.nis.total.nis_mean),
            ("nis_inlier_fraction_recent", recent.inlier_fraction),
        ):
            if math.isfinite(value):
                status[name] = float(value)
        if cov_age is not None:
            status["covariance_age_s"] = cov_age
        res = TickResult(inc.t, poses, covs, tuple(inc.detections), outliers, latency, status)
        # the detections and outlier flags are for the sinks (in the returned result); the kept record
        # drops them so a long run's memory grows by the poses only (~50 MB/h less at 20 robots)
        kept = replace(res, detections=(), outliers=())
        if self.keep_history:
            self.results.append(kept)
        else:
            self.results = [kept]
            self._timings.add(inc.t, latency, latency_cpu, update_cpu, cov_age or 0.0)
            for rid, p in poses.items():
                self._latest[rid] = (inc.t, p, covs.get(rid))
        return res

    def _keep_increment(self, inc: GraphIncrement) -> None:
        """keep_graph: add the increment to the whole graph. With a fixed lag, an anchor
        marginalised out and seen again comes back as a new variable with its prior: the whole
        graph keeps the first (one variable, one prior). Every variable's estimate as it was last
        in the window is kept for :meth:`current_values`."""
        again = [k for k in inc.values.keys() if self.all_values.exists(k)]
        det = set(inc.detection_factor_index)
        if not again:
            offset = self.all_factors.size()
            self.all_detection_index.extend(offset + i for i in inc.detection_factor_index)
            self.all_factors.push_back(inc.factors)
            self.all_values.insert(inc.values)
            fresh = inc.values
        else:
            skip = set(again)
            for i in range(inc.factors.size()):
                f = inc.factors.at(i)
                keys = f.keys()
                if not (len(keys) == 1 and keys[0] in skip):
                    if i in det:
                        self.all_detection_index.append(self.all_factors.size())
                    self.all_factors.push_back(f)
            fresh = gtsam.Values(inc.values)
            for k in again:
                fresh.erase(k)
            self.all_values.insert(fresh)
        if self.fixed_lag:
            self._last_values.insert(fresh)
            self._last_values.update(self._smoother.calculate_estimate())

    @property
    def _held(self) -> gtsam.ISAM2:
        """The iSAM2 instance holding the graph: the fixed-lag smoother's window, or the full one."""
        if self.fixed_lag:
            return self._smoother.isam
        assert self._isam is not None  # full mode always has one
        return self._isam

    def _pose(self, key: int) -> np.ndarray:
        """Current estimate (3,) of a pose key, cached until the next update (the outlier check of
        every new detection asks for the same few keyframes again and again)."""
        cached = self._pose_cache.get(key)
        if cached is not None:
            return cached
        src = self._held
        p = src.calculateEstimatePose2(key)
        out = self._pose_cache[key] = np.array([p.x(), p.y(), p.theta()])
        return out

    def _estimate_of(self, key: int) -> np.ndarray | None:
        """The smoother's current estimate of a pose ((3,)) or landmark ((2,)) key, None when it
        does not hold the key (not yet added, or marginalised out); what the builder reads."""
        src = self._held
        if not src.valueExists(key):
            return None
        if gtsam.Symbol(key).chr() == _LANDMARK_CHR:
            return np.asarray(src.calculateEstimatePoint2(key))
        return self._pose(key)

    def _between_updates(self) -> None:
        """What the last update left, now that its estimate is out: the builder's housekeeping and
        (``isam2.live_covariance_between_updates``) the marginals of that update's keyframes."""
        self.builder.housekeep()
        self._marginalize_owed()
        if self._cov_after is None:
            return
        (t, due), self._cov_after = self._cov_after, None
        c0 = time.process_time()
        for (robot, _), cov in zip(due, self._marginals([key for _, key in due])):
            self._cov_cache[robot] = (t, cov)
        self.covariance_updates += 1
        self.between_updates_cov_cpu_s += time.process_time() - c0

    def _marginalize_owed(self) -> None:
        """Fixed lag: marginalise what the last update left older than the window, if not done yet."""
        if not self._marginalize_due:
            return
        self._marginalize_due = False
        c0 = time.process_time()
        try:
            gone = self._smoother.marginalize()
        except RuntimeError as exc:
            raise EstimationError(f"fixed-lag marginalisation failed: {exc}") from None
        if gone:
            self._pose_cache = {}
            self.builder.estimates.invalidate()
        self.marginalize_cpu_s += time.process_time() - c0

    def _live_covariances(
        self, t: float, keyframes: list, poses: dict[int, np.ndarray]
    ) -> tuple[dict[int, np.ndarray], float]:
        """World-frame covariances (3, 3) of the live keyframes and the oldest one's age (s).

        The robots due (all with ``live_covariance_interval_s == 0``) get exact marginals from one
        computation for all of them (:meth:`_marginals`); the others carry their last
        tangent-frame marginal rotated to their current heading. With
        ``isam2.live_covariance_between_updates`` only a robot without one is due now; every
        keyframe's marginal is taken after the update (:meth:`_between_updates`), for the next.
        """
        interval = self.settings.isam2.live_covariance_interval_s
        after = self.settings.isam2.live_covariance_between_updates
        due = [
            kf
            for kf in keyframes
            if kf.robot not in self._cov_cache
            or (not after and (interval <= 0.0 or t - self._cov_cache[kf.robot][0] >= interval - 1e-9))
        ]
        if after:
            self._cov_after = (t, [(kf.robot, kf.key) for kf in keyframes])
        if due:
            for kf, cov in zip(due, self._marginals([kf.key for kf in due])):
                self._cov_cache[kf.robot] = (t, cov)
            self.covariance_updates += 1
        covs, age = {}, 0.0
        scale = self._covariance_scale()
        for kf in keyframes:
            t_c, cov = self._cov_cache[kf.robot]
            covs[kf.robot] = scale * world_covariance(poses[kf.robot][2], cov)
            age = max(age, t - t_c)
        return covs, age

    def _covariance_scale(self) -> float:
        """Factor on the reported covariances (``noise.covariance_scale[_landmarks]``: anchored or not)."""
        return self.settings.noise.covariance_scale_for(bool(self.builder.landmarks))

    def _marginals(self, keys: list[int]) -> list[np.ndarray]:
        """Tangent-frame marginal covariances (3, 3) of ``keys`` (NaN where gtsam cannot).

        Fixed lag: by eliminating the rest of the window (:func:`window_marginals`: cheaper than
        iSAM2's joint query, whose tree is ordered for marginalisation); full smoother: one joint
        query on the Bayes tree, whose newest keys sit at its root.
        """
        if self.fixed_lag and keys:
            isam = self._held
            try:
                return window_marginals(isam.getFactorsUnsafe(), isam.getLinearizationPoint(), keys)
            except RuntimeError:
                pass
        if len(keys) > 1:
            src = self._held
            try:
                joint = src.jointMarginalCovariance(gtsam.KeyVector(keys))
                return [np.asarray(joint.at(k, k)) for k in keys]
            except RuntimeError:
                pass
        return [self._marginal(k) for k in keys]

    def _marginal(self, key: int) -> np.ndarray:
        src = self._held
        try:
            return np.asarray(src.marginalCovariance(key))
        except RuntimeError:
            return np.full((3, 3), np.nan)

    def _detection_values(self, inc: GraphIncrement) -> tuple[list, gtsam.Values, list[bool]]:
        """The increment's detection factors whose keys the smoother still holds, one Values of the
        current estimate of every key they touch, and for each of the increment's detection factors
        whether it was kept."""
        src = self._held
        factors = [inc.factors.at(i) for i in inc.detection_factor_index]
        # a fixed-lag smoother marginalises a variable older than its window as it is added (a detection
        # tied to an old keyframe of a robot placed late): such a factor is not judged
        judged = [all(src.valueExists(k) for k in f.keys()) for f in factors]
        factors = [f for f, ok in zip(factors, judged) if ok]
        v = gtsam.Values()
        for f in factors:
            for key in f.keys():
                if v.exists(key):
                    continue
                kind = gtsam.Symbol(key).chr()
                if kind == ord("l"):
                    v.insert(key, np.asarray(src.calculateEstimatePoint2(key)))
                elif kind in (ord("c"), ord("b"), ord("o")):  # self-calibration scales (graph.selfcal)
                    v.insert(key, np.asarray(src.calculateEstimateVector(key)))
                else:
                    p = self._pose(key)
                    v.insert(key, gtsam.Pose2(float(p[0]), float(p[1]), float(p[2])))
        return factors, v, judged

    def _outlier_flags(self, factors: list, v: gtsam.Values, judged: list[bool]) -> tuple[bool, ...]:
        """For each new detection factor (``judged`` marks those :meth:`_detection_values` kept, in
        the increment's order): is its error at the current estimate beyond the robust kernel's
        threshold (for the live view)? An unjudged factor is not flagged."""
        flags = iter([bool(f.error(v) > self._threshold) for f in factors])
        return tuple(next(flags) if ok else False for ok in judged)

    # -------------------------------------------------------------- results
    @property
    def factor_count(self) -> int:
        """Number of factors the smoother holds (equals :attr:`factors_added` in full mode)."""
        if self.fixed_lag:
            return self._smoother.factor_count()
        return int(self._isam.getFactorsUnsafe().nrFactors())

    def causal_estimate(self, method: str = "isam2") -> SwarmEstimate:
        """Each robot's live pose as known at each update time (the causal estimate).

        Covariances (world frame) are exact marginals at each update unless
        ``settings.isam2.live_covariance_interval_s > 0`` (then up to that old, rotated to the current
        heading; ``info["covariance_age_s"]`` per update), absent with ``live_covariance=False``.
        Without ``keep_history``: each robot's newest pose only (the per-update figures in ``info``
        cover every update).
        """
        by_robot: dict[int, list[tuple[float, np.ndarray, np.ndarray | None]]] = {}
        if self.keep_history:
            for r in self.results:
                for rid, p in r.poses.items():
                    by_robot.setdefault(rid, []).append((r.t, p, r.covs.get(rid)))
        else:
            by_robot = {rid: [row] for rid, row in self._latest.items()}
        trajs = {}
        for rid, rows in by_robot.items():
            t = np.array([row[0] for row in rows])
            poses = np.array([row[1] for row in rows])
            cov = None
            if all(row[2] is not None for row in rows):
                cov = np.array([row[2] for row in rows])
            trajs[rid] = RobotTrajectory(rid, t, poses, cov)
        if self.keep_history:
            timings = {
                "update_times_s": [r.t for r in self.results],
                "latency_s": [r.latency_s for r in self.results],
                "latency_cpu_s": [r.status["latency_cpu_s"] for r in self.results],
                "update_cpu_s": [r.status.get("update_cpu_s", 0.0) for r in self.results],
                # age (s) of the oldest covariance of each update (0 with live_covariance_interval_s = 0)
                "covariance_age_s": [r.status.get("covariance_age_s", 0.0) for r in self.results],
            }
        else:
            timings = self._timings.columns()
        lat = timings["latency_s"]
        info = self.info()
        if self.builder.scale_keys and self._any_update:  # self-calibration (swarm_fg.graph.selfcal)
            values = self.current_values()
            src = self._held

            def _cov(key):
                try:
                    return np.asarray(src.marginalCovariance(key))
                except RuntimeError:
                    return None

            info.update(read_scales(self.config.robot_ids, values.exists, values.atVector, _cov))
        if self.builder.associator is not None:
            info["association"] = self.builder.associator.summary()
        if self.odometry_scale is not None:
            info["odometry_scale_online"] = {
                "final": {r: list(v) for r, v in self.odometry_scale.summary().items()},
                "history": [list(row) for row in self.odometry_scale.history],
            }
        if not self.settings.isam2.live_covariance:
            del timings["covariance_age_s"]
        info.update(timings)
        return SwarmEstimate(method, trajs, float(np.sum(lat)) if lat else 0.0, info)

    def smoothed_estimate(self, method: str = "isam2_smoothed", covariance: bool = False) -> SwarmEstimate:
        """The smoother's current estimate of every keyframe in the graph (full mode: all of them)."""
        trajs = {}
        for rid in self.builder.connected_robots() + [
            r for r in self.builder.robots if not self.builder.robots[r].connected
        ]:
            kfs = [kf for kf in self.builder.keyframes_of(rid)]
            if self.fixed_lag:
                isam = self._held
                kfs = [kf for kf in kfs if isam.valueExists(kf.key)]
            if not kfs:
                continue
            poses = np.array([self._pose(kf.key) for kf in kfs])
            cov = None
            if covariance:
                scale = self._covariance_scale()
                cov = np.array([scale * world_covariance(p[2], self._marginal(kf.key)) for kf, p in zip(kfs, poses)])
            trajs[rid] = RobotTrajectory(rid, np.array([kf.t for kf in kfs]), poses, cov)
        return SwarmEstimate(method, trajs, float("nan"), self.info())

    def current_values(self) -> gtsam.Values:
        """All current variable estimates. Fixed lag: those in the window, or with
        ``keep_graph`` every variable ever added, at its estimate when it was last in the window
        (how a causal smoother left it: a starting point for batch LM)."""
        if self.fixed_lag:
            if self.keep_graph:
                return gtsam.Values(self._last_values)
            return self._smoother.calculate_estimate()
        return self._isam.calculateEstimate()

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
            "fixed_lag_s": self.settings.isam2.fixed_lag_s,
            "live_covariance": self.settings.isam2.live_covariance,
            "live_covariance_interval_s": self.settings.isam2.live_covariance_interval_s,
            "covariance_updates": self.covariance_updates,
            "arrival_build_cpu_s": self.arrival_build_cpu_s,
            "between_updates_covariance_cpu_s": self.between_updates_cov_cpu_s,
            "marginalize_cpu_s": self.marginalize_cpu_s,
            # each update's new detection factors just after that update (graph.residuals)
            "consistency": self.nis.total.summary(),
            # the online sensor-sigma fits (settings.isam2.learn_sigmas_every_s): run time and model
            "learned_sigmas": [{"t_s": t, **f.summary()} for t, f in self.sigmas.fits] if self.sigmas else [],
        }
