"""Factors of the decentralized estimators on SE(2) poses stored as vectors (x_m, y_m, theta_rad).

World frame x forward, y left, theta CCW. Each factor gives, at a linearization point, its
residual ``r = z - h(x0)`` (angles wrapped), its Jacobian ``J`` (m x 3n, one 3-column block per
pose, in the order of ``keys``) and its weight ``W`` (m x m, the inverse noise covariance,
scaled down by the robust kernel, Huber or Cauchy, when ``huber_k`` is set: Robot Web's robust factors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..core.convert import wrap_angle

__all__ = [
    "Factor",
    "LinearFactor",
    "PriorFactor",
    "BetweenFactor",
    "RangeBearingFactor",
    "KnownPointFactor",
    "KERNELS",
    "huber_weight",
    "robust_weight",
]

Key = Any  # hashable: (robot id, keyframe) in the estimators
MIN_RANGE_M = 0.05  #: predicted ranges below this (bodies overlapping) linearize to no information
KERNELS = ("huber", "cauchy")  #: robust kernels of the detection factors


def huber_weight(mahalanobis: float, k: float | None) -> float:
    """Huber IRLS weight of a residual with Mahalanobis norm ``mahalanobis``: 1 inside ``k``,
    ``k / norm`` outside (``k`` None: always 1)."""
    if k is None or mahalanobis <= k:
        return 1.0
    return k / mahalanobis


def robust_weight(mahalanobis: float, k: float | None, kernel: str = "huber") -> float:
    """IRLS weight of a residual with Mahalanobis norm ``mahalanobis`` under ``kernel``
    (:data:`KERNELS`) with threshold ``k``: Huber as :func:`huber_weight`, Cauchy
    ``1 / (1 + (norm / k)^2)``; ``k`` None: always 1."""
    if kernel == "cauchy":
        return 1.0 if k is None else 1.0 / (1.0 + (mahalanobis / k) ** 2)
    return huber_weight(mahalanobis, k)


class Factor(Protocol):
    """What the message passing needs of a factor."""

    keys: tuple[Key, ...]

    def linearize(self, xs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(J (m, 3n), r (m,), W (m, m))`` at the poses ``xs`` (each (3,), order of ``keys``)."""
        ...


def _robust(r: np.ndarray, info: np.ndarray, k: float | None, kernel: str = "huber") -> np.ndarray:
    m = float(math.sqrt(max(float(r @ info @ r), 0.0)))
    return info * robust_weight(m, k, kernel)


@dataclass
class LinearFactor:
    """``z = sum_k A_k x_k + noise``: linear in the raw vectors (no angle wrapping); for tests
    of the message passing, where Gaussian belief propagation is exact."""

    keys: tuple[Key, ...]
    a: np.ndarray  #: (m, 3n)
    z: np.ndarray  #: (m,)
    info: np.ndarray  #: (m, m)

    def linearize(self, xs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :class:`Factor`."""
        x = np.concatenate(xs)
        return self.a, self.z - self.a @ x, self.info


@dataclass
class PriorFactor:
    """A pose prior ``z`` (3,) with information ``info`` (3, 3)."""

    keys: tuple[Key, ...]
    z: np.ndarray
    info: np.ndarray

    def linearize(self, xs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :class:`Factor`."""
        r = self.z - xs[0]
        r[2] = wrap_angle(r[2])
        return np.eye(3), r, self.info


@dataclass
class BetweenFactor:
    """Odometry: pose b seen from pose a, ``z = (dx_m, dy_m, dtheta_rad)`` in a's frame."""

    keys: tuple[Key, ...]
    z: np.ndarray
    info: np.ndarray

    def linearize(self, xs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :class:`Factor`."""
        a, b = xs
        c, s = math.cos(a[2]), math.sin(a[2])
        rt = np.array([[c, s], [-s, c]])
        d = rt @ (b[:2] - a[:2])
        h = np.array([d[0], d[1], b[2] - a[2]])
        j = np.zeros((3, 6))
        j[:2, 0:2] = -rt
        j[:2, 2] = [d[1], -d[0]]
        j[:2, 3:5] = rt
        j[2, 2], j[2, 5] = -1.0, 1.0
        r = self.z - h
        r[2] = wrap_angle(r[2])
        return j, r, self.info


@dataclass
class RangeBearingFactor:
    """A detection: range (m) and bearing (rad, CCW from forward) of the target pose ``keys[1]``
    from the observer, whose sensor pose is its keyframe pose ``keys[0]`` composed with
    ``offset`` (3,) (odometry from the keyframe to the detection's time, in the keyframe's
    frame). ``info`` (2, 2); ``huber_k`` the robust kernel's threshold (Mahalanobis units),
    ``kernel`` which kernel (:data:`KERNELS`)."""

    keys: tuple[Key, ...]
    z: np.ndarray
    info: np.ndarray
    offset: np.ndarray
    huber_k: float | None = 1.345
    kernel: str = "huber"

    def predict(self, xo: np.ndarray, xt: np.ndarray) -> np.ndarray:
        """(range_m, bearing_rad) of pose ``xt`` from keyframe pose ``xo`` (both (3,))."""
        d, _, _ = self._geometry(xo, xt)
        return np.array([math.hypot(d[0], d[1]), math.atan2(d[1], d[0])])

    def _geometry(self, xo: np.ndarray, xt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ca, sa = math.cos(xo[2]), math.sin(xo[2])
        v = np.array([ca * self.offset[0] - sa * self.offset[1], sa * self.offset[0] + ca * self.offset[1]])
        th = xo[2] + self.offset[2]
        c, s = math.cos(th), math.sin(th)
        rt = np.array([[c, s], [-s, c]])
        d = rt @ (xt[:2] - xo[:2] - v)
        return d, rt, v

    def linearize(self, xs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :class:`Factor`."""
        xo, xt = xs
        d, rt, v = self._geometry(xo, xt)
        rng = math.hypot(d[0], d[1])
        if rng < MIN_RANGE_M:  # robots cannot overlap: no usable linearization here, no information
            return np.zeros((2, 6)), np.zeros(2), np.zeros((2, 2))
        dd = np.zeros((2, 6))  # d wrt (xo, xt)
        dd[:, 0:2] = -rt
        dd[:, 2] = np.array([d[1], -d[0]]) - rt @ np.array([-v[1], v[0]])
        dd[:, 3:5] = rt
        dh = np.array([[d[0] / rng, d[1] / rng], [-d[1] / rng**2, d[0] / rng**2]])
        j = dh @ dd
        r = self.z - np.array([rng, math.atan2(d[1], d[0])])
        r[1] = wrap_angle(r[1])
        return j, r, _robust(r, self.info, self.huber_k, self.kernel)


@dataclass
class KnownPointFactor:
    """A detection of a landmark at the known world position ``point`` (2,), m: range and
    bearing from the observer's sensor pose (its keyframe pose ``keys[0]`` composed with
    ``offset`` (3,), as :class:`RangeBearingFactor`); a factor on that one pose. ``info``
    (2, 2) includes the landmark's position uncertainty."""

    keys: tuple[Key, ...]
    z: np.ndarray
    info: np.ndarray
    offset: np.ndarray
    point: np.ndarray
    huber_k: float | None = 1.345
    kernel: str = "huber"

    def linearize(self, xs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :class:`Factor`."""
        pair = RangeBearingFactor(self.keys, self.z, self.info, self.offset, self.huber_k, self.kernel)
        j, r, w = pair.linearize([xs[0], np.array([self.point[0], self.point[1], 0.0])])
        return j[:, :3], r, w
