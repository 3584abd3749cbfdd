"""What the graph builder knows between ticks, shared by its collaborators: per robot its
odometry track, keyframe times and whether it is in the graph (:class:`RobotState`); the
estimates, drop counts and the fixed-lag window (:class:`GraphState`)."""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .estimate_cache import EstimateCache
from .factors import pose_key
from .fixed_lag import LagWindow
from .increment import TIME_TOLERANCE_S
from .odometry import OdometryTrack, compose_delta
from .odometry import wrap as wrap_angle

__all__ = ["COUNT_NAMES", "GraphState", "RobotState", "pose_after"]

_EPS_T = TIME_TOLERANCE_S

#: what :attr:`GraphState.counts` counts (detections used or dropped, and why; odometry problems)
COUNT_NAMES = (
    "detections_total",
    "used_robot",
    "used_landmark",
    "dropped_self",
    "dropped_ambiguous_identity",
    "dropped_unknown_target",
    "dropped_landmark_unused",
    "dropped_before_odometry",
    "dropped_after_odometry",
    "dropped_outside_lag",
    "dropped_stale_unconnected",
    "odometry_gaps",
    "dropped_invalid",
    "odometry_invalid",
)


def pose_after(prev: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """The pose (3,) reached from pose ``prev`` (3,) by the body-frame ``delta`` (3,), heading wrapped."""
    p = compose_delta(prev, delta)
    return np.array([p[0], p[1], wrap_angle(p[2])])


@dataclass
class RobotState:
    """One robot: its odometry track, keyframe times (s) and its place in the graph."""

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

    def keyframe_before(self, t: float) -> int:
        """Index of the latest keyframe at or before ``t`` (s) (0 before the first)."""
        return max(0, bisect.bisect_right(self.kf_t, t + _EPS_T) - 1)

    def odometry_gap_reason(self, t: float, max_extrapolation_s: float) -> str | None:
        """Why the odometry cannot give this robot's pose at ``t`` (a count name), or None."""
        if not len(self.track) or t < self.track.t_first - _EPS_T:
            return "dropped_before_odometry"
        if t > self.track.t_last + max_extrapolation_s + _EPS_T:
            return "dropped_after_odometry"
        return None


class GraphState:
    """The robots, the estimates of the variables in the graph, the drop counts and the
    fixed-lag window, shared by the builder's collaborators."""

    def __init__(self, lag: LagWindow, max_extrapolation_s: float) -> None:
        self.robots: dict[int, RobotState] = {}
        self.estimates = EstimateCache()
        self.counts: dict[str, int] = dict.fromkeys(COUNT_NAMES, 0)
        self.lag = lag
        self.max_extrapolation_s = max_extrapolation_s
        #: set by a fixed-lag solver: whether a key is still a variable (not marginalised)
        self.key_exists: Callable[[int], bool] | None = None
        #: self-calibration variables handed out (swarm_fg.graph.selfcal)
        self.scale_keys: set[int] = set()
        self.t_last_tick: float | None = None

    def odometry_gap_reason(self, r: RobotState, t: float) -> str | None:
        """See :meth:`RobotState.odometry_gap_reason`."""
        return r.odometry_gap_reason(t, self.max_extrapolation_s)

    def pose_at(self, r: RobotState, t: float) -> np.ndarray | None:
        """Current estimate of robot r's pose at time t (from the keyframe before t), or None."""
        j = r.keyframe_before(t)
        est = self.estimates.get(pose_key(r.rid, j))
        if est is None:
            return None
        return pose_after(est, r.track.delta(r.kf_t[j], t))

    def graph_pose_at(self, rid: int, t: float) -> np.ndarray | None:
        """Robot ``rid``'s estimated pose at ``t`` when it is in the graph and its keyframe before
        ``t`` is inside the window of the last tick; else None."""
        r = self.robots.get(rid)
        if r is None or not r.connected:
            return None
        j = r.keyframe_before(t)
        if j < r.first_in_graph or r.kf_t[j] < self.lag.floor(self.t_last_tick) - _EPS_T:
            return None
        return self.pose_at(r, t)
