"""The causal factor-graph builder shared by the live (iSAM2) and batch (LM) solvers.

Events go in in time order (:meth:`GraphBuilder.feed`); at every keyframe tick
``T_k = t_origin + k * keyframe_interval_s`` the builder emits one :class:`GraphIncrement`: the
new factors and new variables only (never a factor twice), which the live solver hands to iSAM2
and the batch solver accumulates for Levenberg-Marquardt. Both solvers therefore optimise the
very same factors.

Model (see ``factors`` and ``odometry``):

* a ``Pose2`` keyframe per robot at its first odometry time and then at every tick while its
  odometry is live (last message no older than ``max_extrapolation_s``); consecutive keyframes
  are joined by one ``BetweenFactorPose2`` of the exactly integrated zero-order-hold odometry
  with its propagated covariance (inflated across an odometry gap), robust against slip;
* each detection relates the observer's and the target's poses at the detection's own sample
  time (``timing="per_detection"``) or at the scan's arrival time (``"snap"``), through
  odometry offsets from their latest keyframes before that time;
* gauge: with anchors (``RunConfig.landmarks`` and ``use_landmarks``) the landmark priors;
  otherwise a prior on the first keyframe of a reference robot chosen when the first usable
  robot-to-robot detection appears (the robot involved in most of them);
* a robot enters the graph only once detections against robots/landmarks already in it place
  it unambiguously (:mod:`placement`); until then its keyframes, odometry factors and
  detections wait, and are all added when it joins (so the graph is never indeterminate);
* new keyframes of robots in the graph are initialised as ``estimate(previous) * delta``.

Self-detections, unidentified targets (``target is None``), unknown ids, landmark detections in
relative mode, detections outside a robot's odometry span and (fixed-lag) detections of poses
already marginalised are dropped and counted in :attr:`GraphBuilder.counts`.
"""

from __future__ import annotations

import bisect
import itertools
import logging
import math
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from .odometry import wrap as wrap_angle
from ..core.events import Detection, Event, Odometry, RunConfig, Scan
from ..solvers.settings import EstimatorSettings
from .factors import (
    MAX_KEYFRAMES_PER_ROBOT,
    bearing_range_factor,
    between_factor,
    detection_pose_key,
    keyframe_range_bearings,
    known_point_range_bearing_factor,
    landmark_key,
    landmark_prior,
    pose_key,
    pose_prior,
    range_bearing_factor,
)
from .estimate_cache import EstimateCache
from .odometry import OdometryNoiseParams, OdometryTrack, compose_delta, deltas_with_cov, invert_delta
from .placement import PlacementObservation, place_robot
from . import selfcal as _selfcal

__all__ = ["ARRIVAL_BATCH_DETECTIONS", "ARRIVAL_FLUSH_S", "GraphBuilder", "GraphIncrement", "KeyframeRef", "TIME_TOLERANCE_S"]

log = logging.getLogger(__name__)

_EPS_T = 1e-9
#: times within this of each other (s) are the same instant (ticks, keyframes, detections)
TIME_TOLERANCE_S = _EPS_T


@dataclass(frozen=True)
class KeyframeRef:
    """One keyframe: robot id, index, time (s) and gtsam key."""

    robot: int
    index: int
    t: float
    key: int


@dataclass
class GraphIncrement:
    """What one tick adds: factors and variables never handed out before.

    ``key_times``: keyframe time (s) of every variable in ``values`` and of landmarks refreshed
    (fixed-lag timestamps); ``keyframes``: the keyframes created at this tick for robots in the
    graph (their latest pose at ``t``); ``detections``: (observer, Detection) turned into factors,
    with the index of each in ``factors``.
    """

    t: float
    factors: gtsam.NonlinearFactorGraph = field(default_factory=gtsam.NonlinearFactorGraph)
    values: gtsam.Values = field(default_factory=gtsam.Values)
    key_times: dict[int, float] = field(default_factory=dict)
    keyframes: list[KeyframeRef] = field(default_factory=list)
    detections: list[tuple[int, Detection]] = field(default_factory=list)
    detection_factor_index: list[int] = field(default_factory=list)
    joined: list[int] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        """True when nothing was added."""
        return self.factors.size() == 0 and self.values.size() == 0

    def absorb(self, later: "GraphIncrement") -> "GraphIncrement":
        """Append the next tick's increment (disjoint new values) to this one; returns self."""
        offset = self.factors.size()
        self.factors.push_back(later.factors)
        self.values.insert(later.values)
        self.key_times.update(later.key_times)
        self.keyframes.extend(later.keyframes)
        self.detections.extend(later.detections)
        self.detection_factor_index.extend(i + offset for i in later.detection_factor_index)
        self.joined.extend(later.joined)
        self.t = later.t
        return self


@dataclass
class _Det:
    t: float  # evaluation time (own sample time or scan arrival)
    observer: int
    target: int
    is_landmark: bool
    det: Detection


@dataclass
class _Robot:
    rid: int
    track: OdometryTrack
    kf_t: list[float] = field(default_factory=list)
    #: odometry factor data waiting for the robot to join: (index from, delta, cov)
    chain: list[tuple[int, np.ndarray, np.ndarray]] = field(default_factory=list)
    connected: bool = False
    first_in_graph: int = 0  # first keyframe index inserted (fixed-lag joins start late)
    rejoin_from: int = 0  # after losing its chain (fixed lag), the robot rejoins from this keyframe
    resume_t: float | None = None  # first odometry after a gap longer than max_extrapolation_s
    last_attempt: tuple = ()  # what the last failed placement saw (not retried on the same data)
    active: bool = False
    estimates_from: int = 0  # fixed lag: estimates of keyframes before this index are forgotten
    joined_at: float = math.inf  # tick time (s) at which the robot (last) entered the graph


@dataclass
class _PreparedKeyframe:
    """A robot's keyframe built ahead of its tick (``GraphBuilder.prepare_ahead``): the tick
    time and the previous keyframe's (s), the odometry track's revision and the estimates'
    generation it was built from, its pose key, odometry factor and initial pose (3,) (also in
    the builder's ``_prepared_values``)."""

    t: float
    t0: float
    revision: int
    generation: int
    key: int
    factor: gtsam.NonlinearFactor
    pose: np.ndarray


@dataclass
class _Ready:
    """A detection ready for the graph this tick: observer (robot, keyframe index), target robot
    and keyframe index (None for a landmark), range/bearing sigmas, the landmark's key."""

    p: _Det
    ro: _Robot
    ja: int
    rt: _Robot | None
    jb: int | None
    sr: float
    sb: float
    tkey: int | None


#: around a join (a pair's first settings.compact_settle_s), target-pose grids are at most this
#: fine, s: a grid pose between keyframes, tied to its keyframe by the odometry, keeps what the
#: target's path says about its heading, which may be all that determines a joining robot. (The
#: exact form there made the first ticks of a 20-robot flock ~1.5x dearer, the same error.)
JOINING_TARGET_GRID_S = 0.5

#: the live tracker builds arrived scans' factors ahead of the tick (GraphBuilder.build_arrived)
#: once they hold this many detections: the numpy passes over a batch have a fixed cost, and
#: below ~30 odometry queries the scalar path is used (odometry._VECTOR_MIN_QUERIES). Measured on
#: a 20-robot flock: building every scan as it arrives cost ~1.6x the CPU of building per tick;
#: batches of 32 cost about the same as per tick.
ARRIVAL_BATCH_DETECTIONS = 32
#: ... and in the last this many seconds before the tick, every ready scan as it arrives (so
#: that little is left for the tick; 20-robot flock: the tick's work besides the update went
#: from median 1.9-2.7 / p95 4.1-5.0 ms to 1.1-1.6 / 2.3-3.5 ms at about the same CPU in all)
ARRIVAL_FLUSH_S = 0.25


