"""Marginal covariances of a few variables of a small (fixed-lag) window, by partial elimination.

iSAM2's ``jointMarginalCovariance`` answers from its Bayes tree. In a fixed-lag window the
tree's ordering is the smoother's (marginalisable keys first, the rest by COLAMD), so the
newest keyframes are spread over it and their joint costs a walk of most of the tree. Here the
window's factors are linearised at the smoother's linearisation point (where its own marginals
are taken), every *other* variable is eliminated, and the dense information left on the
requested variables is inverted. Same values to rounding, and cheaper for the newest
keyframes of a swarm (measurements: ``docs/design-notes.md``, "Estimator settings"; end to end:
``benchmarks/results/realtime.md``, fixed lag with live covariances).
"""

from __future__ import annotations

import gtsam
import numpy as np
import scipy.linalg

from ..core.blas import single_thread_blas

__all__ = ["window_marginals"]


def window_marginals(
    factors: gtsam.NonlinearFactorGraph, linearization_point: gtsam.Values, keys: list[int]
) -> list[np.ndarray]:
    """Marginal covariances of ``keys`` given all of ``factors``.

    ``factors``: the window's nonlinear factors (empty slots allowed); ``linearization_point``:
    a value for every variable they touch; ``keys``: distinct keys of that set. Returns one
    (d, d) covariance per key, in gtsam's tangent space at the linearisation point (d = the
    variable's dimension: 3 for a Pose2, 2 for a Point2). Raises ``RuntimeError`` when the
    information on ``keys`` is not positive definite (an unconstrained variable).
    """
    if not keys:
        return []
    wanted = set(keys)
    if len(wanted) != len(keys):
        raise ValueError("window_marginals: keys must be distinct")
    linear = factors.linearize(linearization_point)
    others = [k for k in linearization_point.keys() if k not in wanted]
    if others:
        _, remaining = linear.eliminatePartialMultifrontal(others)
    else:
        remaining = linear
    ordering = gtsam.Ordering()
    for k in keys:
        ordering.push_back(k)
    information = remaining.augmentedHessian(ordering)[:-1, :-1]
    zero = linearization_point.zeroVectors()
    dims = [zero.dim(k) for k in keys]
    if sum(dims) != information.shape[0]:
        raise RuntimeError("window_marginals: the remaining information does not cover every key")
    # Cholesky and the inverse from it (LAPACK potrf/potri): a third of a general inverse's
    # work; on one BLAS thread (threads cost more CPU than they save at this size)
    with single_thread_blas():
        chol, info = scipy.linalg.lapack.dpotrf(information, lower=0, clean=0)
        if info != 0:
            raise RuntimeError(f"window_marginals: information not positive definite (potrf info {info})")
        upper, info = scipy.linalg.lapack.dpotri(chol, lower=0)
        if info != 0:
            raise RuntimeError(f"window_marginals: information singular (potri info {info})")
    covariance = np.triu(upper)  # potri fills the upper triangle only
    covariance += np.triu(covariance, 1).T
    out, start = [], 0
    for d in dims:
        out.append(covariance[start : start + d, start : start + d].copy())
        start += d
    return out
