"""The paper's direct estimation, as the original code ran it: SLSQP from the all-zero start.

Objective (paper eq. 1; ``Controller/nodesensordisplay.py`` and ``MathTesting/CalcPos.py``,
reference §2.6 and §3.1), over p = (x_n, y_n, theta_n) for all N robots::

    J(p) = sum_n sum_{m in M_n} || R(theta_n)^T (p_m - p_n) - d'_nm ||^2

``d'_nm = range * (cos, sin)(bearing)``: robot m as robot n saw it, in n's frame. The original
writes ``R(theta_n)(p_m - p_n)`` against clockwise bearings in a y-down image frame with
``theta = -heading``; mirroring y turns that into exactly the expression above in our frame
(x forward, y left, CCW), so the objective values and the SLSQP iterates from zero are the
same up to the mirror. Faithful details: the original units (px = 5 px/cm, so J is in px^2 and
SLSQP's default ``ftol = 1e-6`` acts on px^2), one entry per ordered pair (the last observation
of a pair wins), x0 = 0 for all 3N values, no gauge constraint, no bounds, numerical gradients
and default tolerances (``scipy.optimize.minimize(method="SLSQP")``), the cost computed on the
dense N x N matrix of pairs with a mask, as NumPy matrix operations. The only change: self
entries are dropped (they add a constant to J, so this does not change the minimiser).

The result is moved to the gauge (first robot at (0, 0, 0)). The method checks nothing but
the paper's count ``2 sum |M_n| >= 3N - 3``: when that fails the status is
"under_determined" (robots without any observation listed), otherwise "ok" when SLSQP reports
success and "failed" when it does not. A wrong local minimum is reported "ok" — that is the
point of the comparison.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from scipy.optimize import minimize

from ..core.blas import single_thread_blas
from .rigidity import paper_count_ok
from .se2 import compose, inverse
from .types import DirectResult, RelObservation, observation_arrays

__all__ = ["paper_estimate", "paper_objective", "PX_PER_M"]

#: The original controller's unit: px = 5 x cm.
PX_PER_M = 500.0


def paper_objective(p_flat: np.ndarray, d_prime: np.ndarray, mask: np.ndarray) -> float:
    """J(p) in the units of ``d_prime``: ``p_flat`` (3N,) = (x, y, theta) per robot.

    ``d_prime`` is (N, N, 2) with ``d_prime[n, m]`` = robot m in robot n's frame; ``mask``
    (N, N) bool marks the observed pairs.
    """
    p = p_flat.reshape(-1, 3)
    diff = p[None, :, :2] - p[:, None, :2]  # [n, m] = p_m - p_n
    c = np.cos(p[:, 2])[:, None]
    s = np.sin(p[:, 2])[:, None]
    dx = c * diff[..., 0] + s * diff[..., 1] - d_prime[..., 0]
    dy = -s * diff[..., 0] + c * diff[..., 1] - d_prime[..., 1]
    return float(np.sum((dx * dx + dy * dy) * mask))


def paper_estimate(robot_ids: Sequence[int], observations: Sequence[RelObservation]) -> DirectResult:
    """The paper's SLSQP direct estimate; see the module docstring. Poses in m / rad."""
    t0 = time.perf_counter()
    obs = observation_arrays(robot_ids, observations)
    ids = obs.ids
    n = len(ids)
    d_prime = np.zeros((n, n, 2))
    mask = np.zeros((n, n), bool)
    z = obs.local_xy * PX_PER_M
    for k in range(len(obs)):  # in order: the last observation of a pair wins, as in the original
        d_prime[obs.observer[k], obs.target[k]] = z[k]
        mask[obs.observer[k], obs.target[k]] = True
    with single_thread_blas():  # the 2018 Fortran SLSQP did its own linear algebra, unthreaded
        sol = minimize(paper_objective, np.zeros(3 * n), args=(d_prime, mask), method="SLSQP")
    p = sol.x.reshape(n, 3).copy()
    p[:, :2] /= PX_PER_M
    world = compose(inverse(p[0]), p)
    pairs = int(mask.sum())
    if not paper_count_ok(n, pairs):
        seen = np.zeros(n, bool)
        seen[obs.observer] = True
        seen[obs.target] = True
        status = "under_determined"
        free = tuple(ids[i] for i in range(n) if not seen[i])
        msg = f"the paper's count fails: 2*sum|M_n| = {2 * pairs} < 3N-3 = {3 * n - 3}"
    else:
        status = "ok" if sol.success else "failed"
        free = ()
        msg = f"SLSQP: {sol.message} after {sol.nit} iterations, J = {sol.fun:.3g} px^2"
    rms = float(np.sqrt(sol.fun / max(pairs, 1))) / PX_PER_M
    return DirectResult(
        status=status,
        poses={ids[i]: world[i].copy() for i in range(n)},
        unconstrained=free,
        residual_rms=rms,
        runtime_s=time.perf_counter() - t0,
        message=msg,
        gauge_robot=ids[0],
        method="paper",
        n_observations=len(obs),
        n_self_detections=obs.n_self,
    )
