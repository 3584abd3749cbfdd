"""A small Levenberg–Marquardt for the initializer's sparse least squares (robust losses by IRLS).

Why not ``scipy.optimize.least_squares``: with a sparse Jacobian it only offers the iterative
``lsmr`` trust-region solver, whose inexact steps needed ~200 iterations on a 20-robot noisy
case (1 s). Here the normal equations (at most a few hundred unknowns) are formed sparsely and
solved exactly by a dense Cholesky: Gauss–Newton converges in a handful of steps.

Losses on whitened residuals r: "linear" r^2/2; "huber" (k = 1.345); "cauchy"
(c = 2.3849, c^2/2 log(1 + (r/c)^2)): redescending, so a far-too-long blind-spot range stops
pulling once it is far off (Huber keeps a constant pull and, with two disagreeing views of
one pair, leaves a flat valley between them).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg
from scipy.sparse import csr_matrix

from ..core.errors import InputError

__all__ = ["levenberg_marquardt", "robust_cost", "LOSSES"]

LOSSES = ("linear", "huber", "cauchy")
_HUBER_K = 1.345
_CAUCHY_C = 2.3849


def robust_cost(res: np.ndarray, loss: str = "linear") -> float:
    """sum rho(r) for whitened residuals ``res`` under ``loss`` (one of :data:`LOSSES`)."""
    if loss == "linear":
        return 0.5 * float(res @ res)
    a = np.abs(res)
    if loss == "huber":
        k = _HUBER_K
        return float(np.sum(np.where(a <= k, 0.5 * res * res, k * a - 0.5 * k * k)))
    if loss == "cauchy":
        c = _CAUCHY_C
        return float(0.5 * c * c * np.sum(np.log1p((a / c) ** 2)))
    raise InputError(f"unknown loss {loss!r}; use one of {', '.join(LOSSES)}")


def _irls_weights(res: np.ndarray, loss: str) -> np.ndarray:
    if loss == "linear":
        return np.ones_like(res)
    a = np.abs(res)
    if loss == "huber":
        return np.where(a <= _HUBER_K, 1.0, _HUBER_K / np.maximum(a, 1e-300))
    return 1.0 / (1.0 + (a / _CAUCHY_C) ** 2)


def levenberg_marquardt(
    fun_jac: Callable[[np.ndarray, bool], tuple[np.ndarray, csr_matrix | None]],
    x0: np.ndarray,
    loss: str = "linear",
    max_iter: int = 100,
    tol: float = 1e-10,
) -> tuple[np.ndarray, float, int]:
    """Minimise sum rho(r(x)); ``fun_jac(x, want_jac)`` returns residuals (M,) and Jacobian (M, n).

    Returns (x, final cost, iterations). Stops when the step or the relative cost decrease is
    below ``tol``, the gradient is (numerically) zero, or the fit is exact to rounding.
    """
    robust_cost(np.zeros(1), loss)  # validates the name
    x = np.asarray(x0, dtype=float).copy()
    res, _ = fun_jac(x, False)
    cost = robust_cost(res, loss)
    lam = 1e-6
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (returned: the iteration count)
        if cost <= 1e-20 * max(res.size, 1):
            break  # exact to rounding (noise-free data from the closed form)
        res, jac = fun_jac(x, True)
        w = _irls_weights(res, loss)
        jw = jac.copy()
        jw.data *= np.repeat(w, np.diff(jac.indptr))
        a_mat = (jac.T @ jw).toarray()
        g = jw.T @ res
        if not np.all(np.isfinite(g)) or np.max(np.abs(g), initial=0.0) < 1e-15:
            break
        d = np.diag(a_mat).copy()
        d[d <= 0] = 1.0
        improved = False
        while lam < 1e12:
            try:
                c = scipy.linalg.cho_factor(a_mat + np.diag(lam * d), check_finite=False)
                dx = -scipy.linalg.cho_solve(c, g, check_finite=False)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            x_new = x + dx
            res_new, _ = fun_jac(x_new, False)
            cost_new = robust_cost(res_new, loss)
            if np.isfinite(cost_new) and cost_new <= cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        small_step = np.linalg.norm(dx) <= tol * (1.0 + np.linalg.norm(x))
        small_gain = cost - cost_new <= tol * max(cost, 1e-300)
        x, cost = x_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        res = res_new
        if small_step or small_gain:
            break
    return x, cost, it
