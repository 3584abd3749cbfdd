"""Per-robot history of zero-order-hold odometry twists, and the exact motion between two times.

An :class:`~swarm_fg.core.events.Odometry` event holds its twist from ``t`` until the robot's next
Odometry. Before a robot's first Odometry it is taken to stand still. The motion between two
times is the exact arc composition of the twist pieces in between (models.diffdrive), so the
UKF predicts with the same kinematics as the factor graph.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from ..models.diffdrive import arc_delta, between
from .angle_ukf import wrap_scalar

__all__ = ["TwistHistory", "compose_fast"]

_IDENTITY = np.zeros(3)


def compose_fast(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Same as :func:`swarm_fg.models.diffdrive.compose` (pose (3,) ⊕ body delta (3,)), scalar-fast.

    The UKF calls this once per sigma point per step; the numpy-based angle wrap of the shared
    function dominated the run time.
    """
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return np.array([x + c * delta[0] - s * delta[1], y + s * delta[0] + c * delta[1], wrap_scalar(th + delta[2])])


class TwistHistory:
    """Piecewise-constant body twists of one robot, appended in time order."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._v: list[float] = []
        self._w: list[float] = []

    def add(self, t: float, v_mps: float, omega_radps: float) -> None:
        """Record that the twist ``(v_mps, omega_radps)`` holds from ``t`` (s) on.

        An event older than the newest one is inserted in order (late arrival).
        """
        if self._t and t < self._t[-1]:
            i = bisect.bisect_right(self._t, t)
            self._t.insert(i, t)
            self._v.insert(i, v_mps)
            self._w.insert(i, omega_radps)
            return
        self._t.append(t)
        self._v.append(v_mps)
        self._w.append(omega_radps)

    @property
    def t_last(self) -> float | None:
        """Time of the newest twist, s (None before the first)."""
        return self._t[-1] if self._t else None

    def prune(self, t_keep_s: float) -> None:
        """Forget pieces that ended before ``t_keep_s`` (keeps the piece covering it)."""
        i = bisect.bisect_right(self._t, t_keep_s) - 1
        if i > 0:
            del self._t[:i], self._v[:i], self._w[:i]

    def delta(self, t_from: float, t_to: float) -> np.ndarray:
        """Body-frame motion (3,) with ``pose(t_to) = pose(t_from) ⊕ delta`` (either order of times)."""
        if t_to == t_from:
            return _IDENTITY.copy()
        if t_to < t_from:
            forward = self.delta(t_to, t_from)
            return between(forward, _IDENTITY)
        i = bisect.bisect_right(self._t, t_from) - 1
        if i >= 0 and (i + 1 >= len(self._t) or self._t[i + 1] >= t_to):
            return arc_delta(self._v[i], self._w[i], t_to - t_from)  # one piece covers it
        pose = _IDENTITY.copy()
        t = t_from
        while t < t_to:
            t_next = self._t[i + 1] if i + 1 < len(self._t) else float("inf")
            t_end = min(t_next, t_to)
            if i >= 0:
                pose = compose_fast(pose, arc_delta(self._v[i], self._w[i], t_end - t))
            t = t_end
            i += 1
        return pose
