"""Exact differential-drive arcs: a robot's pose after driving a constant twist for some time."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["arc"]


def arc(pose: np.ndarray, v: np.ndarray, w: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses (x, y, theta) after driving twist (v, w) for dt from ``pose`` (arrays (K, 3), (K,)); exact arcs.

    Uses ``sin(a)/a = sinc`` and ``(1 - cos a)/a = sin(a/2) sinc(a/2)``, exact at a = 0.
    """
    dth = w * dt
    half = 0.5 * dth
    sinc_half = np.sinc(half / math.pi)
    vdt = v * dt
    dxb = vdt * sinc_half * np.cos(half)  # sin(a)/a = sinc(a/2) cos(a/2)
    dyb = vdt * sinc_half * np.sin(half)
    th = pose[..., 2]
    ct, st = np.cos(th), np.sin(th)
    return pose[..., 0] + ct * dxb - st * dyb, pose[..., 1] + st * dxb + ct * dyb, th + dth
