"""Joining robots to the graph: the gauge (a reference robot, the first robots placed all at
once by direct estimation, or the anchors' priors) and the placement of every other robot once
detections against robots/landmarks already in the graph place it unambiguously
(:func:`swarm_fg.graph.placement.place_robot`). Until then a robot's keyframes, odometry factors
and detections wait; :meth:`Joining.connect` adds them all when it joins, so the graph is never
indeterminate. Shared-bin detections join robots through :mod:`shared_bins`."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..core.events import Detection, RunConfig, Scan
from .factors import pose_key, pose_prior, pose_prior_information
from .increment import TIME_TOLERANCE_S, GraphIncrement, KeyframeRef
from .keyframes import Keyframes
from .odometry import invert_delta
from .placement import PlacementObservation, observation_information, place_robot
from .settings import NoiseSettings, PlacementSettings
from .state import GraphState, RobotState, pose_after

__all__ = ["Joining", "WaitingDetection"]

log = logging.getLogger(__name__)

_EPS_T = TIME_TOLERANCE_S
#: information added to a placement prior, 1/m^2 and 1/rad^2 (sigma 1000 m / 1000 rad: nothing, but positive definite)
_PRIOR_REGULARISER = 1e-6 * np.eye(3)


@dataclass
class WaitingDetection:
    """A classified detection waiting to become a factor: its evaluation time (own sample time
    or scan arrival, s), observer, target (robot or landmark id), the detection and the factors on
    its (range, bearing) sigmas for errors correlated in time (:mod:`swarm_fg.graph.correlation`)."""

    t: float
    observer: int
    target: int
    is_landmark: bool
    det: Detection
    sigma_factors: tuple[float, float] = (1.0, 1.0)


class Joining:
    """Fixes the gauge and places joining robots (see the module doc)."""

    def __init__(
        self,
        config: RunConfig,
        placement: PlacementSettings,
        noise: NoiseSettings,
        state: GraphState,
        keyframes: Keyframes,
        landmarks: dict,
    ) -> None:
        self.config = config
        self.settings = placement
        self.noise = noise
        self.state = state
        self.keyframes = keyframes
        self.landmarks = landmarks
        self.gauge_fixed = False
        self.reference_robot: int | None = None
        self.init_scans: list[Scan] = []  # scans kept for the direct initialiser

    # ------------------------------------------------------------------ gauge
    def fix_gauge(self, t: float, inc: GraphIncrement, pending: list[WaitingDetection]) -> None:
        """Fix the gauge at tick ``t`` if the detections ``pending`` allow it."""
        if self.landmarks:
            self.gauge_fixed = True  # anchors' priors fix it; robots join against them
            return
        if self.settings.initializer == "direct" and self._direct_init(t, inc):
            return
        # the reference robot: one that both sees and is seen (so that its neighbours can be fully
        # placed against it), then the one involved in most detections
        seen: dict[int, int] = {}
        sees: dict[int, int] = {}
        for p in pending:
            if not p.is_landmark:
                sees[p.observer] = sees.get(p.observer, 0) + 1
                seen[p.target] = seen.get(p.target, 0) + 1
        ids = set(seen) | set(sees)
        if not ids:
            return
        if not any(min(seen.get(r, 0), sees.get(r, 0)) for r in ids):
            # nobody both sees and is seen yet: wait a while for a better reference robot
            t_first = min(p.t for p in pending if not p.is_landmark)
            if t - t_first < self.settings.placement_window_s:
                return
        ref = min(
            ids, key=lambda rid: (-min(seen.get(rid, 0), sees.get(rid, 0)), -(seen.get(rid, 0) + sees.get(rid, 0)), rid)
        )
        r = self.state.robots[ref]
        self.reference_robot = ref
        self.gauge_fixed = True
        k0 = self.state.lag.first_insertable(r, t)
        origin = np.zeros(3)
        inc.factors.push_back(
            pose_prior(pose_key(ref, k0), origin, self.settings.gauge_sigma_m, self.settings.gauge_sigma_rad)
        )
        self.connect(r, k0, origin, inc, t)
        log.info("gauge: robot %d's keyframe %d at (0, 0, 0)", ref, k0)

    def _direct_init(self, t: float, inc: GraphIncrement) -> bool:
        """Place the first robots all at once with the direct estimator (swarm_fg.init)."""
        from ..core.errors import SwarmFGError
        from ..init import direct_estimate, initialize_from_scans
        from ..init.scans import observations_from_scans

        if not self.init_scans:
            return False
        try:
            t_ref, res = initialize_from_scans(
                self.config, self.init_scans, max_window_s=self.settings.placement_window_s
            )
        except SwarmFGError as exc:
            log.debug("direct initialisation not possible yet: %s", exc)
            return False
        if res.status == "failed":
            return False
        # the robots the graph can take now are those the observations *among themselves*
        # determine: a robot pinned through a neighbour known only by position (heading free)
        # would enter the graph without those detections, which wait for that neighbour to join
        window = [sc for sc in self.init_scans if sc.t <= t_ref + _EPS_T]
        observations = observations_from_scans(self.config, window)
        while True:  # each re-solve keeps a strict subset, or all of them and ends
            placed = {}
            for rid, pose in res.poses.items():
                r = self.state.robots.get(rid)
                if r is None or not r.kf_t or self.state.odometry_gap_reason(r, t_ref) is not None:
                    continue
                placed[rid] = (r, np.asarray(pose, dtype=float))
            if len(placed) < 2:
                return False
            if res.status == "ok" and len(placed) == len(res.poses):
                break
            res = direct_estimate(
                sorted(placed), [o for o in observations if o.observer in placed and o.target in placed]
            )
            if res.status == "failed":
                return False
        ref = min(placed)
        self.reference_robot = ref
        self.gauge_fixed = True
        for rid in sorted(placed):
            r, pose_ref = placed[rid]
            k0 = self.state.lag.first_insertable(r, t)
            pose0 = pose_after(pose_ref, r.track.delta(t_ref, r.kf_t[k0]))
            if rid == ref:
                inc.factors.push_back(
                    pose_prior(pose_key(rid, k0), pose0, self.settings.gauge_sigma_m, self.settings.gauge_sigma_rad)
                )
            self.connect(r, k0, pose0, inc, t)
        log.info("direct initialisation at t_ref=%.2f: robots %s (status %s)", t_ref, sorted(placed), res.status)
        self.init_scans = []
        return True

    # ------------------------------------------------------------------ joining
    def connect(self, r: RobotState, k_start: int, pose_start: np.ndarray, inc: GraphIncrement, t: float) -> None:
        """Insert robot r's keyframes from k_start on (pose_start at k_start), with their odometry."""
        r.connected = True
        r.joined_at = t
        r.first_in_graph = k_start
        kf = self.keyframes
        kf.insert_pose(r, k_start, pose_start, inc)
        pose = pose_start
        for k0, delta, cov in r.chain:
            if k0 < k_start:
                continue
            kf.insert_between(r, k0, delta, cov, inc)
            pose = pose_after(pose, delta)
            kf.insert_pose(r, k0 + 1, pose, inc)
        r.chain.clear()
        last = len(r.kf_t) - 1
        inc.keyframes.append(KeyframeRef(r.rid, last, r.kf_t[last], pose_key(r.rid, last)))
        inc.joined.append(r.rid)

    def connect_placed(self, r: RobotState, pose_last: np.ndarray, k_start: int, inc: GraphIncrement, t: float) -> None:
        """Join robot r placed at ``pose_last`` (3,) at its latest keyframe: walk back to
        ``k_start`` through the waiting odometry, then :meth:`connect`."""
        pose = pose_last
        deltas = {k0: d for k0, d, _ in r.chain}
        for k in range(len(r.kf_t) - 2, k_start - 1, -1):
            pose = pose_after(pose, invert_delta(deltas[k]))
        self.connect(r, k_start, pose, inc, t)

    def known_entity(self, p: WaitingDetection, other: int, other_is_lm: bool) -> np.ndarray | None:
        """The position (2,) of landmark ``other`` or the estimated pose (3,) of robot ``other``
        at ``p``'s time, None when that robot cannot serve (not in the graph, or its keyframe's
        estimate forgotten). With a fixed lag a keyframe already marginalised still serves: its
        last estimate places a joining robot as well as a keyframe in the window does."""
        if other_is_lm:
            lm = self.landmarks[other]
            return np.array([lm.x_m, lm.y_m])
        r = self.state.robots.get(other)
        if r is None or not r.connected or r.keyframe_before(p.t) < r.first_in_graph:
            return None
        return self.state.pose_at(r, p.t)

    def joining_start(self, r: RobotState, t: float) -> int:
        """The first keyframe of robot r a join at tick ``t`` inserts."""
        return max(self.state.lag.first_insertable(r, t), r.rejoin_from)

    def place_robots(self, t: float, inc: GraphIncrement, pending: list[WaitingDetection]) -> None:
        """Join every robot that the identified detections ``pending`` of the placement window place."""
        s = self.settings
        t_min = t - s.placement_window_s
        progress = True
        while progress:
            progress = False
            for r in self.state.robots.values():
                if r.connected or not r.kf_t or not r.active:
                    continue
                obs: list[PlacementObservation] = []
                obs_times: list[float] = []
                beyond: list[bool] = []  # per observation: it cannot become a factor (older than the lag)
                t_ref = r.kf_t[-1]
                k_start = self.joining_start(r, t)
                for p in pending:
                    if p.t < t_min or (p.observer != r.rid and p.target != r.rid):
                        continue
                    if r.keyframe_before(p.t) < r.rejoin_from:
                        continue  # before the robot lost its chain: its odometry does not reach t_ref
                    # a detection older than the lag still places the robot (through its odometry to
                    # t_ref) though it cannot become a factor: a fixed lag shorter than the placement
                    # window would otherwise see too little (one landmark ahead leaves the heading free)
                    other, other_is_lm = (p.target, p.is_landmark) if p.observer == r.rid else (p.observer, False)
                    known = self.known_entity(p, other, other_is_lm)
                    if known is None:
                        continue
                    kind = "sees" if p.observer == r.rid else "seen_by"
                    if kind == "sees":
                        known = known[:2]
                    beyond.append(
                        r.keyframe_before(p.t) < k_start
                        or (not other_is_lm and self.state.graph_pose_at(other, p.t) is None)
                    )
                    sr, sb = self.noise.sigmas(p.det.range_m)
                    off = np.array(r.track.delta(t_ref, p.t))
                    obs_times.append(p.t)
                    obs.append(PlacementObservation(kind, known, off, p.det.range_m, p.det.bearing_rad, sr, sb))
                if len(obs) < s.placement_min_detections:
                    continue
                signature = (len(obs), max(o_t for o_t in obs_times))
                if signature == r.last_attempt:
                    continue
                r.last_attempt = signature
                res = place_robot(
                    obs,
                    self.noise.huber_k,
                    s.placement_max_sigma_m,
                    s.placement_max_sigma_rad,
                    s.placement_min_detections,
                )
                if not res.ok:
                    log.debug("t=%.2f robot %d not placed yet: %s", t, r.rid, res.reason)
                    continue
                self.connect_placed(r, res.pose, k_start, inc, t)
                old = [o for o, b in zip(obs, beyond) if b]
                if old:
                    # what the detections beyond the lag told about the pose joins as a prior on it
                    # (the others become factors); regularised, since alone it may leave a direction free
                    info = observation_information(res.pose, old, self.noise.huber_k) + _PRIOR_REGULARISER
                    inc.factors.push_back(pose_prior_information(pose_key(r.rid, len(r.kf_t) - 1), res.pose, info))
                log.info("t=%.2f robot %d joined from %d detections", t, r.rid, len(obs))
                progress = True
