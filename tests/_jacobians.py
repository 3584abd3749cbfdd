"""Numerical derivatives for the factor tests: gtsam's right perturbation of a Pose2, central differences."""

from __future__ import annotations

import gtsam
import numpy as np


def _right(x: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Pose (3,) ``x`` perturbed on the right by the tangent vector ``d`` (3,): x * Exp(d)."""
    p = gtsam.Pose2(*x).compose(gtsam.Pose2.Expmap(d))
    return np.array([p.x(), p.y(), p.theta()])


def _numerical(f, x: np.ndarray, manifold: bool, eps: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of ``f`` at ``x``: on the Pose2 manifold (right perturbation)
    when ``manifold``, else in the vector space."""
    cols = []
    for i in range(len(x)):
        d = np.zeros(len(x))
        d[i] = eps
        xp, xm = (_right(x, d), _right(x, -d)) if manifold else (x + d, x - d)
        cols.append((f(xp) - f(xm)) / (2 * eps))
    return np.column_stack(cols)
