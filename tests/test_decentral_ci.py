"""The covariance-intersection baseline (swarm_fg.decentral.ci): known answers and a small run."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _shared_runs import shared_run

from swarm_fg.core.events import GroundTruth
from swarm_fg.decentral.ci import TICK_S, CIRobot, ci_fuse, ci_omega, ci_update
from swarm_fg.decentral.runner import run_decentral
from swarm_fg.decentral.scoring import score_view, truth_lookup
from swarm_fg.protocol import peer
from swarm_fg.sim import SimSettings


def _random_cov(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T + 0.1 * np.eye(n)


def _psd(m, tol=1e-9):
    return float(np.linalg.eigvalsh(0.5 * (m + m.T)).min()) >= -tol


@pytest.mark.parametrize("rho", [-0.9, -0.5, 0.0, 0.5, 0.9, 0.99])
def test_ci_is_consistent_for_any_cross_correlation(rho):
    rng = np.random.default_rng(7)
    for _ in range(20):
        pa, pb = _random_cov(rng, 3), _random_cov(rng, 3)
        la, lb = np.linalg.cholesky(pa), np.linalg.cholesky(pb)
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        c = rho * la @ q @ lb.T  # a valid cross-covariance of the two errors
        joint = np.block([[pa, c], [c.T, pb]])
        assert _psd(joint)
        x, p, w = ci_fuse(np.zeros(3), pa, np.zeros(3), pb)
        # the CI estimate is ka xa + kb xb; its true error covariance for this correlation:
        pinv = np.linalg.inv(p)
        ka = p @ (w * np.linalg.inv(pa))
        kb = p @ ((1 - w) * np.linalg.inv(pb))
        assert np.allclose(ka + kb, np.eye(3), atol=1e-6)
        k = np.hstack([ka, kb])
        actual = k @ joint @ k.T
        assert _psd(p - actual, tol=1e-7), "CI claims less uncertainty than it has"
        # and it is never tighter than the best fusion that knows the correlation
        h = np.vstack([np.eye(3), np.eye(3)])
        exact = np.linalg.inv(h.T @ np.linalg.inv(joint) @ h)
        assert _psd(p - exact, tol=1e-7)
        assert np.all(np.isfinite(pinv))


def test_naive_fusion_of_correlated_estimates_would_be_overconfident():
    # the case the CI test above must catch: equal, 90 % correlated estimates
    pa = np.eye(2)
    joint = np.block([[pa, 0.9 * pa], [0.9 * pa, pa]])
    _, p, _ = ci_fuse(np.zeros(2), pa, np.zeros(2), pa)
    actual = 0.25 * np.hstack([pa, pa]) @ joint @ np.hstack([pa, pa]).T  # the average's error
    assert np.allclose(p, pa, atol=1e-6)  # CI of an estimate with itself: no gain
    assert not _psd(0.5 * pa - actual)  # the Kalman answer P/2 is below the truth 0.95 P


def test_omega_minimises_the_trace():
    # information diag(4, 1) and diag(1, 2): trace = 1/(1 + 3w) + 1/(2 - w), minimum at
    # w = (2 sqrt 3 - 1) / (3 + sqrt 3)
    w = ci_omega(np.diag([4.0, 1.0]), np.diag([1.0, 2.0]))
    assert w == pytest.approx((2 * math.sqrt(3) - 1) / (3 + math.sqrt(3)), abs=1e-3)
    assert ci_omega(np.diag([1.0, 1.0]), np.diag([0.25, 0.25])) == pytest.approx(1.0)  # keep the better one
    assert ci_omega(np.diag([1.0, 4.0]), np.diag([4.0, 1.0])) == pytest.approx(0.5, abs=1e-3)


def test_partial_observation_leaves_the_unobserved_direction_alone():
    p = np.diag([1.0, 1.0, 0.5])
    h = np.array([[1.0, 0.0, 0.0]])
    x, pf, w = ci_update(np.zeros(3), p, h, np.array([[0.01]]), np.array([0.3]))
    assert 0 < w < 1
    p00 = 1.0 / (w + (1 - w) * 100.0)
    assert pf[0, 0] == pytest.approx(p00, rel=1e-6) and pf[0, 0] < 1.0
    assert x[0] == pytest.approx(p00 * (1 - w) * 100.0 * 0.3, rel=1e-6)
    # the unobserved directions inflate by 1/w: CI pays for not knowing the correlation
    assert pf[1, 1] == pytest.approx(1.0 / w, rel=1e-6) and pf[2, 2] == pytest.approx(0.5 / w, rel=1e-6)


def test_a_robot_is_placed_by_a_neighbours_estimate_and_does_not_double_count():
    r = CIRobot(3)
    assert not r.placed
    rec = peer.GaussRecord(3, 0, 0, np.array([1.0, 2.0, 0.3]), np.diag([0.01, 0.01, 0.05]))
    msg = peer.pack(2, peer.CI_ESTIMATE, [rec])[0]
    assert r.on_payload(msg)
    assert r.placed and r.x[:2] == pytest.approx([1.0, 2.0], abs=0.02)
    p1 = r.p.copy()
    r.on_payload(msg)  # the same packet again: CI of an estimate with a copy of it adds nothing
    assert np.allclose(r.p, p1, rtol=1e-3)
    # an estimate of a third robot is adopted with its time from the key fields
    rec4 = peer.GaussRecord(4, 25, 25, np.array([0.5, 0.5, 0.0]), np.diag([0.04, 0.04, 0.1]))
    r.on_payload(peer.pack(2, peer.CI_ESTIMATE, [rec4])[0])
    assert r.view()[4][0] == pytest.approx(25 * TICK_S)


@pytest.fixture(scope="module")
def flock():
    return shared_run(SimSettings("flock", 4, 20.0, seed=1))


def test_small_ci_run_gives_bounded_errors_and_is_not_overconfident(flock):
    run = run_decentral(flock, seed=1, method="ci")
    at = truth_lookup([e for e in flock.events if isinstance(e, GroundTruth)])
    scores = [score_view(v.entries, at) for v in run.views if v.t >= 10.0]
    rms = [float(np.sqrt(np.mean(s.errors_m**2))) for s in scores if s is not None]
    assert len(rms) == 44 and all(len(v.entries) == 4 for v in run.views if v.t >= 10.0)
    # measured mean 0.062 / 0.034 / 0.029 m, max 0.070 / 0.052 / 0.063 m (seeds 1-3)
    assert np.mean(rms) < 0.093 and max(rms) < 0.105
    nees = np.concatenate([s.nees for s in scores if s is not None])
    assert np.nanmedian(nees) < 1.0  # measured 0.18 / 0.05 / 0.02: conservative, as CI should be
    assert run.info["method"] == "ci"
    assert max(run.bits_per_s.values()) < 300_000 / 4  # measured 1.9 kbit/s
