"""The angle-aware UKF equals a Kalman filter on a linear model (same update code path)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from swarm_fg.baseline.angle_ukf import AngleAwareUKF, FilterFault, angle_residual, circular_weighted_mean, wrap_scalar
from swarm_fg.baseline.twist_history import TwistHistory, compose_fast
from swarm_fg.core.convert import wrap_angle
from swarm_fg.models.diffdrive import between, compose, integrate_twist

F = np.array([[1.0, 0.0, 0.1], [0.0, 1.0, -0.05], [0.0, 0.0, 1.0]])
B = np.array([[0.1, 0.0], [0.0, 0.1], [0.0, 0.02]])
Q = np.diag([1e-3, 2e-3, 5e-4])


def _fx(x: np.ndarray, dt: float, u: np.ndarray) -> np.ndarray:
    return F @ x + B @ u


# measurement rows: (x + theta), y, theta (an angle measurement)
H_ALL = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
R_ALL = np.array([0.05, 0.08, 0.01])


def _run_pair(alpha: float, steps: int = 40) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(7)
    x0, P0 = np.array([0.2, -0.1, 0.05]), np.diag([0.5, 0.4, 0.02])
    ukf = AngleAwareUKF(x0, P0, Q, _fx, np.array([False, False, True]), alpha=alpha, beta=2.0, kappa=0.0)
    kf = KalmanFilter(dim_x=3, dim_z=3)
    kf.x, kf.P, kf.F, kf.B, kf.Q = x0.copy(), P0.copy(), F, B, Q
    diffs_x, diffs_p = [], []
    for k in range(steps):
        u = rng.normal(0.0, 0.1, 2)
        ukf.predict(1.0, u=u)
        kf.predict(u=u)
        rows = [[0], [0, 1], [0, 1, 2], [1, 2]][k % 4]  # a different measurement length per call
        H, R = H_ALL[rows], np.diag(R_ALL[rows])
        z = H @ kf.x + rng.normal(0.0, 0.05, len(rows))
        mask = np.array([r == 2 for r in rows])
        ukf.update(z, R, lambda x, H=H: H @ x, mask)
        kf.update(z, R=R, H=H)
        diffs_x.append(np.abs(ukf.x - kf.x.ravel()))
        diffs_p.append(np.abs(ukf.P - kf.P))
    return diffs_x, diffs_p


def test_ukf_equals_kf_on_linear_model_with_wide_sigma_points():
    """On a linear model the unscented transform is exact: the UKF is the Kalman filter to rounding."""
    dx, dp = _run_pair(alpha=0.5)
    # rounding: measured 5e-16..1.4e-15 (x) and 5e-17..1.9e-16 (P) over rng seeds 7, 1-4; the bound leaves
    # room for other BLAS builds' summation orders
    assert max(d.max() for d in dx) < 1e-13
    assert max(d.max() for d in dp) < 1e-13


def test_ukf_equals_kf_with_the_papers_alpha():
    """alpha = 1e-5 (weights ~1e10): the Kalman filter up to the cancellation error of those weights."""
    dx, dp = _run_pair(alpha=1e-5)
    # measured 3.1e-6..7.1e-6 (x) and 4.7e-12..3.3e-11 (P) over rng seeds 7, 1-4
    assert max(d.max() for d in dx) < 1e-5
    assert max(d.max() for d in dp) < 5e-11


def test_angle_helpers_wrap_and_average_on_the_circle():
    assert wrap_scalar(3 * math.pi) == math.pi and wrap_scalar(-math.pi) == math.pi
    for a in np.linspace(-12, 12, 97):
        assert wrap_scalar(float(a)) == pytest.approx(wrap_angle(float(a)), abs=1e-12)
    d = angle_residual(np.array([1.0, math.pi - 0.1]), np.array([0.5, -math.pi + 0.1]), np.array([False, True]))
    assert d == pytest.approx([0.5, -0.2])
    sig = np.array([[0.0, math.pi - 0.1], [2.0, -math.pi + 0.1]])
    m = circular_weighted_mean(sig, np.array([0.5, 0.5]), np.array([False, True]))
    assert m[0] == pytest.approx(1.0) and abs(abs(m[1]) - math.pi) < 1e-12


def test_failed_update_leaves_state_and_raises_fault():
    f = AngleAwareUKF(np.zeros(3), np.eye(3), Q, _fx, np.array([False, False, True]))
    f.predict(1.0, u=np.zeros(2))
    x, P = f.x.copy(), f.P.copy()
    with pytest.raises(FilterFault):
        f.update(np.array([1.0]), np.array([[-1.0]]), lambda s: np.array([s[0]]), np.array([False]))  # S not invertible/PD
    assert np.array_equal(f.x, x) and np.array_equal(f.P, P)


def test_twist_history_matches_exact_piecewise_integration():
    h = TwistHistory()
    pieces = [(0.0, 0.1, 0.5), (0.4, 0.05, -1.0), (1.1, 0.0, 0.0), (1.5, 0.2, 0.3)]
    for t, v, w in pieces:
        h.add(t, v, w)
    pose = np.array([0.3, -0.2, 2.0])
    expect = pose.copy()
    t = 0.2
    for (ta, v, w), tb in zip(pieces, [p[0] for p in pieces[1:]] + [2.0]):
        lo, hi = max(ta, 0.2), min(tb, 1.8)
        if hi > lo:
            expect = integrate_twist(expect, v, w, hi - lo)
    got = compose(pose, h.delta(0.2, 1.8))
    assert got == pytest.approx(expect, abs=1e-12)
    back = h.delta(1.8, 0.2)
    assert compose(got, back) == pytest.approx(pose, abs=1e-12)
    assert h.delta(1.8, 0.2) == pytest.approx(between(h.delta(0.2, 1.8), np.zeros(3)), abs=1e-12)


def test_twist_history_before_first_odometry_stands_still():
    h = TwistHistory()
    h.add(5.0, 0.1, 0.0)
    assert h.delta(1.0, 5.0) == pytest.approx(np.zeros(3))
    assert h.delta(1.0, 6.0) == pytest.approx([0.1, 0.0, 0.0])


def test_compose_fast_equals_shared_compose():
    rng = np.random.default_rng(3)
    for _ in range(200):
        p = rng.uniform(-4, 4, 3)
        d = rng.uniform(-4, 4, 3)
        assert compose_fast(p, d) == pytest.approx(compose(p, d), abs=1e-12)


def test_vectorised_unscented_transform_equals_filterpys():
    from filterpy.kalman import MerweScaledSigmaPoints, unscented_transform

    from swarm_fg.baseline.angle_ukf import _angle_ut

    mask = np.array([False, True, False, True])
    pts = MerweScaledSigmaPoints(4, alpha=0.3, beta=2.0, kappa=0.0)
    rng = np.random.default_rng(11)
    x = np.array([0.4, math.pi - 0.05, -1.0, -math.pi + 0.02])  # angles near the wrap
    A = rng.normal(0, 0.2, (4, 4))
    sig = pts.sigma_points(x, A @ A.T + 0.01 * np.eye(4))
    noise = np.diag([0.1, 0.2, 0.3, 0.4])
    want_x, want_P = unscented_transform(sig, pts.Wm, pts.Wc, noise,
                                         lambda s, w: circular_weighted_mean(s, w, mask), lambda a, b: angle_residual(a, b, mask))
    got_x, got_P = _angle_ut(mask)(sig, pts.Wm, pts.Wc, noise)
    assert got_x == pytest.approx(want_x, abs=1e-12)
    assert got_P == pytest.approx(want_P, abs=1e-12)
