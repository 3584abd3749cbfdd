"""A filterpy ``UnscentedKalmanFilter`` made safe for states and measurements holding angles.

The paper's UKF (shared/reference/swarm-thesis-hardware-and-software.md §2.7) wraps angles in
every residual and takes circular means of angles; it also symmetrises ``P`` before drawing
sigma points. This module does the same for any state layout, so the swarm UKF
(:mod:`swarm_fg.baseline.ukf`) and the linear check against a Kalman filter
(tests/test_ukf_linear.py) go through one code path.

filterpy 2.0 notes (why the wrapper looks like this):

* ``update(z, R=..., hx=..., **hx_args)`` accepts a measurement of any length per call; the
  caller passes a full ``len(z) x len(z)`` ``R``.
* ``update`` reuses ``sigmas_f`` from the last ``predict``. When two updates follow each other
  without a predict (two scans arriving in one step), the stale sigma points would describe
  the prior, not the current posterior; :meth:`AngleAwareUKF.update` redraws them first.
* ``z_mean_fn`` / ``residual_z`` are attributes read at each update, so they are set per call
  from the measurement's angle mask.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["AngleAwareUKF", "FilterFault", "circular_weighted_mean", "angle_residual", "wrap_scalar"]

log = logging.getLogger(__name__)


class FilterFault(Exception):
    """Internal: the filter's covariance could not be factorised or became non-finite."""


_TWO_PI = 2.0 * math.pi


def wrap_scalar(angle_rad: float) -> float:
    """Fast scalar form of :func:`swarm_fg.core.convert.wrap_angle`: wrap to (-pi, pi] (rad)."""
    r = math.remainder(angle_rad, _TWO_PI)
    return math.pi if r <= -math.pi else r


def circular_weighted_mean(sigmas: np.ndarray, weights: np.ndarray, angle_mask: np.ndarray) -> np.ndarray:
    """Weighted mean of sigma points (S, n); entries where ``angle_mask`` (n,) is True are angles.

    Angles are averaged as ``atan2(sum w sin, sum w cos)`` (rad, wrapped); other entries
    arithmetically. Weights may be negative (Merwe points with small alpha).
    """
    mean = weights @ sigmas
    if np.any(angle_mask):
        ang = sigmas[:, angle_mask]
        mean[angle_mask] = np.arctan2(weights @ np.sin(ang), weights @ np.cos(ang))
    return mean


def angle_residual(a: np.ndarray, b: np.ndarray, angle_mask: np.ndarray) -> np.ndarray:
    """``a - b`` with the entries flagged in ``angle_mask`` wrapped to (-pi, pi]."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    for i in np.flatnonzero(angle_mask):
        d[i] = wrap_scalar(float(d[i]))
    return d


def _residual_fn(angle_mask: np.ndarray) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``angle_residual`` specialised to one mask (the hot path of every sigma point)."""
    idx = [int(i) for i in np.flatnonzero(angle_mask)]

    def residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = a - b
        for i in idx:
            d[i] = wrap_scalar(d[i])
        return d

    return residual


