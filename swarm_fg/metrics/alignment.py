"""Best-fit planar rigid alignment (Kabsch with centroids, no reflection), as the paper scores."""

from __future__ import annotations

import math

import numpy as np

from ..core.convert import wrap_angle

__all__ = ["align_se2", "apply_se2", "aligned_position_errors"]


def align_se2(source_xy: np.ndarray, target_xy: np.ndarray) -> tuple[float, np.ndarray]:
    """Rotation angle (rad) and translation (2,) that best map ``source_xy`` onto ``target_xy``.

    Both arrays are (N, 2) in metres, row i of one matching row i of the other, N >= 1.
    Minimises sum ||R(angle) s_i + t - t_i||^2 over proper rotations (no reflection); with one
    point only the translation is determined (angle 0).
    """
    s = np.asarray(source_xy, dtype=float)
    d = np.asarray(target_xy, dtype=float)
    cs, cd = s.mean(axis=0), d.mean(axis=0)
    if len(s) < 2:
        return 0.0, cd - cs
    a, b = s - cs, d - cd
    # for 2-D the optimal angle has a closed form: atan2(sum cross, sum dot)
    angle = math.atan2(
        float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    )
    c, sn = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -sn], [sn, c]])
    return angle, cd - rot @ cs


def apply_se2(angle_rad: float, translation: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Apply a planar rigid transform to poses (N, 3) (x, y, theta) or points (N, 2)."""
    p = np.asarray(poses, dtype=float)
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    out = p.copy()
    out[:, 0] = c * p[:, 0] - s * p[:, 1] + translation[0]
    out[:, 1] = s * p[:, 0] + c * p[:, 1] + translation[1]
    if p.shape[1] >= 3:
        out[:, 2] = wrap_angle(p[:, 2] + angle_rad)
    return out


def aligned_position_errors(est_poses: np.ndarray, true_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-robot position error (m) and heading error (rad, wrapped) after best-fit alignment.

    ``est_poses`` and ``true_poses`` are (N, 3) for the same N robots at one instant.
    """
    angle, t = align_se2(est_poses[:, :2], true_poses[:, :2])
    aligned = apply_se2(angle, t, est_poses)
    pos = np.hypot(aligned[:, 0] - true_poses[:, 0], aligned[:, 1] - true_poses[:, 1])
    head = np.abs(wrap_angle(aligned[:, 2] - true_poses[:, 2]))
    return pos, np.atleast_1d(head)
