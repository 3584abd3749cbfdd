"""Differential-drive kinematics: exact arc integration of a constant twist, and its noise.

Pose convention: (x_m, y_m, theta_rad), world frame, theta CCW from world +x. A twist
(v_mps, omega_radps) is in the body frame (x forward, CCW yaw rate).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.convert import wrap_angle

__all__ = ["arc_delta", "compose", "between", "integrate_twist", "OdometryNoise"]

_SMALL_OMEGA = 1e-9


def arc_delta(v_mps: float, omega_radps: float, dt_s: float) -> np.ndarray:
    """Body-frame pose change (dx, dy, dtheta) after driving a constant twist for ``dt_s``.

    Exact circular-arc motion; the straight-line limit is taken for |omega| ~ 0. Shape (3,).
    """
    dth = omega_radps * dt_s
    if abs(omega_radps) < _SMALL_OMEGA:
        # second-order series of sin(dth)/w and (1-cos(dth))/w
        return np.array([v_mps * dt_s, 0.5 * v_mps * dt_s * dth, dth])
    r = v_mps / omega_radps
    # 1 - cos(x) = 2 sin^2(x/2) avoids cancellation for small turns
    return np.array([r * math.sin(dth), 2.0 * r * math.sin(0.5 * dth) ** 2, dth])


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``pose ⊕ delta``: apply a body-frame delta (3,) to a world pose (3,); theta wrapped."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return np.array([x + c * delta[0] - s * delta[1], y + s * delta[0] + c * delta[1], wrap_angle(th + delta[2])])


def between(pose_a: np.ndarray, pose_b: np.ndarray) -> np.ndarray:
    """``pose_a^-1 ⊕ pose_b``: pose b in the frame of pose a, (3,)."""
    dx, dy = pose_b[0] - pose_a[0], pose_b[1] - pose_a[1]
    c, s = math.cos(pose_a[2]), math.sin(pose_a[2])
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(pose_b[2] - pose_a[2])])


def integrate_twist(pose: np.ndarray, v_mps: float, omega_radps: float, dt_s: float) -> np.ndarray:
    """World pose after driving ``(v, omega)`` for ``dt_s`` from ``pose``, exact arc, (3,)."""
    return compose(pose, arc_delta(v_mps, omega_radps, dt_s))


class OdometryNoise:
    """Odometry noise that grows with distance travelled and angle turned.

    Per unit of motion: ``sigma_xy = sigma_per_m * distance + sigma_xy_floor``, heading
    ``sigma_theta = sigma_per_rad * |turn| + sigma_theta_per_m * distance + floor``; the
    covariance of a body-frame delta is diagonal in (along, across, theta) in these terms.
    """

    def __init__(
        self,
        sigma_per_m: float = 0.05,
        sigma_per_rad: float = 0.05,
        sigma_theta_per_m: float = 0.1,
        sigma_xy_floor_m: float = 1e-3,
        sigma_theta_floor_rad: float = 1e-3,
    ) -> None:
        self.sigma_per_m = sigma_per_m
        self.sigma_per_rad = sigma_per_rad
        self.sigma_theta_per_m = sigma_theta_per_m
        self.sigma_xy_floor_m = sigma_xy_floor_m
        self.sigma_theta_floor_rad = sigma_theta_floor_rad

    def covariance(self, distance_m: float, turn_rad: float) -> np.ndarray:
        """3x3 covariance of a body-frame delta after ``distance_m`` of travel and ``turn_rad`` of turn.

        Variances add linearly with the amount of motion (a random walk), plus a floor.
        """
        d, a = abs(distance_m), abs(turn_rad)
        var_xy = (self.sigma_per_m**2) * d + self.sigma_xy_floor_m**2
        var_th = (self.sigma_per_rad**2) * a + (self.sigma_theta_per_m**2) * d + self.sigma_theta_floor_rad**2
        return np.diag([var_xy, var_xy, var_th])