def _angle_ut(angle_mask: np.ndarray) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    """filterpy's ``unscented_transform`` for one angle mask, vectorised (no per-sigma loop).

    Same result as ``unscented_transform(sigmas, Wm, Wc, noise_cov, mean_fn, residual_fn)`` with
    the circular mean and wrapped residuals of ``angle_mask``.
    """
    mask = np.asarray(angle_mask, dtype=bool)
    has_angles = bool(np.any(mask))

    def ut(
        sigmas: np.ndarray,
        Wm: np.ndarray,
        Wc: np.ndarray,
        noise_cov: np.ndarray | None = None,
        mean_fn: Any = None,
        residual_fn: Any = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        x = circular_weighted_mean(sigmas, Wm, mask)
        y = sigmas - x
        if has_angles:
            y[:, mask] = np.remainder(y[:, mask] + math.pi, _TWO_PI) - math.pi
        P = (y.T * Wc) @ y
        if noise_cov is not None:
            P = P + noise_cov
        return x, P

    return ut


def _symmetric_cholesky(a: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor U (U.T @ U == a) of the symmetrised ``a``, with a small jitter if needed."""
    sym = 0.5 * (a + a.T)
    try:
        return np.linalg.cholesky(sym).T
    except np.linalg.LinAlgError:
        pass
    if not np.isfinite(sym).all():
        raise FilterFault("covariance is not finite")
    scale = max(float(np.trace(sym)) / len(sym), 1e-300)
    for jitter in (1e-12, 1e-9, 1e-6):
        try:
            return np.linalg.cholesky(sym + jitter * scale * np.eye(len(sym))).T
        except np.linalg.LinAlgError:
            continue
    raise FilterFault("covariance is not positive definite")


class AngleAwareUKF:
    """One filterpy UKF with angle-aware means and residuals.

    ``state_angle_mask`` (n,) flags the state entries that are angles (rad). ``fx(x, dt, **kw)``
    is the motion model. Sigma points are Merwe's scaled points with ``alpha, beta, kappa``.
    ``Q`` (n, n) is added once per :meth:`predict` call. The state is ``x`` (n,), covariance
    ``P`` (n, n), in whatever frame and units the caller uses.
    """

    def __init__(
        self,
        x0: np.ndarray,
        P0: np.ndarray,
        Q: np.ndarray,
        fx: Callable[..., np.ndarray],
        state_angle_mask: np.ndarray,
        alpha: float = 1e-5,
        beta: float = 2.0,
        kappa: float = 0.0,
    ) -> None:
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

        n = len(x0)
        self.state_angle_mask = np.asarray(state_angle_mask, dtype=bool)
        mask = self.state_angle_mask

        residual_x = _residual_fn(mask)
        idx = [int(i) for i in np.flatnonzero(mask)]

        def state_add(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
            out = np.asarray(x, dtype=float) + dx
            for i in idx:
                out[i] = wrap_scalar(out[i])
            return out

        # sigma points as x +- columns of the square root (angles left unwrapped: fx, the means and
        # the residuals all handle that)
        self.points = MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa, sqrt_method=_symmetric_cholesky)
        self.ukf = UnscentedKalmanFilter(
            dim_x=n,
            dim_z=1,
            dt=1.0,
            hx=None,
            fx=fx,
            points=self.points,
            x_mean_fn=lambda s, w: circular_weighted_mean(s, w, mask),
            residual_x=residual_x,
            state_add=state_add,
        )
        self.ukf.x = np.array(x0, dtype=float)
        self.ukf.P = np.array(P0, dtype=float)
        self.ukf.Q = np.array(Q, dtype=float)
        self.fx = fx
        self._state_ut = _angle_ut(mask)

    @property
    def x(self) -> np.ndarray:
        """Current mean (n,)."""
        return self.ukf.x

    @property
    def P(self) -> np.ndarray:
        """Current covariance (n, n)."""
        return self.ukf.P

    def set_state(self, x: np.ndarray, P: np.ndarray) -> None:
        """Overwrite mean (n,) and covariance (n, n) (re-initialisation, frame changes)."""
        self.ukf.x = np.array(x, dtype=float)
        self.ukf.P = np.array(P, dtype=float)

    def predict(self, dt: float, Q: np.ndarray | None = None, **fx_args: Any) -> None:
        """Propagate by ``dt`` seconds through ``fx``; adds ``Q`` (default: the filter's Q).

        Raises :class:`FilterFault` (state left as before) when the covariance breaks down.
        """
        x_old, P_old = self.ukf.x.copy(), self.ukf.P.copy()
        if Q is not None:
            q_keep, self.ukf.Q = self.ukf.Q, Q
        try:
            self.ukf.predict(dt=dt, UT=self._state_ut, **fx_args)
            self._check()
        except (FilterFault, ValueError, np.linalg.LinAlgError) as exc:
            self.ukf.x, self.ukf.P = x_old, P_old
            raise FilterFault(f"predict failed: {exc}") from None
        finally:
            if Q is not None:
                self.ukf.Q = q_keep

    def update(
        self, z: np.ndarray, R: np.ndarray, hx: Callable[..., np.ndarray], z_angle_mask: np.ndarray, **hx_args: Any
    ) -> float:
        """Fuse measurement ``z`` (m,) with noise ``R`` (m, m) through ``hx(x, **hx_args) -> (m,)``.

        Entries flagged in ``z_angle_mask`` (m,) are angles (rad): wrapped in residuals and
        averaged on the circle. Returns the normalised innovation squared (NIS, dimension m).
        Raises :class:`FilterFault` (state left as before) when the update breaks down.
        """
        u = self.ukf
        zmask = np.asarray(z_angle_mask, dtype=bool)
        u.z_mean = lambda s, w: circular_weighted_mean(s, w, zmask)
        u.residual_z = _residual_fn(zmask)
        u._dim_z = len(z)  # noqa: SLF001 (filterpy sizes its update by this; no public setter)
        x_old, P_old = u.x.copy(), u.P.copy()
        try:
            u.sigmas_f = self.points.sigma_points(u.x, u.P)
            u.update(np.asarray(z, dtype=float), R=np.asarray(R, dtype=float), UT=_angle_ut(zmask), hx=hx, **hx_args)
            self._check()
            nis = float(u.y @ u.SI @ u.y)
        except (FilterFault, ValueError, np.linalg.LinAlgError) as exc:
            u.x, u.P = x_old, P_old
            raise FilterFault(f"update failed: {exc}") from None
        return nis

    def _check(self) -> None:
        u = self.ukf
        if not (np.isfinite(u.x).all() and np.isfinite(u.P).all()):
            raise FilterFault("state or covariance is not finite")
        u.P = 0.5 * (u.P + u.P.T)
        if u.P.diagonal().min() <= 0.0:
            raise FilterFault("covariance lost positive variances")
