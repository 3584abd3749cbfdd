"""The causal factor-graph builder shared by the live (iSAM2) and batch (LM) solvers.

Events go in in time order (:meth:`GraphBuilder.feed`); at every keyframe tick
``T_k = t_origin + k * keyframe_interval_s`` the builder emits one :class:`GraphIncrement`: the
new factors and new variables only (never a factor twice), which the live solver hands to iSAM2
and the batch solver accumulates for Levenberg-Marquardt. Both solvers therefore optimise the
very same factors.

The builder orchestrates a tick; the jobs are its collaborators, each with its settings group:

* :class:`~swarm_fg.graph.keyframes.Keyframes` (``odometry``): odometry intake, a keyframe per
  robot and tick, odometry factors between keyframes;
* :class:`~swarm_fg.graph.joining.Joining` (``placement``): the gauge and joining robots (a robot
  enters the graph only once detections against robots/landmarks already in it place it
  unambiguously; until then its keyframes, odometry and detections wait);
  :class:`~swarm_fg.graph.shared_bins.SharedBins` (``association``) for shared beacon bins;
* a :class:`~swarm_fg.graph.detection_forms.DetectionForm` (``detections``), chosen once: how a
  detection at its own sample time (``timing="per_detection"``) or at the scan's arrival
  (``"snap"``) becomes a factor;
* :class:`~swarm_fg.graph.fixed_lag.LagWindow` (``isam2.fixed_lag_s``): what a tick's factors may
  still reference, and what can be forgotten.

Gauge: with anchors (``RunConfig.landmarks`` and ``use_landmarks``) the landmark priors;
otherwise a prior on the first keyframe of a reference robot chosen when the first usable
robot-to-robot detection appears. Self-detections, unidentified targets (``target is None``),
unknown ids, landmark detections in relative mode, detections outside a robot's odometry span
and (fixed-lag) detections of poses already marginalised are dropped and counted in
:attr:`GraphBuilder.counts`.

Why one module of ~530 lines: it only orchestrates a tick (intake, ordering, handing detections
to their form); keyframes, joining, shared bins, detection forms and the lag window are in their
own modules.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..core.events import Detection, Event, Odometry, RunConfig, Scan
from .detection_forms import ConstantLandmarkForm, ReadyDetection, choose_detection_form
from .factors import landmark_key, landmark_prior, pose_key
from .fixed_lag import LagWindow
from .increment import TIME_TOLERANCE_S, GraphIncrement, KeyframeRef
from .joining import Joining, WaitingDetection
from .keyframes import AuxiliaryPoses, Keyframes
from .odometry import OdometryTrack
from .settings import EstimatorSettings, NoiseSettings
from .state import GraphState, RobotState

__all__ = [
    "ARRIVAL_BATCH_DETECTIONS",
    "ARRIVAL_FLUSH_S",
    "GraphBuilder",
    "GraphIncrement",
    "KeyframeRef",
    "TIME_TOLERANCE_S",
]

_EPS_T = TIME_TOLERANCE_S

#: the live tracker builds arrived scans' factors ahead of the tick (GraphBuilder.build_arrived)
#: once they hold this many detections: the numpy passes over a batch have a fixed cost, and
#: below ~30 odometry queries the scalar path is used (odometry._VECTOR_MIN_QUERIES)
ARRIVAL_BATCH_DETECTIONS = 32
#: ... and in the last this many seconds before the tick, every ready scan as it arrives (so
#: that little is left for the tick), s
ARRIVAL_FLUSH_S = 0.25


class GraphBuilder:
    """Turns a time-ordered event stream into per-tick factor-graph increments (see module doc).

    ``estimates`` maps gtsam keys of variables in the graph to their current estimates
    ((3,) poses, (2,) landmark points): the builder seeds it with initial values, a live solver
    sets its ``fetch`` and invalidates it after each update (:class:`EstimateCache`).
    """

    def __init__(
        self,
        config: RunConfig,
        settings: EstimatorSettings | None = None,
        live: bool = False,
        update_delay_s: float = 0.0,
    ) -> None:
        """``live``: built tick by tick for a live smoother (its defaults differ from batch's);
        ``update_delay_s``: with a fixed lag, how much later than its tick an increment may reach
        the smoother (one update for several ticks), s: the lag floor moves up by it."""
        self.config = config
        self.settings = s = settings or EstimatorSettings()
        det = s.detections
        #: anchors as constants (unary factors) rather than variables (see settings.landmark_model)
        self.landmark_constant = det.landmark_model == "constant" or (det.landmark_model == "auto" and live)
        #: keyframe detections' target-pose grid, s (detections.target_pose_grid_s; None: the
        #: keyframe interval live, i.e. the target's keyframe with its motion folded in; 0 in batch)
        self.target_grid_s = (
            det.target_pose_grid_s
            if det.target_pose_grid_s is not None
            else (s.odometry.keyframe_interval_s if live else 0.0)
        )
        self.lag = LagWindow(
            s.isam2.fixed_lag_s,
            s.odometry.keyframe_interval_s,
            s.placement.placement_window_s,
            update_delay_s,
            s.selfcal.odometry_scale_online_window_s if s.selfcal.odometry_scale_online else None,
        )
        self.state = st = GraphState(self.lag, s.odometry.max_extrapolation_s)
        self.landmarks = {lm.id: lm for lm in config.landmarks} if s.placement.use_landmarks else {}
        self._landmark_ids_all = {lm.id for lm in config.landmarks}
        self._landmark_refresh: dict[int, float] = {}  # landmark id -> last timestamp given
        self._known_robot_ids = set(config.robot_ids)
        self.keyframes = Keyframes(s.odometry, s.selfcal, st)
        self.aux = AuxiliaryPoses(st)
        self.joining = Joining(config, s.placement, s.noise, st, self.keyframes, self.landmarks)
        self.form = choose_detection_form(s.noise, det, s.selfcal, st, self.aux, self.target_grid_s)
        self.landmark_form = (
            ConstantLandmarkForm(s.noise, det, st, self.aux, self.landmarks) if self.landmark_constant else None
        )
        #: frequency-reuse data association (swarm_fg.graph.shared_bins), None = "given"
        self.shared_bins = None
        if s.association.mode != "given":
            from .shared_bins import SharedBins

            self.shared_bins = SharedBins(config, s.association, s.noise, s.placement, det, st, self.joining, self.aux)
        self._per_detection = det.timing == "per_detection"
        #: per-pair sigma factors for time-correlated measurement errors (graph.correlation)
        self.correlation = s.noise.pair_correlation()
        self._scans: list[Scan] = []
        self._pending: list[WaitingDetection] = []
        #: the next tick's increment, begun by :meth:`build_arrived` before the tick
        self._ahead: GraphIncrement | None = None
        self._ready_scans: set[int] = set()  # id() of the scans among those found ready
        self._ready_detections = 0  # their detections
        self._tick_scans: set[int] = set()  # id() of those that must wait for the tick
        #: scans whose factors :meth:`build_arrived` built ahead of their tick
        self.scans_built_on_arrival = 0
        #: scans the last :meth:`build_arrived` found waiting for odometry (the next event may free them)
        self.scans_waiting_odometry = 0
        #: build each robot's keyframe at its last odometry sample before the tick (a live tracker
        #: that updates at every tick sets it; see :meth:`Keyframes.prepare`)
        self.prepare_ahead = False
        self.t_origin: float | None = None
        self._tick_index = 0
        self.t_last_event: float | None = None
        self.factors_added = 0

    # ------------------------------------------------------------------ shared state
    @property
    def robots(self) -> dict[int, RobotState]:
        """Every robot seen, by id."""
        return self.state.robots

    @property
    def estimates(self):
        """Current estimates of the variables in the graph (an :class:`EstimateCache`)."""
        return self.state.estimates

    @property
    def counts(self) -> dict[str, int]:
        """Detections used and dropped (by reason), odometry gaps and invalid samples."""
        return self.state.counts

    @property
    def scale_keys(self) -> set[int]:
        """Self-calibration variables handed out (swarm_fg.graph.selfcal)."""
        return self.state.scale_keys

    @property
    def key_exists(self):
        """Set by a fixed-lag solver: whether a key is still a variable (not marginalised)."""
        return self.state.key_exists

    @key_exists.setter
    def key_exists(self, fn) -> None:
        self.state.key_exists = fn

    @property
    def t_last_tick(self) -> float | None:
        """Time of the last tick (s), None before it."""
        return self.state.t_last_tick

    @property
    def update_delay_s(self) -> float:
        """See the constructor."""
        return self.lag.update_delay_s

    @property
    def gauge_fixed(self) -> bool:
        """Whether the gauge is fixed (robots can join)."""
        return self.joining.gauge_fixed

    @property
    def reference_robot(self) -> int | None:
        """The robot whose first keyframe fixes the gauge (relative mode)."""
        return self.joining.reference_robot

    @property
    def associator(self):
        """The frequency-reuse :class:`~swarm_fg.graph.association.Associator`, None = "given"."""
        return None if self.shared_bins is None else self.shared_bins.associator

    @property
    def keyframes_prepared(self) -> int:
        """Keyframes built ahead of their tick and used by it."""
        return self.keyframes.keyframes_prepared

    @property
    def prepare_cpu_s(self) -> float:
        """CPU time (s) spent building keyframes ahead (used or not)."""
        return self.keyframes.prepare_cpu_s

    # ------------------------------------------------------------------ intake
    @property
    def next_tick_time(self) -> float | None:
        """Time of the next keyframe tick (s), None before the first sensor event."""
        if self.t_origin is None:
            return None
        return self.t_origin + (self._tick_index + 1) * self.settings.odometry.keyframe_interval_s

    def due_ticks(self, t: float) -> list[float]:
        """Tick times <= ``t`` not yet processed (call :meth:`tick` for each before feeding an event at ``t``)."""
        out = []
        if self.t_origin is None:
            return out
        k = self._tick_index + 1
        dt = self.settings.odometry.keyframe_interval_s
        while self.t_origin + k * dt <= t + _EPS_T:
            out.append(self.t_origin + k * dt)
            k += 1
        return out

    def feed(self, event: Event) -> None:
        """Take one event (Odometry and Scan are used; others ignored). Ticks must be run first."""
        if isinstance(event, Odometry):
            if not event.is_finite():
                self.counts["odometry_invalid"] += 1  # dropped: the robot's previous twist holds on
                return
            self._start(event.t)
            r = self.keyframes.add_sample(
                event.robot, event.t, event.v_mps, event.omega_radps, event.blind is True, event.presumed is True
            )
            if self.prepare_ahead and r.connected and r.active:
                self.keyframes.prepare(r, self.next_tick_time)
        elif isinstance(event, Scan):
            self._start(event.t)
            self._scans.append(event)
        else:
            return
        self.t_last_event = event.t if self.t_last_event is None else max(self.t_last_event, event.t)

    def feed_odometry_block(self, robot: int, t: np.ndarray, v_mps: np.ndarray, omega_radps: np.ndarray) -> None:
        """Take a robot's odometry samples (each (N,): times in s, increasing; m/s; rad/s) at once:
        the same as feeding them one by one as :class:`Odometry` events when no tick is due
        before the last of them (the caller splits blocks at ticks)."""
        t = np.asarray(t, dtype=float)
        ok = np.isfinite(t) & np.isfinite(v_mps) & np.isfinite(omega_radps)
        if not ok.all():
            self.counts["odometry_invalid"] += int(len(t) - ok.sum())  # dropped: the previous twist holds on
            t, v_mps, omega_radps = t[ok], np.asarray(v_mps)[ok], np.asarray(omega_radps)[ok]
        if len(t) == 0:
            return
        self._start(float(t[0]))
        self.keyframes.add_block(robot, t, v_mps, omega_radps)
        t_end = float(t[-1])
        self.t_last_event = t_end if self.t_last_event is None else max(self.t_last_event, t_end)

    def _start(self, t: float) -> None:
        if self.t_origin is None:
            self.t_origin = t

    # ------------------------------------------------------------------ tick
    def tick(self, t: float) -> GraphIncrement:
        """Create keyframes at ``t``, turn waiting scans into factors, place joining robots.
        The increment includes what :meth:`build_arrived` built for this tick beforehand."""
        self.housekeep()  # normally done since the last tick
        inc, self._ahead = (self._ahead or GraphIncrement(t=t)), None
        inc.t = t
        self.state.t_last_tick = t
        if self.t_origin is not None and t > self.t_origin:
            self._tick_index = max(
                self._tick_index,
                int(math.floor((t - self.t_origin) / self.settings.odometry.keyframe_interval_s + 1e-9)),
            )
        self.keyframes.make(t, inc)
        self._take_scans(t)
        joining, shared = self.joining, self.shared_bins
        if not joining.gauge_fixed:
            # with shared bins, every candidate counts for choosing the reference robot
            extra = shared.candidates_as_detections() if shared is not None else []
            joining.fix_gauge(t, inc, self._pending + extra if extra else self._pending)
        if joining.gauge_fixed:
            if shared is not None:
                shared.place(t, inc, self._pending)
                shared.resolve(t, inc, self._pending)
            else:
                joining.place_robots(t, inc, self._pending)
            self._add_ready_detections(t, inc)
        self._prune(t)
        self.factors_added += inc.factors.size()
        return inc

    def build_arrived(self, t_now: float, min_detections: int = 1, flush_s: float = 0.0) -> int:
        """Turn the waiting scans whose factors the next tick cannot change into factors now,
        into that tick's increment (returned by :meth:`tick`), once they hold at least
        ``min_detections`` detections, or at any count from ``flush_s`` before that tick on
        (``t_now``: the stream's time, s); returns how many scans were built.

        A live tracker calls this as scans arrive, so that building their factors is not part
        of the tick's latency. Between two ticks nothing the factors depend on changes (the
        estimates change only at an update, the keyframes and who is in the graph only at a
        tick), so they are the factors the tick would build, as long as every detection of the
        scan is either dropped whatever happens or between robots (or a robot and a landmark)
        already in the graph, at a time before the next tick that both robots' odometry covers
        (no extrapolation, no gap awaiting a keyframe) and whose keyframes are inside the lag.
        A scan found ready stays ready until the tick. Anything else (before the gauge is
        fixed, frequency reuse, robots still joining) waits for the tick.
        """
        self.scans_waiting_odometry = 0  # (else each odometry sample would call this again for nothing)
        if not self._scans or not self.joining.gauge_fixed or self.shared_bins is not None:
            return 0
        t_next = self.next_tick_time
        for scan in self._scans:
            key = id(scan)
            if key in self._ready_scans or key in self._tick_scans:
                continue
            # a scan waiting only for more odometry is checked again at the next arrival
            why = self._scan_wait(scan, t_next)
            if why is None:
                self._ready_scans.add(key)
                self._ready_detections += len(scan.detections)
            elif why == "tick":
                self._tick_scans.add(key)
            else:
                self.scans_waiting_odometry += 1
        if not self._ready_scans or (self._ready_detections < min_detections and t_now < t_next - flush_s):
            return 0
        ready = [scan for scan in self._scans if id(scan) in self._ready_scans]
        self._scans = [scan for scan in self._scans if id(scan) not in self._ready_scans]
        self._ready_scans.clear()  # (the scans waiting for the tick stay marked)
        self._ready_detections = 0
        if self._ahead is None:
            self._ahead = GraphIncrement(t=t_next)
        waiting, self._pending = self._pending, []
        for scan in ready:
            for d in scan.detections:
                self._classify(scan, d)
        self._add_ready_detections(t_next, self._ahead)
        self._pending = waiting + self._pending  # empty unless a check above missed a case
        self.scans_built_on_arrival += len(ready)
        return len(ready)

    def _scan_wait(self, scan: Scan, t_next: float) -> str | None:
        """None when :meth:`build_arrived` may build ``scan``'s factors before the tick at
        ``t_next`` (s); else what it waits for: "odometry" (a robot's samples do not reach a
        detection yet) or "tick" (only the tick can change what stops it)."""
        floor = self.lag.floor(t_next)
        max_ex = self.settings.odometry.max_extrapolation_s
        wait = None
        for d in scan.detections:
            if d.target is None or d.target == scan.robot:
                continue  # dropped at any time
            is_lm = d.target in self._landmark_ids_all
            if is_lm and d.target not in self.landmarks:
                continue
            t_eval = d.t if self._per_detection else scan.t
            if t_eval >= t_next - _EPS_T:
                return "tick"
            for rid in (scan.robot,) if is_lm else (scan.robot, d.target):
                r = self.robots.get(rid)
                # who is in the graph, keyframes and gaps change at ticks only
                if (
                    r is None
                    or not r.connected
                    or not r.kf_t
                    or t_eval < r.track.t_first - _EPS_T
                    or (r.resume_t is not None and r.resume_t > r.kf_t[-1] + _EPS_T)
                ):
                    return "tick"
                j = r.keyframe_before(t_eval)
                if j < r.first_in_graph or r.kf_t[j] < floor - _EPS_T:
                    return "tick"
                # events come in time order: once the stream is past t_eval no sample at or before it
                # can come, and the held twist integrates to t_eval as the tick would (only within
                # the extrapolation bound: beyond it the tick's decision depends on later samples)
                if t_eval > r.track.t_last and (
                    t_eval >= self.t_last_event - _EPS_T or t_eval > r.track.t_last + max_ex - _EPS_T
                ):
                    wait = "odometry"
        return wait

    def finish_tick(self) -> GraphIncrement | None:
        """A last tick at the latest event time when it is past the last tick (end of the run);
        at the last tick's time again when scans arrived at that very time after it."""
        if self.t_last_event is None:
            return None
        t_last_tick = self.state.t_last_tick
        if t_last_tick is not None and self.t_last_event <= t_last_tick + _EPS_T:
            if not self._scans and self._ahead is None:
                return None
            return self.tick(t_last_tick)
        return self.tick(self.t_last_event)

    # ------------------------------------------------------------------ detections
    def _take_scans(self, t: float) -> None:
        keep: list[Scan] = []
        direct = not self.joining.gauge_fixed and self.settings.placement.initializer == "direct"
        for scan in self._scans:
            if scan.t > t + _EPS_T:
                keep.append(scan)
                continue
            if direct:
                self.joining.init_scans.append(scan)
            if self.shared_bins is not None:
                self.shared_bins.associator.note_scan(scan.robot, scan.t)
            for d in scan.detections:
                self._classify(scan, d)
        self._scans = keep
        self._ready_scans.clear()
        self._tick_scans.clear()
        self._ready_detections = 0
        self.scans_waiting_odometry = 0  # the tick took them

    def _classify(self, scan: Scan, d: Detection) -> None:
        c = self.counts
        c["detections_total"] += 1
        if not d.is_usable():
            c["dropped_invalid"] += 1  # a NaN/inf value or a range that is not positive (as the UKF drops them)
            return
        if d.target is None:
            if self.shared_bins is not None and d.bin is not None and self.shared_bins.queue(scan, d, self._pending):
                return
            c["dropped_ambiguous_identity"] += 1
            return
        if d.target == scan.robot:
            c["dropped_self"] += 1
            return
        is_lm = d.target in self._landmark_ids_all
        if is_lm and d.target not in self.landmarks:
            c["dropped_landmark_unused"] += 1
            return
        if not is_lm and d.target not in self._known_robot_ids and d.target not in self.robots:
            c["dropped_unknown_target"] += 1
            return
        t_eval = d.t if self._per_detection else scan.t
        obs = self.robots.get(scan.robot)
        if obs is None:
            c["dropped_before_odometry"] += 1
            return
        why = self.state.odometry_gap_reason(obs, t_eval)
        if why is None and not is_lm:
            tgt = self.robots.get(d.target)
            why = "dropped_before_odometry" if tgt is None else self.state.odometry_gap_reason(tgt, t_eval)
        if why is not None:
            c[why] += 1
            return
        factors = (
            self.correlation.sigma_factors(scan.robot, d.target, d.t)
            if is_lm or not self.settings.noise.correlation_landmarks_only
            else (1.0, 1.0)
        )
        self._pending.append(WaitingDetection(t_eval, scan.robot, d.target, is_lm, d, factors))

    def _add_ready_detections(self, t: float, inc: GraphIncrement) -> None:
        """The waiting detections between robots (or a robot and a landmark) in the graph become
        factors of the chosen form; those outside the lag are dropped, the others keep waiting."""
        floor = self.lag.floor(t)
        keep: list[WaitingDetection] = []
        form, landmark_form = self.form, self.landmark_form
        for p in self._pending:
            ro = self.robots[p.observer]
            if not ro.connected or (not p.is_landmark and not self.robots[p.target].connected):
                keep.append(p)
                continue
            ja = ro.keyframe_before(p.t)
            if ja < ro.first_in_graph or ro.kf_t[ja] < floor - _EPS_T:
                self.counts["dropped_outside_lag"] += 1
                continue
            rt = jb = None
            if not p.is_landmark:
                rt = self.robots[p.target]
                jb = rt.keyframe_before(p.t)
                if jb < rt.first_in_graph or rt.kf_t[jb] < floor - _EPS_T:
                    self.counts["dropped_outside_lag"] += 1
                    continue
            sr, sb = self.settings.noise.sigmas(p.det.range_m)
            sr, sb = sr * p.sigma_factors[0], sb * p.sigma_factors[1]
            if p.is_landmark and landmark_form is not None:
                landmark_form.add(ReadyDetection(p, ro, ja, None, None, sr, sb, None), inc, t)
                continue
            tkey = self._ensure_landmark(p.target, t, inc) if p.is_landmark else None
            form.add(ReadyDetection(p, ro, ja, rt, jb, sr, sb, tkey), inc, t)
        self._pending = keep
        form.flush(inc)

    def _ensure_landmark(self, lid: int, t: float, inc: GraphIncrement) -> int:
        """Landmark ``lid``'s variable (with its prior, once, or again after it left the window)."""
        key = landmark_key(lid)
        alive = lid in self._landmark_refresh and (self.key_exists is None or self.key_exists(key))
        if not alive and not inc.values.exists(key):
            lm = self.landmarks[lid]
            xy = np.array([lm.x_m, lm.y_m])
            inc.values.insert(key, xy)
            inc.factors.push_back(
                landmark_prior(key, xy, max(lm.sigma_m, self.settings.detections.landmark_sigma_floor_m))
            )
            self.estimates[key] = xy
        inc.key_times[key] = t
        self._landmark_refresh[lid] = t
        return key

    # ------------------------------------------------------------------ fixed lag
    def _prune(self, t: float) -> None:
        # waiting detections of robots that never join are kept for the placement window only
        # in fixed-lag mode (older ones could not be added anyway); in full mode they are kept so
        # a late joiner's history is complete
        self.aux.trim(max(self.lag.floor(t), t - 2.0 * self.settings.placement.placement_window_s))
        if self.lag.full:
            return
        self._pending = self.lag.drop_stale(self._pending, t, self.counts)

    def housekeep(self) -> None:
        """Fixed lag: drop the odometry and estimates the last tick left out of reach
        (:meth:`LagWindow.forget`). A live tracker calls this once the tick's estimate is out (at
        the next event), so it is not part of the tick's latency; the next tick does it otherwise."""
        self.lag.housekeep(self.robots, self.estimates)

    # ------------------------------------------------------------------ solver side
    def keyframes_leaving(self, t: float) -> list[int]:
        """Fixed lag: keys of the keyframes the next update (one keyframe interval after ``t``,
        s) may marginalise, with a margin of two intervals; empty in full mode."""
        return self.lag.keyframes_leaving(self.robots, t)

    def pending_count(self) -> int:
        """Detections still waiting for a robot to join."""
        return len(self._pending)

    def set_sensor_noise(self, noise: NoiseSettings) -> None:
        """Build the detections from now on with ``noise``'s sigmas (the factors already built keep
        theirs); frequency-reuse association keeps gating with the sigmas it started with."""
        self.settings = replace(self.settings, noise=noise)
        for part in (self.joining, self.form, self.landmark_form, self.shared_bins):
            if part is not None:
                part.noise = noise

    def odometry_tracks(self) -> dict[int, OdometryTrack]:
        """Each robot's odometry track (robot id -> :class:`~swarm_fg.graph.odometry.OdometryTrack`)."""
        return {rid: r.track for rid, r in self.robots.items()}

    def connected_robots(self) -> list[int]:
        """Ids of robots in the graph."""
        return sorted(r.rid for r in self.robots.values() if r.connected)

    def keyframes_of(self, rid: int) -> list[KeyframeRef]:
        """All keyframes of robot ``rid`` in the graph."""
        r = self.robots[rid]
        if not r.connected:
            return []
        return [KeyframeRef(rid, k, r.kf_t[k], pose_key(rid, k)) for k in range(r.first_in_graph, len(r.kf_t))]
