"""Range/bearing measurement model between two planar poses (shared by graph, UKF, sim)."""

from __future__ import annotations

import math

import numpy as np

from ..core.convert import wrap_angle

__all__ = ["predict_range_bearing", "range_bearing_jacobian"]


def predict_range_bearing(observer_pose: np.ndarray, target_xy: np.ndarray) -> tuple[float, float]:
    """Range (m) and bearing (rad, CCW from the observer's forward axis) to a world point.

    ``observer_pose`` is (x_m, y_m, theta_rad); ``target_xy`` is (x_m, y_m).
    """
    dx, dy = target_xy[0] - observer_pose[0], target_xy[1] - observer_pose[1]
    return math.hypot(dx, dy), wrap_angle(math.atan2(dy, dx) - observer_pose[2])


def range_bearing_jacobian(observer_pose: np.ndarray, target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of (range, bearing) w.r.t. the observer pose (2x3) and the target point (2x2)."""
    dx, dy = target_xy[0] - observer_pose[0], target_xy[1] - observer_pose[1]
    q = dx * dx + dy * dy
    r = math.sqrt(q)
    j_target = np.array([[dx / r, dy / r], [-dy / q, dx / q]])
    j_observer = np.array([[-dx / r, -dy / r, 0.0], [dy / q, -dx / q, -1.0]])
    return j_observer, j_target
