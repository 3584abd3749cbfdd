"""The one result type every estimator returns: per-robot pose trajectories with covariances."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .events import PoseEstimate

__all__ = ["RobotTrajectory", "SwarmEstimate"]


@dataclass(frozen=True)
class RobotTrajectory:
    """One robot's estimated poses.

    ``t`` shape (K,) seconds, increasing; ``poses`` shape (K, 3) as (x_m, y_m, theta_rad) in the
    estimator's world frame; ``cov`` shape (K, 3, 3), world-frame covariance of (x, y, theta),
    or None when the estimator gives none.
    """

    robot: int
    t: np.ndarray
    poses: np.ndarray
    cov: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.poses.shape != (len(self.t), 3):
            raise ValueError(f"poses must be (K, 3) for K={len(self.t)}, got {self.poses.shape}")
        if self.cov is not None and self.cov.shape != (len(self.t), 3, 3):
            raise ValueError(f"cov must be (K, 3, 3), got {self.cov.shape}")


@dataclass
class SwarmEstimate:
    """Trajectories of all robots from one method, plus how long the method took."""

    method: str
    trajectories: dict[int, RobotTrajectory] = field(default_factory=dict)
    runtime_s: float = float("nan")
    info: dict[str, Any] = field(default_factory=dict)  #: method-specific figures (JSON-able)

    @property
    def robot_ids(self) -> tuple[int, ...]:
        """Ids of the robots with at least one pose."""
        return tuple(sorted(self.trajectories))

    def to_pose_events(self) -> list[PoseEstimate]:
        """Flatten into time-ordered :class:`PoseEstimate` events (for logging)."""
        out: list[PoseEstimate] = []
        for rid, tr in self.trajectories.items():
            for k in range(len(tr.t)):
                cov = tuple(float(c) for c in tr.cov[k].ravel()) if tr.cov is not None else ()
                x, y, th = tr.poses[k]
                out.append(PoseEstimate(float(tr.t[k]), rid, float(x), float(y), float(th), self.method, cov))
        out.sort(key=lambda e: (e.t, e.robot))
        return out

    @classmethod
    def from_pose_events(
        cls, method: str, events: Iterable[PoseEstimate], runtime_s: float = float("nan")
    ) -> SwarmEstimate:
        """Group :class:`PoseEstimate` events of one method back into trajectories."""
        by_robot: dict[int, list[PoseEstimate]] = {}
        for e in events:
            by_robot.setdefault(e.robot, []).append(e)
        trajs = {}
        for rid, evs in by_robot.items():
            evs.sort(key=lambda e: e.t)
            t = np.array([e.t for e in evs])
            poses = np.array([[e.x_m, e.y_m, e.theta_rad] for e in evs])
            cov = None
            if all(len(e.cov) == 9 for e in evs):
                cov = np.array([np.reshape(e.cov, (3, 3)) for e in evs])
            trajs[rid] = RobotTrajectory(rid, t, poses, cov)
        return cls(method, trajs, runtime_s)
