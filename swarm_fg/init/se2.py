"""Vectorised planar pose algebra on (..., 3) arrays (x_m, y_m, theta_rad) for the initializer."""

from __future__ import annotations

import numpy as np

from ..core.convert import wrap_angle

__all__ = ["compose", "inverse", "transform_points", "rot"]


def rot(theta_rad: np.ndarray | float) -> np.ndarray:
    """Rotation matrices R(theta), shape (..., 2, 2), mapping body-frame vectors to world."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.stack((np.stack((c, -s), axis=-1), np.stack((s, c), axis=-1)), axis=-2)


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ⊕ b`` for pose arrays broadcasting over leading dims: b expressed in a's frame -> world."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack((x, y, wrap_angle(a[..., 2] + b[..., 2])), axis=-1)


def inverse(a: np.ndarray) -> np.ndarray:
    """``a^-1`` for pose arrays (..., 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -(c * a[..., 0] + s * a[..., 1])
    y = -(-s * a[..., 0] + c * a[..., 1])
    return np.stack((x, y, wrap_angle(-a[..., 2])), axis=-1)


def transform_points(pose: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Points (..., 2) given in the frame of ``pose`` (..., 3) -> world points (..., 2)."""
    pose = np.asarray(pose, dtype=float)
    xy = np.asarray(xy, dtype=float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    return np.stack(
        (pose[..., 0] + c * xy[..., 0] - s * xy[..., 1], pose[..., 1] + s * xy[..., 0] + c * xy[..., 1]), axis=-1
    )