def _fill_offsets(queries, d_out: np.ndarray, cov_out: np.ndarray) -> None:
    """Rows of ``d_out`` (N, 3) and ``cov_out`` (N, 3, 3): each query (row, robot, t0, t1) gets
    the robot's odometry offset from t0 to t1 (s) and its covariance, all in one numpy pass;
    rows with t1 at t0 are left as they are (zero)."""
    rows, asks = [], []
    for row, r, t0, t1 in queries:
        if abs(t1 - t0) > _EPS_T:
            rows.append(row)
            asks.append((r.track, t0, t1))
    if rows:
        d, c = deltas_with_cov(asks)
        d_out[rows] = d
        cov_out[rows] = c


class GraphBuilder:
    """Turns a time-ordered event stream into per-tick factor-graph increments (see module doc).

    ``estimates`` maps gtsam keys of variables in the graph to their current estimates
    ((3,) poses, (2,) landmark points): the builder seeds it with initial values, a live solver
    sets its ``fetch`` and invalidates it after each update (:class:`EstimateCache`).
    """

    def __init__(self, config: RunConfig, settings: EstimatorSettings | None = None, live: bool = False,
                 update_delay_s: float = 0.0) -> None:
        """``live``: built tick by tick for a live smoother (its defaults differ from batch's);
        ``update_delay_s``: with a fixed lag, how much later than its tick an increment may reach
        the smoother (one update for several ticks), s: the lag floor moves up by it."""
        self.config = config
        self.settings = s = settings or EstimatorSettings()
        #: anchors as constants (unary factors) rather than variables (see settings.landmark_model)
        self.landmark_constant = s.landmark_model == "constant" or (s.landmark_model == "auto" and live)
        #: keyframe detections' target-pose grid, s (settings.target_pose_grid_s; None: the keyframe
        #: interval live, i.e. the target's keyframe with its motion folded in; 0 in batch)
        self.target_grid_s = (s.target_pose_grid_s if s.target_pose_grid_s is not None
                              else (s.keyframe_interval_s if live else 0.0))
        self._noise = OdometryNoiseParams(
            s.odom_sigma_per_sqrt_m, s.odom_sigma_rad_per_sqrt_rad, s.odom_sigma_rad_per_sqrt_m,
            s.odom_sigma_per_sqrt_s_m, s.odom_sigma_floor_m, s.odom_sigma_floor_rad)
        self.robots: dict[int, _Robot] = {}
        self.landmarks = {lm.id: lm for lm in config.landmarks} if s.use_landmarks else {}
        self._landmark_ids_all = {lm.id for lm in config.landmarks}
        self._landmark_refresh: dict[int, float] = {}  # landmark id -> last timestamp given
        self._known_robot_ids = set(config.robot_ids)
        self.estimates = EstimateCache()
        #: set by a fixed-lag solver: whether a key is still a variable (not marginalised)
        self.key_exists = None
        self.update_delay_s = float(update_delay_s)
        self._scans: list[Scan] = []
        self._aux_cache: dict[tuple[int, int, float], int] = {}
        self._aux_heading: dict[int, float] = {}  # auxiliary pose key -> its initial heading, rad
        self._aux_count = 0
        self._aux_cache_limit = 4096
        self._pending: list[_Det] = []
        #: the next tick's increment, begun by :meth:`build_arrived` before the tick
        self._ahead: GraphIncrement | None = None
        self._ready_scans: set[int] = set()  # id() of the scans among those found ready
        self._ready_detections = 0  # their detections
        self._tick_scans: set[int] = set()  # id() of those that must wait for the tick
        self._forget_due: float | None = None  # tick time whose forgetting housekeep() still owes
        #: scans whose factors :meth:`build_arrived` built ahead of their tick
        self.scans_built_on_arrival = 0
        #: scans the last :meth:`build_arrived` found waiting for odometry (the next event may free them)
        self.scans_waiting_odometry = 0
        self._prepared: dict[int, _PreparedKeyframe] = {}  # robot -> its next keyframe, built ahead
        self._prepared_values = gtsam.Values()  # their initial values
        #: build each robot's keyframe at its last odometry sample before the tick (a live tracker
        #: that updates at every tick sets it; see :meth:`_prepare_keyframe`)
        self.prepare_ahead = False
        #: keyframes built ahead of their tick and used by it, and the CPU time (s) spent building
        #: keyframes ahead (used or not)
        self.keyframes_prepared = 0
        self.prepare_cpu_s = 0.0
        self._init_scans: list[Scan] = []
        self.t_origin: float | None = None
        self._tick_index = 0
        self.t_last_event: float | None = None
        self.t_last_tick: float | None = None
        self.gauge_fixed = False
        self.reference_robot: int | None = None
        self.factors_added = 0
        self.counts: dict[str, int] = {
            "detections_total": 0, "used_robot": 0, "used_landmark": 0, "dropped_self": 0,
            "dropped_ambiguous_identity": 0, "dropped_unknown_target": 0, "dropped_landmark_unused": 0,
            "dropped_before_odometry": 0, "dropped_after_odometry": 0, "dropped_outside_lag": 0,
            "dropped_stale_unconnected": 0, "odometry_gaps": 0, "dropped_invalid": 0, "odometry_invalid": 0,
        }
        #: self-calibration variables handed out (swarm_fg.graph.selfcal)
        self.scale_keys: set[int] = set()
        #: frequency-reuse data association (swarm_fg.graph.association), None = "given"
        self.associator = None
        if s.association != "given":
            from .association import Associator

            self.associator = Associator(s.association, s.sigma_range_m, s.sigma_bearing_rad, s.association_gate_chi2,
                                         s.association_min_confidence, max_wait_s=s.placement_window_s)

    # ------------------------------------------------------------------ intake
    @property
    def next_tick_time(self) -> float | None:
        """Time of the next keyframe tick (s), None before the first sensor event."""
        if self.t_origin is None:
            return None
        return self.t_origin + (self._tick_index + 1) * self.settings.keyframe_interval_s

    def due_ticks(self, t: float) -> list[float]:
        """Tick times <= ``t`` not yet processed (call :meth:`tick` for each before feeding an event at ``t``)."""
        out = []
        if self.t_origin is None:
            return out
        k = self._tick_index + 1
        dt = self.settings.keyframe_interval_s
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
            r = self.robots.get(event.robot)
            if r is None:
                r = self.robots[event.robot] = _Robot(event.robot, OdometryTrack(event.robot, self._noise))
            elif event.t > r.track.t_last + self.settings.max_extrapolation_s + _EPS_T:
                r.resume_t = event.t
            r.track.add(event.t, event.v_mps, event.omega_radps)
            if self.prepare_ahead and r.connected and r.active:
                self._prepare_keyframe(r)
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
        r = self.robots.get(robot)
        if r is None:
            r = self.robots[robot] = _Robot(robot, OdometryTrack(robot, self._noise))
            prev = t[:-1]
            later = t[1:]
        else:
            prev = np.concatenate(([r.track.t_last], t[:-1]))
            later = t
        gaps = np.flatnonzero(later > prev + self.settings.max_extrapolation_s + _EPS_T)
        if len(gaps):
            r.resume_t = float(later[gaps[-1]])
        r.track.add_many(t, v_mps, omega_radps)
        t_end = float(t[-1])
        self.t_last_event = t_end if self.t_last_event is None else max(self.t_last_event, t_end)

    def _start(self, t: float) -> None:
        if self.t_origin is None:
            self.t_origin = t

    # ------------------------------------------------------------------ helpers
    def _odom_valid(self, r: _Robot, t: float) -> str | None:
        if not len(r.track) or t < r.track.t_first - _EPS_T:
            return "dropped_before_odometry"
        if t > r.track.t_last + self.settings.max_extrapolation_s + _EPS_T:
            return "dropped_after_odometry"
        return None

    def _kf_before(self, r: _Robot, t: float) -> int:
        return max(0, bisect.bisect_right(r.kf_t, t + _EPS_T) - 1)

    def _lag_floor(self, t_now: float) -> float:
        """Fixed lag: the oldest keyframe time (s) a factor of the tick at ``t_now`` may reference,
        -inf in full mode: the keys from it on stay in the window through the update that adds the
        factor (it marginalises the keys older than its time minus the lag; with
        ``update_delay_s``, that update comes up to so much later than the tick)."""
        lag = self.settings.fixed_lag_s
        if lag is None:
            return -math.inf
        return t_now + self.update_delay_s - lag

    def _pose_at(self, r: _Robot, t: float) -> np.ndarray | None:
        """Current estimate of robot r's pose at time t (from the keyframe before t), or None."""
        j = self._kf_before(r, t)
        est = self.estimates.get(pose_key(r.rid, j))
        if est is None:
            return None
        d = r.track.delta(r.kf_t[j], t)
        p = compose_delta(est, d)
        return np.array([p[0], p[1], wrap_angle(p[2])])

    def _sigmas(self, range_m: float) -> tuple[float, float]:
        s = self.settings
        return s.sigma_range_m + s.sigma_range_per_m * max(range_m, 0.0), s.sigma_bearing_rad

    # ------------------------------------------------------------------ tick
    def tick(self, t: float) -> GraphIncrement:
        """Create keyframes at ``t``, turn waiting scans into factors, place joining robots.
        The increment includes what :meth:`build_arrived` built for this tick beforehand."""
        self.housekeep()  # normally done since the last tick
        inc, self._ahead = (self._ahead or GraphIncrement(t=t)), None
        inc.t = t
        self.t_last_tick = t
        if self.t_origin is not None and t > self.t_origin:
            self._tick_index = max(self._tick_index, int(math.floor((t - self.t_origin) / self.settings.keyframe_interval_s + 1e-9)))
        self._make_keyframes(t, inc)
        self._take_scans(t)
        if not self.gauge_fixed:
            if self.associator is not None:
                # every candidate of a shared bin counts for choosing the reference robot
                n0 = len(self._pending)
                self._pending.extend(_Det(it.t, it.observer, c, False, it.det)
                                     for it in self.associator.pending for c in it.candidates)
                try:
                    self._fix_gauge(t, inc)
                finally:
                    del self._pending[n0:]
            else:
                self._fix_gauge(t, inc)
        if self.gauge_fixed:
            if self.associator is not None:
                self._place_with_hypotheses(t, inc)
                self._resolve_ambiguous(t, inc)
            else:
                self._place_robots(t, inc)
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
        fixed, frequency reuse, robots still joining) waits for the tick as before.
        """
        self.scans_waiting_odometry = 0  # (else each odometry sample would call this again for nothing)
        if not self._scans or not self.gauge_fixed or self.associator is not None:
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
        floor = self._lag_floor(t_next)
        per_detection = self.settings.timing == "per_detection"
        wait = None
        for d in scan.detections:
            if d.target is None or d.target == scan.robot:
                continue  # dropped at any time
            is_lm = d.target in self._landmark_ids_all
            if is_lm and d.target not in self.landmarks:
                continue
            t_eval = d.t if per_detection else scan.t
            if t_eval >= t_next - _EPS_T:
                return "tick"
            for rid in (scan.robot,) if is_lm else (scan.robot, d.target):
                r = self.robots.get(rid)
                # who is in the graph, keyframes and gaps change at ticks only
                if (r is None or not r.connected or not r.kf_t or t_eval < r.track.t_first - _EPS_T
                        or (r.resume_t is not None and r.resume_t > r.kf_t[-1] + _EPS_T)):
                    return "tick"
                j = self._kf_before(r, t_eval)
                if j < r.first_in_graph or r.kf_t[j] < floor - _EPS_T:
                    return "tick"
                # events come in time order: once the stream is past t_eval no sample at or before it
                # can come, and the held twist integrates to t_eval as the tick would (only within
                # the extrapolation bound: beyond it the tick's decision depends on later samples)
                if t_eval > r.track.t_last and (t_eval >= self.t_last_event - _EPS_T
                                                 or t_eval > r.track.t_last + self.settings.max_extrapolation_s - _EPS_T):
                    wait = "odometry"
        return wait

    def finish_tick(self) -> GraphIncrement | None:
        """A last tick at the latest event time when it is past the last tick (end of the run);
        at the last tick's time again when scans arrived at that very time after it."""
        if self.t_last_event is None:
            return None
        if self.t_last_tick is not None and self.t_last_event <= self.t_last_tick + _EPS_T:
            if not self._scans and self._ahead is None:
                return None
            return self.tick(self.t_last_tick)
        return self.tick(self.t_last_event)

    def _make_keyframes(self, t: float, inc: GraphIncrement) -> None:
        s = self.settings
        for r in self.robots.values():
            if not len(r.track) or r.track.t_first > t + _EPS_T:
                continue
            live = t <= r.track.t_last + s.max_extrapolation_s + _EPS_T
            if not r.kf_t:
                self._new_keyframe(r, r.track.t_first, inc, gap=False)
                r.active = True
            if live and not r.active and r.resume_t is not None and r.kf_t[-1] + _EPS_T < r.resume_t < t - _EPS_T:
                # back after a gap: a keyframe where its odometry resumed
                self._new_keyframe(r, r.resume_t, inc, gap=True)
                r.active = True
            if live and t > r.kf_t[-1] + _EPS_T:
                prep = self._prepared.pop(r.rid, None) if self._prepared else None
                if prep is not None and r.active and self._prepared_valid(r, prep, t):
                    r.kf_t.append(t)
                    inc.factors.push_back(prep.factor)
                    inc.key_times[prep.key] = t  # its initial value is in _prepared_values
                    self.estimates[prep.key] = prep.pose
                    inc.keyframes.append(KeyframeRef(r.rid, len(r.kf_t) - 1, t, prep.key))
                    self.keyframes_prepared += 1
                else:
                    if prep is not None:
                        self._prepared_values.erase(prep.key)
                    self._new_keyframe(r, t, inc, gap=not r.active)
            r.active = live
        for prep in self._prepared.values():  # what was not used is stale after this tick
            self._prepared_values.erase(prep.key)
        self._prepared.clear()
        if self._prepared_values.size():
            inc.values.insert(self._prepared_values)
            self._prepared_values = gtsam.Values()

    def _new_keyframe(self, r: _Robot, t: float, inc: GraphIncrement, gap: bool) -> None:
        k = len(r.kf_t)
        if k >= MAX_KEYFRAMES_PER_ROBOT:
            raise OverflowError(f"robot {r.rid}: too many keyframes")
        r.kf_t.append(t)
        if k == 0:
            return
        t0 = r.kf_t[k - 1]
        delta, cov, _, _ = r.track.delta_with_cov(t0, t)
        if gap:
            self.counts["odometry_gaps"] += 1
            dt = t - t0
            cov = cov + np.diag([(self.settings.gap_sigma_m_per_s * dt) ** 2] * 2 + [(self.settings.gap_sigma_rad_per_s * dt) ** 2])
        if r.connected and t0 < self._lag_floor(t) - _EPS_T:
            # its previous keyframe is marginalised: the robot has to join again
            log.info("robot %d back after %.1f s: joins again", r.rid, t - t0)
            r.connected = False
            r.chain.clear()
            r.rejoin_from = k
            return
        if r.connected:
            self._insert_between(r, k - 1, delta, cov, inc)
            self._add_keyframe(r, k, self._pose_after(self.estimates[pose_key(r.rid, k - 1)], delta), inc)
        else:
            r.chain.append((k - 1, delta, cov))

    @staticmethod
    def _pose_after(prev: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """The pose (3,) reached from pose ``prev`` (3,) by the body-frame ``delta`` (3,), heading wrapped."""
        p = compose_delta(prev, delta)
        return np.array([p[0], p[1], wrap_angle(p[2])])

    def _add_keyframe(self, r: _Robot, k: int, pose: np.ndarray, inc: GraphIncrement) -> None:
        """Keyframe ``k`` of a robot in the graph into ``inc``: its initial pose and its reference."""
        self._insert_pose(r, k, pose, inc)
        inc.keyframes.append(KeyframeRef(r.rid, k, r.kf_t[k], pose_key(r.rid, k)))

    def _prepare_keyframe(self, r: _Robot) -> None:
        """With :attr:`prepare_ahead`, at each odometry sample of a robot in the graph: build its
        keyframe of the next tick (its odometry factor and initial pose) now, when this sample is
        its last before the tick (the next one is due, by the interval of the latest two, at or
        after the tick). The tick then only adds what was built (making 20 keyframes was ~1.3 ms
        of a 20-robot tick). Only the common case is built ahead (driving on without a gap); the
        tick checks that nothing it depends on changed since (a later sample, an update of the
        estimates) and builds anew otherwise."""
        t = self.next_tick_time
        if t is None or not r.kf_t:
            return
        rid = r.rid
        tr = r.track
        dt = tr.last_interval
        if dt is None or tr.t_last + dt < t - _EPS_T or t > tr.t_last + self.settings.max_extrapolation_s + _EPS_T:
            return  # more samples are due before the tick / the tick would extrapolate too far
        t0 = r.kf_t[-1]
        if (t <= t0 + _EPS_T or t0 < self._lag_floor(t) - _EPS_T or len(r.kf_t) >= MAX_KEYFRAMES_PER_ROBOT
                or self.settings.self_calibrate_odometry):
            return  # no new keyframe, a rejoin, an overflow: the tick's own path
        c0 = time.process_time()
        prev = self.estimates.get(pose_key(rid, len(r.kf_t) - 1))
        if prev is None:
            return
        s = self.settings
        delta, cov, _, _ = tr.delta_with_cov(t0, t)
        key = pose_key(rid, len(r.kf_t))
        factor = between_factor(pose_key(rid, len(r.kf_t) - 1), key, delta, cov, s.odom_robust, s.odom_huber_k)
        pose = self._pose_after(prev, delta)
        # its initial value goes into a Values of its own now (one insert is ~7 us of pybind overload
        # resolution); the tick merges them into its increment at once
        if rid in self._prepared:  # built at an earlier sample: this one came after it
            self._prepared_values.erase(self._prepared[rid].key)
        self._prepared_values.insert(key, gtsam.Pose2(float(pose[0]), float(pose[1]), float(pose[2])))
        self._prepared[rid] = _PreparedKeyframe(t, t0, tr.revision, self.estimates.generation, key, factor, pose)
        self.prepare_cpu_s += time.process_time() - c0

    def _prepared_valid(self, r: _Robot, prep: _PreparedKeyframe, t: float) -> bool:
        """Is ``prep`` the keyframe the tick at ``t`` (s) would build for ``r`` (an active robot)?"""
        return (r.connected and abs(prep.t - t) <= _EPS_T and prep.t0 == r.kf_t[-1]
                and prep.revision == r.track.revision and prep.generation == self.estimates.generation)

    def _insert_between(self, r: _Robot, k0: int, delta: np.ndarray, cov: np.ndarray, inc: GraphIncrement) -> None:
        s = self.settings
        if s.self_calibrate_odometry:
            skey = _selfcal.ensure_scale_variable(self.scale_keys, _selfcal.odometry_scale_key(r.rid), 2,
                                                  s.odometry_scale_prior_sigma, r.kf_t[k0 + 1], inc, self.key_exists)
            d0, jac = _selfcal.odometry_scale_jacobian(r.track, r.kf_t[k0], r.kf_t[k0 + 1])
            inc.factors.push_back(_selfcal.scaled_between_factor(pose_key(r.rid, k0), pose_key(r.rid, k0 + 1), skey,
                                                                 d0, jac, cov, s.odom_robust, s.odom_huber_k))
            return
        inc.factors.push_back(between_factor(pose_key(r.rid, k0), pose_key(r.rid, k0 + 1), delta, cov, s.odom_robust, s.odom_huber_k))

    def _insert_pose(self, r: _Robot, k: int, pose: np.ndarray, inc: GraphIncrement) -> None:
        key = pose_key(r.rid, k)
        inc.values.insert(key, gtsam.Pose2(float(pose[0]), float(pose[1]), float(pose[2])))
        inc.key_times[key] = r.kf_t[k]
        self.estimates[key] = np.asarray(pose, dtype=float)

    def _take_scans(self, t: float) -> None:
        keep: list[Scan] = []
        for scan in self._scans:
            if scan.t > t + _EPS_T:
                keep.append(scan)
                continue
            if not self.gauge_fixed and self.settings.initializer == "direct":
                self._init_scans.append(scan)
            if self.associator is not None:
                self.associator.note_scan(scan.robot, scan.t)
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
            if self.associator is not None and d.bin is not None and self._queue_ambiguous(scan, d):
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
        t_eval = d.t if self.settings.timing == "per_detection" else scan.t
        obs = self.robots.get(scan.robot)
        if obs is None:
            c["dropped_before_odometry"] += 1
            return
        why = self._odom_valid(obs, t_eval)
        if why is None and not is_lm:
            tgt = self.robots.get(d.target)
            why = "dropped_before_odometry" if tgt is None else self._odom_valid(tgt, t_eval)
        if why is not None:
            c[why] += 1
            return
        self._pending.append(_Det(t_eval, scan.robot, d.target, is_lm, d))

    # ------------------------------------------------------------------ gauge and joining
    def _fix_gauge(self, t: float, inc: GraphIncrement) -> None:
        if self.landmarks:
            self.gauge_fixed = True  # anchors' priors fix it; robots join against them
            return
        if self.settings.initializer == "direct" and self._direct_init(t, inc):
            return
        # the reference robot: one that both sees and is seen (so that its neighbours can be fully
        # placed against it), then the one involved in most detections
        seen: dict[int, int] = {}
        sees: dict[int, int] = {}
        for p in self._pending:
            if not p.is_landmark:
                sees[p.observer] = sees.get(p.observer, 0) + 1
                seen[p.target] = seen.get(p.target, 0) + 1
        ids = set(seen) | set(sees)
        if not ids:
            return
        if not any(min(seen.get(r, 0), sees.get(r, 0)) for r in ids):
            # nobody both sees and is seen yet: wait a while for a better reference robot
            t_first = min(p.t for p in self._pending if not p.is_landmark)
            if t - t_first < self.settings.placement_window_s:
                return
        ref = min(ids, key=lambda rid: (-min(seen.get(rid, 0), sees.get(rid, 0)), -(seen.get(rid, 0) + sees.get(rid, 0)), rid))
        r = self.robots[ref]
        self.reference_robot = ref
        self.gauge_fixed = True
        k0 = self._first_insertable(r, t)
        origin = np.zeros(3)
        inc.factors.push_back(pose_prior(pose_key(ref, k0), origin, self.settings.gauge_sigma_m, self.settings.gauge_sigma_rad))
        self._connect(r, k0, origin, inc, t)
        log.info("gauge: robot %d's keyframe %d at (0, 0, 0)", ref, k0)

    def _direct_init(self, t: float, inc: GraphIncrement) -> bool:
        """Place the first robots all at once with the direct estimator (swarm_fg.init)."""
        from ..core.errors import SwarmFGError
        from ..init import direct_estimate, initialize_from_scans
        from ..init.scans import observations_from_scans

        if not self._init_scans:
            return False
        try:
            t_ref, res = initialize_from_scans(self.config, self._init_scans, max_window_s=self.settings.placement_window_s)
        except SwarmFGError as exc:
            log.debug("direct initialisation not possible yet: %s", exc)
            return False
        if res.status == "failed":
            return False
        # the robots the graph can take now are those the observations *among themselves*
        # determine: a robot pinned through a neighbour known only by position (heading free)
        # would enter the graph without those detections, which wait for that neighbour to join
        window = [sc for sc in self._init_scans if sc.t <= t_ref + _EPS_T]
        observations = observations_from_scans(self.config, window)
        while True:  # each re-solve keeps a strict subset, or all of them and ends
            placed = {}
            for rid, pose in res.poses.items():
                r = self.robots.get(rid)
                if r is None or not r.kf_t or self._odom_valid(r, t_ref) is not None:
                    continue
                placed[rid] = (r, np.asarray(pose, dtype=float))
            if len(placed) < 2:
                return False
            if res.status == "ok" and len(placed) == len(res.poses):
                break
            res = direct_estimate(sorted(placed), [o for o in observations if o.observer in placed and o.target in placed])
            if res.status == "failed":
                return False
        ref = min(placed)
        self.reference_robot = ref
        self.gauge_fixed = True
        for rid in sorted(placed):
            r, pose_ref = placed[rid]
            k0 = self._first_insertable(r, t)
            p0 = compose_delta(pose_ref, r.track.delta(t_ref, r.kf_t[k0]))
            pose0 = np.array([p0[0], p0[1], wrap_angle(p0[2])])
            if rid == ref:
                inc.factors.push_back(pose_prior(pose_key(rid, k0), pose0, self.settings.gauge_sigma_m, self.settings.gauge_sigma_rad))
            self._connect(r, k0, pose0, inc, t)
        log.info("direct initialisation at t_ref=%.2f: robots %s (status %s)", t_ref, sorted(placed), res.status)
        self._init_scans = []
        return True

    def _first_insertable(self, r: _Robot, t: float) -> int:
        floor = self._lag_floor(t)
        return min(len(r.kf_t) - 1, max(0, bisect.bisect_left(r.kf_t, floor - _EPS_T)))

    def _connect(self, r: _Robot, k_start: int, pose_start: np.ndarray, inc: GraphIncrement, t: float) -> None:
        """Insert robot r's keyframes from k_start on (pose_start at k_start), with their odometry."""
        r.connected = True
        r.joined_at = t
        r.first_in_graph = k_start
        self._insert_pose(r, k_start, pose_start, inc)
        pose = pose_start
        for k0, delta, cov in r.chain:
            if k0 < k_start:
                continue
            self._insert_between(r, k0, delta, cov, inc)
            p = compose_delta(pose, delta)
            pose = np.array([p[0], p[1], wrap_angle(p[2])])
            self._insert_pose(r, k0 + 1, pose, inc)
        r.chain.clear()
        last = len(r.kf_t) - 1
        inc.keyframes.append(KeyframeRef(r.rid, last, r.kf_t[last], pose_key(r.rid, last)))
        inc.joined.append(r.rid)

    def _known_entity(self, p: _Det, other: int, other_is_lm: bool) -> np.ndarray | None:
        if other_is_lm:
            lm = self.landmarks[other]
            return np.array([lm.x_m, lm.y_m])
        ro = self.robots[other]
        j = self._kf_before(ro, p.t)
        if not ro.connected or j < ro.first_in_graph or ro.kf_t[j] < self._lag_floor(self.t_last_tick) - _EPS_T:
            return None
        return self._pose_at(ro, p.t)

    def _place_robots(self, t: float, inc: GraphIncrement) -> None:
        s = self.settings
        t_min = t - s.placement_window_s
        progress = True
        while progress:
            progress = False
            for r in self.robots.values():
                if r.connected or not r.kf_t or not r.active:
                    continue
                obs: list[PlacementObservation] = []
                obs_times: list[float] = []
                t_ref = r.kf_t[-1]
                k_start = max(self._first_insertable(r, t), r.rejoin_from)
                for p in self._pending:
                    if p.t < t_min or (p.observer != r.rid and p.target != r.rid):
                        continue
                    if self._kf_before(r, p.t) < k_start:
                        continue  # would not become a factor (keyframe not inserted)
                    if p.observer == r.rid:
                        known = self._known_entity(p, p.target, p.is_landmark)
                        if known is None:
                            continue
                        kind, known = "sees", known[:2]
                    else:
                        known = self._known_entity(p, p.observer, False)
                        if known is None:
                            continue
                        kind = "seen_by"
                    sr, sb = self._sigmas(p.det.range_m)
                    off = np.array(r.track.delta(t_ref, p.t))
                    obs_times.append(p.t)
                    obs.append(PlacementObservation(kind, known, off, p.det.range_m, p.det.bearing_rad, sr, sb))
                if len(obs) < s.placement_min_detections:
                    continue
                signature = (len(obs), max(o_t for o_t in obs_times))
                if signature == r.last_attempt:
                    continue
                r.last_attempt = signature
                res = place_robot(obs, s.huber_k, s.placement_max_sigma_m, s.placement_max_sigma_rad, s.placement_min_detections)
                if not res.ok:
                    log.debug("t=%.2f robot %d not placed yet: %s", t, r.rid, res.reason)
                    continue
                k_last = len(r.kf_t) - 1
                pose = res.pose
                # walk back from the reference keyframe to k_start through the waiting odometry
                deltas = {k0: d for k0, d, _ in r.chain}
                for k in range(k_last - 1, k_start - 1, -1):
                    p2 = compose_delta(pose, invert_delta(deltas[k]))
                    pose = np.array([p2[0], p2[1], wrap_angle(p2[2])])
                self._connect(r, k_start, pose, inc, t)
                log.info("t=%.2f robot %d joined from %d detections", t, r.rid, len(obs))
                progress = True

    def _add_ready_detections(self, t: float, inc: GraphIncrement) -> None:
        s = self.settings
        floor = self._lag_floor(t)
        keep: list[_Det] = []
        batched = s.detection_factor in ("keyframe", "compact") and not s.self_calibrate_range
        ready: list[_Ready] = []
        for p in self._pending:
            ro = self.robots[p.observer]
            if not ro.connected or (not p.is_landmark and not self.robots[p.target].connected):
                keep.append(p)
                continue
            ja = self._kf_before(ro, p.t)
            if ja < ro.first_in_graph or ro.kf_t[ja] < floor - _EPS_T:
                self.counts["dropped_outside_lag"] += 1
                continue
            rt = jb = None
            if not p.is_landmark:
                rt = self.robots[p.target]
                jb = self._kf_before(rt, p.t)
                if jb < rt.first_in_graph or rt.kf_t[jb] < floor - _EPS_T:
                    self.counts["dropped_outside_lag"] += 1
                    continue
            sr, sb = self._sigmas(p.det.range_m)
            if p.is_landmark and self.landmark_constant:
                lm = self.landmarks[p.target]
                sl = max(lm.sigma_m, s.landmark_sigma_floor_m)
                d_a = np.array(ro.track.delta(ro.kf_t[ja], p.t))
                f = known_point_range_bearing_factor(
                    pose_key(ro.rid, ja), d_a, np.array([lm.x_m, lm.y_m]), p.det.range_m, p.det.bearing_rad,
                    math.hypot(sr, sl), math.hypot(sb, sl / max(p.det.range_m, 0.1)), s.robust, s.huber_k)
                self.counts["used_landmark"] += 1
                inc.detection_factor_index.append(inc.factors.size())
                inc.factors.push_back(f)
                inc.detections.append((p.observer, p.det))
                continue
            tkey = self._ensure_landmark(p.target, t, inc) if p.is_landmark else None
            if batched:
                ready.append(_Ready(p, ro, ja, rt, jb, sr, sb, tkey))
                continue
            if s.detection_factor == "custom":
                d_a = np.array(ro.track.delta(ro.kf_t[ja], p.t))
                d_b = None if rt is None else np.array(rt.track.delta(rt.kf_t[jb], p.t))
                f = range_bearing_factor(pose_key(ro.rid, ja), tkey if rt is None else pose_key(rt.rid, jb), d_a, d_b,
                                         p.det.range_m, p.det.bearing_rad, sr, sb, s.robust, s.huber_k,
                                         is_landmark=rt is None)
            else:
                okey = self._pose_var_at(ro, ja, p.t, inc)
                if rt is not None:
                    tkey = self._pose_var_at(rt, jb, p.t, inc)
                if s.self_calibrate_range:
                    f = _selfcal.range_detection_factor(s, self.scale_keys, self.key_exists, inc, t, ro.rid,
                                                        None if rt is None else rt.rid, okey, tkey, p.det, sr, sb)
                else:
                    f = range_bearing_factor(okey, tkey, np.zeros(3), np.zeros(3), p.det.range_m, p.det.bearing_rad,
                                             sr, sb, s.robust, s.huber_k, is_landmark=rt is None)
            self._push_detection(p, rt is None, f, inc)
        self._pending = keep
        if ready:
            self._add_keyframe_detections(ready, inc)

    def _push_detection(self, p: _Det, to_landmark: bool, f: gtsam.NonlinearFactor, inc: GraphIncrement) -> None:
        self.counts["used_landmark" if to_landmark else "used_robot"] += 1
        inc.detection_factor_index.append(inc.factors.size())
        inc.factors.push_back(f)
        inc.detections.append((p.observer, p.det))

    def _add_keyframe_detections(self, ready: list[_Ready], inc: GraphIncrement) -> None:
        """The tick's detections in the keyframe (or compact) form, their odometry offsets and
        polar re-expressions computed for all at once in numpy (per detection, only the gtsam
        objects are built in Python): :func:`keyframe_range_bearings`, then built-in
        bearing-range factors from the observer's keyframe."""
        s = self.settings
        n = len(ready)
        compact = s.detection_factor == "compact"
        # the target's side: its pose at the detection time (an auxiliary pose tied to its
        # keyframe by the odometry offset), or with compact detections its keyframe and the shift
        tkeys = [d.tkey for d in ready]
        shift_xy, shift_cov = np.zeros((n, 2)), np.zeros((n, 2, 2))
        need: list[tuple[int, _Robot, float, float]] = []
        # settled: the target key is not the target's pose at the detection time (its keyframe,
        # compact; or a pose on the target grid) and the shift carries the rest of its motion
        settled = [False] * n
        grid = 0.0 if compact else self.target_grid_s
        for i, d in enumerate(ready):
            if d.rt is None:
                continue
            t_kf = d.rt.kf_t[d.jb]
            if abs(d.p.t - t_kf) <= _EPS_T:
                tkeys[i] = pose_key(d.rt.rid, d.jb)
                continue
            if compact and self._settled(d.ro, d.rt, d.p.t):
                settled[i] = True
                tkeys[i] = pose_key(d.rt.rid, d.jb)
            elif grid > 0.0:
                g = grid if self._settled(d.ro, d.rt, d.p.t) else min(grid, JOINING_TARGET_GRID_S)
                t_grid = t_kf + math.floor((d.p.t - t_kf) / g + 1e-9) * g
                if d.p.t - t_grid > _EPS_T:  # between grid times: the pose at the one before, and a shift
                    settled[i] = True
                    tkeys[i] = self._pose_var_at(d.rt, d.jb, t_grid, inc)
                    need.append((i, d.rt, t_grid, d.p.t))
                    continue
            else:
                cached = self._aux_cache.get((d.rt.rid, d.jb, round(float(d.p.t), 9)))
                if cached is not None:
                    tkeys[i] = cached
                    continue
            need.append((i, d.rt, t_kf, d.p.t))
        # one pass for both sides' odometry offsets (rows n + i: the target's; below ~30 queries
        # the scalar method is used, and arrival batches are small): the observer's offset from
        # its keyframe to each detection time (zero at the keyframe), the target's from its key
        offsets, offsets_cov = np.zeros((2 * n, 3)), np.zeros((2 * n, 3, 3))
        _fill_offsets(itertools.chain(((i, d.ro, d.ro.kf_t[d.ja], d.p.t) for i, d in enumerate(ready)),
                                      ((n + i, r, t0, t1) for i, r, t0, t1 in need)), offsets, offsets_cov)
        d_a, cov_a, d_b, cov_b = offsets[:n], offsets_cov[:n], offsets[n:], offsets_cov[n:]
        shifted = []
        for i, rt, _, t_det in need:
            d = ready[i]
            if settled[i]:
                shifted.append(i)
            else:
                tkeys[i] = self._pose_var_at(rt, d.jb, t_det, inc, (d_b[i], cov_b[i]))
        if shifted:
            self._shifts_from(ready, tkeys, np.array(shifted), d_b, cov_b, shift_xy, shift_cov)
        r, b, cov, zero = keyframe_range_bearings(
            d_a, cov_a, np.array([d.p.det.range_m for d in ready]), np.array([d.p.det.bearing_rad for d in ready]),
            np.array([d.sr for d in ready]), np.array([d.sb for d in ready]), shift_xy, shift_cov)
        r_l, b_l = r.tolist(), b.tolist()
        for i, d in enumerate(ready):
            if zero[i]:
                f = self._degenerate_detection_factor(d, tkeys[i], settled[i], inc)
            else:
                f = bearing_range_factor(pose_key(d.ro.rid, d.ja), tkeys[i], b_l[i], r_l[i], cov[i], s.robust, s.huber_k,
                                         is_landmark=d.p.is_landmark)
            self._push_detection(d.p, d.rt is None, f, inc)

    def _shifts_from(self, ready: list[_Ready], target_keys: list[int], rows: np.ndarray, d: np.ndarray,
                     cov: np.ndarray, shift_xy: np.ndarray, shift_cov: np.ndarray) -> None:
        """Rows ``rows`` (M,) of the target shifts (N, 2) and their covariances (N, 2, 2) of the
        compact or grid detections ``ready[i]`` (of N), i in ``rows``: each target's motion from
        the pose ``target_keys[i]`` (its keyframe, compact; its pose on the grid,
        ``target_pose_grid_s``), whose odometry offset is ``d[i]`` (3,) with covariance ``cov[i]``
        (3, 3), as a point shift in the observer's keyframe frame: the translation rotated by the
        current estimate of the two poses' relative heading (for a grid pose, its heading when it
        was created, a tick or two before; the solver's estimates of auxiliary poses are not
        cached), with the odometry covariance and ``compact_heading_sigma_rad`` on that heading.
        Rows whose target did not move stay zero."""
        phi = np.empty(len(rows))
        for m, i in enumerate(rows.tolist()):
            r, key = ready[i], target_keys[i]
            heading = self._aux_heading.get(key)
            if heading is None:
                heading = self.estimates[key][2]
            phi[m] = heading - self.estimates[pose_key(r.ro.rid, r.ja)][2]
        dx, dy = d[rows, 0], d[rows, 1]
        moved = np.abs(dx) + np.abs(dy) >= 1e-12
        c, sn = np.cos(phi), np.sin(phi)
        sx, sy = c * dx - sn * dy, sn * dx + c * dy
        rot = np.empty((len(rows), 2, 2))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = c, -sn, sn, c
        perp = np.stack([-sy, sx], axis=1)
        sh = self.settings.compact_heading_sigma_rad
        cov_xy = rot @ cov[rows, :2, :2] @ rot.transpose(0, 2, 1) + (sh * sh) * (perp[:, :, None] * perp[:, None, :])
        keep = rows[moved]
        shift_xy[keep, 0], shift_xy[keep, 1] = sx[moved], sy[moved]
        shift_cov[keep] = cov_xy[moved]

    def _settled(self, ro: _Robot, rt: _Robot, t: float) -> bool:
        """Compact detections (and target-pose grids coarser than ``JOINING_TARGET_GRID_S``) only
        between robots in the graph for ``compact_settle_s`` before ``t``: around a join a robot
        may be determined only by what a moving target's path says about that target's heading,
        which a shift rotated by an estimated heading over a whole keyframe interval drops (the
        exact form, or that finer grid, is used until then)."""
        return t >= max(ro.joined_at, rt.joined_at) + self.settings.compact_settle_s

    def _degenerate_detection_factor(self, d: _Ready, tkey: int, settled: bool, inc: GraphIncrement) -> gtsam.NonlinearFactor:
        """A detection whose target, re-expressed from the observer's keyframe, lies at that
        keyframe's own position (no bearing there): the exact form with auxiliary poses at the
        detection time on both sides (``tkey``: the target's key; a compact detection's keyframe
        key, ``settled``, is replaced by the target's pose at the detection time)."""
        s = self.settings
        if settled:
            tkey = self._pose_var_at(d.rt, d.jb, d.p.t, inc)
        okey = self._pose_var_at(d.ro, d.ja, d.p.t, inc)
        return range_bearing_factor(okey, tkey, np.zeros(3), np.zeros(3), d.p.det.range_m, d.p.det.bearing_rad,
                                    d.sr, d.sb, s.robust, s.huber_k, is_landmark=d.p.is_landmark)

    def _pose_var_at(self, r: _Robot, j: int, t: float, inc: GraphIncrement,
                     offset: tuple[np.ndarray, np.ndarray] | None = None) -> int:
        """Key of a pose variable of robot r at time t: its keyframe j when t is the keyframe time,
        else an auxiliary pose tied to keyframe j by the odometry offset (shared per robot and time).
        ``offset``: that offset (3,) and its covariance (3, 3) when already computed."""
        t_kf = r.kf_t[j]
        if abs(t - t_kf) <= _EPS_T:
            return pose_key(r.rid, j)
        ck = (r.rid, j, round(float(t), 9))  # float(): numpy scalars round through numpy (slow)
        key = self._aux_cache.get(ck)
        if key is not None:
            return key
        key = detection_pose_key(self._aux_count)
        self._aux_count += 1
        delta, cov = offset if offset is not None else r.track.delta_with_cov(t_kf, t)[:2]
        kf_key = pose_key(r.rid, j)
        inc.factors.push_back(between_factor(kf_key, key, delta, cov))
        p = compose_delta(self.estimates[kf_key], delta)
        pose = np.array([p[0], p[1], wrap_angle(p[2])])
        inc.values.insert(key, gtsam.Pose2(float(pose[0]), float(pose[1]), float(pose[2])))
        inc.key_times[key] = t_kf
        self._aux_cache[ck] = key
        self._aux_heading[key] = float(pose[2])
        return key

    def _ensure_landmark(self, lid: int, t: float, inc: GraphIncrement) -> int:
        key = landmark_key(lid)
        alive = lid in self._landmark_refresh and (self.key_exists is None or self.key_exists(key))
        if not alive and not inc.values.exists(key):
            lm = self.landmarks[lid]
            xy = np.array([lm.x_m, lm.y_m])
            inc.values.insert(key, xy)
            inc.factors.push_back(landmark_prior(key, xy, max(lm.sigma_m, self.settings.landmark_sigma_floor_m)))
            self.estimates[key] = xy
        inc.key_times[key] = t
        self._landmark_refresh[lid] = t
        return key

    def _prune(self, t: float) -> None:
        # waiting detections of robots that never join are kept for the placement window only
        # in fixed-lag mode (older ones could not be added anyway); in full mode they are kept so
        # a late joiner's history is complete
        floor = self._lag_floor(t)
        if len(self._aux_cache) > self._aux_cache_limit:
            # an auxiliary pose is shared only by detections of the same robot and time, which
            # arrive within a sweep or two; older entries are only dropped from this lookup
            horizon = max(floor, t - 2.0 * self.settings.placement_window_s)
            self._aux_cache = {k: v for k, v in self._aux_cache.items() if self.robots[k[0]].kf_t[k[1]] >= horizon}
            self._aux_heading = {v: self._aux_heading[v] for v in self._aux_cache.values() if v in self._aux_heading}
            self._aux_cache_limit = max(4096, 2 * len(self._aux_cache))
        if self.settings.fixed_lag_s is None:
            return
        before = len(self._pending)
        self._pending = [p for p in self._pending if p.t >= floor]
        self.counts["dropped_stale_unconnected"] += before - len(self._pending)
        self._forget_due = t  # housekeep(): after the tick's estimate is out

    def housekeep(self) -> None:
        """Fixed lag: drop the odometry and estimates the last tick left out of reach
        (:meth:`_forget`). A live tracker calls this once the tick's estimate is out (at the next
        event), so it is not part of the tick's latency; the next tick does it otherwise."""
        if self._forget_due is not None:
            t, self._forget_due = self._forget_due, None
            self._forget(t)

    def _forget(self, t: float) -> None:
        """Fixed lag: drop odometry samples and keyframe estimates that no query can reach any more
        (older than the lag and the placement window with a margin), so memory stays bounded."""
        s = self.settings
        horizon = min(self._lag_floor(t), t - s.placement_window_s) - s.placement_window_s - 2.0 * s.keyframe_interval_s
        if s.odometry_scale_online:  # the scale loop compares its window's keyframes with their odometry
            horizon = min(horizon, t - s.odometry_scale_online_window_s - 2.0 * s.keyframe_interval_s)
        for r in self.robots.values():
            if not r.kf_t:
                continue
            keep_t = min(horizon, r.kf_t[-1])  # a robot back from a gap integrates from its last keyframe
            r.track.forget_before(keep_t)
            k_end = bisect.bisect_left(r.kf_t, keep_t - _EPS_T)
            for k in range(r.estimates_from, k_end):
                self.estimates.pop(pose_key(r.rid, k), None)
            r.estimates_from = max(r.estimates_from, k_end)

    # ------------------------------------------------------------------ frequency reuse
    def _queue_ambiguous(self, scan: Scan, d: Detection) -> bool:
        """Hand a detection of a shared bin to the associator; False if it cannot be used."""
        from .association import AmbiguousDetection

        t_eval = d.t if self.settings.timing == "per_detection" else scan.t
        obs = self.robots.get(scan.robot)
        if obs is None or self._odom_valid(obs, t_eval) is not None:
            return False
        cands = tuple(rid for rid in self.config.robots_on_bin(d.bin) if rid != scan.robot
                      and rid in self.robots and self._odom_valid(self.robots[rid], t_eval) is None)
        if not cands:
            return False
        if len(cands) == 1 and scan.robot not in self.config.robots_on_bin(d.bin):
            # the only robot on this bin (and not the observer's own bin: no self-detection)
            self._pending.append(_Det(t_eval, scan.robot, cands[0], False, d))
            return True
        self.associator.add(AmbiguousDetection(t_eval, scan.robot, cands, d))
        return True

    def _assoc_pose(self, rid: int, t: float) -> np.ndarray | None:
        r = self.robots.get(rid)
        if r is None or not r.connected:
            return None
        j = self._kf_before(r, t)
        if j < r.first_in_graph or r.kf_t[j] < self._lag_floor(self.t_last_tick) - _EPS_T:
            return None
        return self._pose_at(r, t)

    def _place_with_hypotheses(self, t: float, inc: GraphIncrement) -> None:
        """Place joining robots from identified detections and from detections of shared bins whose
        identity is one of several candidates (max-mixture placement, swarm_fg.graph.association)."""
        from .association import place_with_alternatives, score_candidates

        self._place_robots(t, inc)
        s = self.settings
        t_min = t - s.placement_window_s
        # one robot per tick, the best supported: the next ones are placed against optimised estimates
        self.associator.prune(t_min - 2.0)
        best = None
        if True:
            for r in self.robots.values():
                if r.connected or not r.kf_t or not r.active:
                    continue
                t_ref = r.kf_t[-1]
                k_start = max(self._first_insertable(r, t), r.rejoin_from)

                def usable(tt: float) -> bool:
                    return tt >= t_min and self._kf_before(r, tt) >= k_start

                def obs(kind: str, known: np.ndarray, tt: float, det: Detection) -> PlacementObservation:
                    sr, sb = self._sigmas(det.range_m)
                    return PlacementObservation(kind, known, np.array(r.track.delta(t_ref, tt)), det.range_m,
                                                det.bearing_rad, sr, sb)

                groups: list[list[PlacementObservation]] = []
                sources: list[tuple] = []  # per group: (ambiguous item or None, target id per alternative)
                t_last = -math.inf
                for p in self._pending:
                    if (p.observer != r.rid and p.target != r.rid) or not usable(p.t):
                        continue
                    other = p.target if p.observer == r.rid else p.observer
                    known = self._known_entity(p, other, p.is_landmark and p.observer == r.rid)
                    if known is None:
                        continue
                    groups.append([obs("sees" if p.observer == r.rid else "seen_by", known[:2] if p.observer == r.rid else known, p.t, p.det)])
                    sources.append((None, ()))
                    t_last = max(t_last, p.t)
                for it in self.associator.pending:
                    if not usable(it.t):
                        continue
                    if it.observer == r.rid:
                        alts, ids = [], []
                        for c in it.candidates:
                            q = self._assoc_pose(c, it.t)
                            if q is not None:
                                alts.append(obs("sees", q[:2], it.t, it.det))
                                ids.append(c)
                        if alts:
                            groups.append(alts)
                            sources.append((it, tuple(ids)))
                            t_last = max(t_last, it.t)
                    elif r.rid in it.candidates:
                        po = self._assoc_pose(it.observer, it.t)
                        if po is None:
                            continue
                        known_c = {c: self._assoc_pose(c, it.t) for c in it.candidates if c != r.rid}
                        if any(q is None for q in known_c.values()):
                            continue  # another robot on this bin not estimated yet could be the one seen
                        known_c = {c: q[:2] for c, q in known_c.items()}
                        if known_c:
                            sr, sb = self._sigmas(it.det.range_m)
                            d2, _ = score_candidates(po, known_c, it.det.range_m, it.det.bearing_rad, sr, sb, 0.1,
                                                     s.association_gate_chi2)
                            if min(d2.values()) <= s.association_gate_chi2:
                                continue  # explained by a robot already estimated
                        groups.append([obs("seen_by", po, it.t, it.det)])
                        sources.append((it, (r.rid,)))
                        t_last = max(t_last, it.t)
                # identities are uncertain: ask for twice the detections, at least the minimum of
                # them the robot's own (its observer identity is certain)
                n_sees = sum(1 for g in groups if g[0].kind == "sees")
                if len(groups) < 2 * s.placement_min_detections or n_sees < s.placement_min_detections:
                    continue
                signature = ("alt", len(groups), t_last)
                if signature == r.last_attempt:
                    continue
                res, chosen, confidence = place_with_alternatives(groups, s.huber_k, s.placement_max_sigma_m, s.placement_max_sigma_rad,
                                                 s.placement_min_detections, s.association_gate_chi2)
                if not res.ok:
                    r.last_attempt = signature
                    log.debug("t=%.2f robot %d not placed (shared bins): %s", t, r.rid, res.reason)
                    continue
                # negative evidence: robots estimated near the placed pose must have seen its bin there
                rb = self.config.robot(r.rid).bin
                if rb is not None:
                    def pose_at(tt: float, _p=res.pose, _r=r, _tref=t_ref) -> np.ndarray:
                        return np.array(compose_delta(_p, _r.track.delta(_tref, tt)))
                    others = [c for c in self.config.robots_on_bin(rb) if c != r.rid]
                    expected, found = self.associator.verify(rb, pose_at, self._assoc_pose, others)
                    if expected and found < 0.5 * expected:
                        r.last_attempt = signature
                        log.debug("t=%.2f robot %d: placement refuted (%d of %d sweeps saw it)", t, r.rid, found, expected)
                        continue
                score = sum(cf for cf, j in zip(confidence, chosen) if j >= 0)
                if best is None or score > best[0]:
                    best = (score, r, res, chosen, confidence, sources, k_start, len(groups))
        if best is not None:
            _, r, res, chosen, confidence, sources, k_start, n_groups = best
            if True:
                pose = res.pose
                deltas = {k0: d for k0, d, _ in r.chain}
                for k in range(len(r.kf_t) - 2, k_start - 1, -1):
                    p2 = compose_delta(pose, invert_delta(deltas[k]))
                    pose = np.array([p2[0], p2[1], wrap_angle(p2[2])])
                self._connect(r, k_start, pose, inc, t)
                # the detections that placed it become its factors (else it would float free)
                n_used = 0
                for (it, ids), j, cf in zip(sources, chosen, confidence):
                    if it is not None and j >= 0:
                        dec = self.associator.take(it, ids[j], cf)
                        self._pending.append(_Det(it.t, it.observer, dec.target, False, it.det))
                        n_used += 1
                log.info("t=%.2f robot %d joined from %d detections (shared bins, %d kept)", t, r.rid, n_groups, n_used)

    def _resolve_ambiguous(self, t: float, inc: GraphIncrement) -> None:
        """Decide waiting ambiguous detections against the current estimate; assigned ones become
        ordinary detections, mixtures one max-mixture factor."""
        from .association import max_mixture_factor

        s = self.settings
        for dec in self.associator.resolve(t, self._assoc_pose):
            it = dec.item
            if dec.status == "assigned":
                self._pending.append(_Det(it.t, it.observer, dec.target, False, it.det))
            elif dec.status == "mixture":
                ro = self.robots[it.observer]
                okey = self._pose_var_at(ro, self._kf_before(ro, it.t), it.t, inc)
                tkeys = [self._pose_var_at(self.robots[c], self._kf_before(self.robots[c], it.t), it.t, inc)
                         for c in dec.targets]
                sr, sb = self._sigmas(it.det.range_m)
                inc.detection_factor_index.append(inc.factors.size())
                inc.factors.push_back(max_mixture_factor(okey, tkeys, it.det.range_m, it.det.bearing_rad, sr, sb,
                                                         s.robust, s.huber_k))
                inc.detections.append((it.observer, it.det))
                self.counts["used_robot"] += 1

    # ------------------------------------------------------------------ solver side
    def keyframes_leaving(self, t: float) -> list[int]:
        """Fixed lag: keys of the keyframes the next update (one keyframe interval after ``t``,
        s) may marginalise, with a margin of two intervals; empty in full mode."""
        floor = self._lag_floor(t + self.settings.keyframe_interval_s)
        if floor == -math.inf:
            return []
        lo = floor - 3.0 * self.settings.keyframe_interval_s
        keys = []
        for r in self.robots.values():
            if r.connected:
                j0 = max(r.first_in_graph, bisect.bisect_left(r.kf_t, lo))
                keys.extend(pose_key(r.rid, k) for k in range(j0, bisect.bisect_right(r.kf_t, floor + _EPS_T)))
        return keys

    def pending_count(self) -> int:
        """Detections still waiting for a robot to join."""
        return len(self._pending)

    def connected_robots(self) -> list[int]:
        """Ids of robots in the graph."""
        return sorted(r.rid for r in self.robots.values() if r.connected)

    def keyframes_of(self, rid: int) -> list[KeyframeRef]:
        """All keyframes of robot ``rid`` in the graph."""
        r = self.robots[rid]
        if not r.connected:
            return []
        return [KeyframeRef(rid, k, r.kf_t[k], pose_key(rid, k)) for k in range(r.first_in_graph, len(r.kf_t))]

    def live_pose(self, rid: int, t: float) -> np.ndarray | None:
        """Robot ``rid``'s pose at ``t`` = latest keyframe estimate composed with odometry since."""
        r = self.robots.get(rid)
        if r is None or not r.connected or self._odom_valid(r, t) is not None:
            return None
        return self._pose_at(r, t)
