"""Consistency figures: absolute NEES and NIS have known answers, and reach the summary and /status."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from swarm_fg.core.estimate import RobotTrajectory, SwarmEstimate
from swarm_fg.core.events import GroundTruth
from swarm_fg.graph.residuals import NisStats, RunningNis, nis_of, whitened_residual
from swarm_fg.metrics import evaluate


def _still_truth(n: int, t: np.ndarray) -> dict[int, np.ndarray]:
    return {r: np.tile([float(r), 0.5 * r, 0.1 * r], (len(t), 1)) for r in range(1, n + 1)}


def test_absolute_nees_of_known_error_and_covariance():
    # every robot off by a known vector in the anchors' frame, with a known (correlated) covariance:
    # the absolute NEES is e^T S^-1 e for each, and the summary names it nees_absolute_mean
    t = np.arange(0.0, 4.01, 0.5)
    truth = _still_truth(3, t)
    S = np.array([[0.02, 0.006], [0.006, 0.01]])
    cov = np.zeros((3, 3))
    cov[:2, :2], cov[2, 2] = S, 0.05
    off = {1: np.array([0.1, 0.0]), 2: np.array([0.0, -0.05]), 3: np.array([0.03, 0.08])}
    trajs = {}
    for r, p in truth.items():
        q = p.copy()
        q[:, :2] += off[r]
        trajs[r] = RobotTrajectory(r, t.copy(), q, np.repeat(cov[None], len(t), axis=0))
    gt = [GroundTruth(float(tk), r, *map(float, p[k])) for r, p in truth.items() for k, tk in enumerate(t)]
    m = evaluate(SwarmEstimate("m", trajs), gt, dt_s=1.0, absolute=True)
    expected = np.mean([float(e @ np.linalg.solve(S, e)) for e in off.values()])
    assert m.nees_absolute_mean == pytest.approx(expected, rel=1e-9)
    s = m.summary()
    assert s["nees_absolute_mean"] == pytest.approx(expected, rel=1e-9)
    assert s["absolute_nees_mean"] == s["nees_absolute_mean"]  # the older name stays an alias
    rel = evaluate(SwarmEstimate("m", trajs), gt, dt_s=1.0)  # relative mode: no absolute figure
    assert math.isnan(rel.nees_absolute_mean) and "nees_absolute_mean" not in rel.summary()


def _bearing_range(sigma_b: float, sigma_r: float, measured_b: float, measured_r: float, robust: bool):
    base = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_b, sigma_r]))
    model = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), base) if robust else base
    return gtsam.BearingRangeFactor2D(1, 2, gtsam.Rot2(measured_b), measured_r, model)


def test_nis_of_known_residuals_ignores_the_kernel_and_gates_outliers():
    v = gtsam.Values()
    v.insert(1, gtsam.Pose2(0.0, 0.0, 0.0))
    v.insert(2, np.array([3.0, 0.0]))  # true bearing 0, range 3
    # residuals (bearing, range) = (-0.02, 0.1) against sigmas (0.01, 0.1): whitened (-2, 1), 5 over 2 dof
    f = _bearing_range(0.01, 0.1, 0.02, 2.9, robust=True)
    assert whitened_residual(f, v) == pytest.approx([-2.0, 1.0], abs=1e-9)  # unweighted by the Huber kernel
    g = _bearing_range(0.01, 0.1, 0.0, 3.05, robust=False)  # whitened (0, -0.5): 0.25
    outlier = _bearing_range(0.01, 0.1, 0.0, 2.0, robust=True)  # whitened (0, 10): beyond the gate
    st = nis_of([f, g, outlier], v)
    assert st.factors == 3 and st.inliers == 2 and st.inlier_fraction == pytest.approx(2 / 3)
    assert st.nis_mean == pytest.approx((5.0 + 0.25) / 4, rel=1e-9)
    assert st.nis_all_mean == pytest.approx((5.0 + 0.25 + 100.0) / 6, rel=1e-9)
    s = st.summary()
    assert s["nis_mean"] == pytest.approx(st.nis_mean) and s["nis_factors"] == 3
    assert NisStats().summary()["nis_mean"] is None


def test_nis_of_consistent_residuals_is_near_the_truncated_chi_square_mean():
    rng = np.random.default_rng(3)
    st = NisStats()
    for w in rng.standard_normal((20000, 2)):
        st.add(w)
    # chi-square(2) truncated at its 99 % quantile: mean 1.907, 0.954 per dof; 20000 samples: +-0.01
    assert st.nis_mean == pytest.approx(0.954, abs=0.02)
    assert st.inlier_fraction == pytest.approx(0.99, abs=0.004)
    run = RunningNis(window_s=10.0)
    a, b = NisStats(), NisStats()
    a.add(np.array([2.0]))
    b.add(np.array([1.0]))
    run.add(0.0, a)
    run.add(20.0, b)  # the first is out of the 10 s window, not out of the run
    assert run.recent().nis_mean == pytest.approx(1.0) and run.total.nis_mean == pytest.approx(2.5)


class _Keep:
    def __init__(self) -> None:
        self.updates: list = []

    def on_update(self, update) -> None:
        self.updates.append(update)

    def close(self) -> None:
        pass


def _flock(seed: int, duration_s: float):
    from swarm_fg.core.run import RunLog
    from swarm_fg.sim import SimSettings, simulate

    sim = simulate(SimSettings("flock", 5, duration_s, seed=seed))
    return RunLog.from_events(sim.config, sim.events)


def test_live_status_carries_nis_and_compare_reports_every_consistency_figure():
    from swarm_fg.app.compare import compare_run
    from swarm_fg.solvers import EstimatorSettings
    from swarm_fg.solvers.tracker import estimate_live

    run = _flock(1, 30.0)
    sink = _Keep()
    est = estimate_live(run, EstimatorSettings(initializer="direct"), sinks=[sink])
    with_nis = [u.status for u in sink.updates if "nis_recent" in u.status]
    assert len(with_nis) > 0.8 * len(sink.updates)
    for st in with_nis:  # scalars only (status_message forwards scalar keys), finite, positive
        for k in ("nis_recent", "nis_run", "nis_inlier_fraction_recent"):
            assert isinstance(st[k], float) and 0.0 < st[k] < 50.0, (k, st[k])
    # the run's figure is the live summary's; the paper's sigmas (0.15 m, 0.15 rad; ~2x the simulated
    # noise) until the first online fit (~4 s in), the learned ones after it, which lean large: NIS
    # measured 0.55 on this seed (seeds 2, 3: 0.43, 0.45)
    assert est.info["consistency"]["nis_mean"] == pytest.approx(sink.updates[-1].status["nis_run"], rel=1e-12)
    assert 0.55 / 1.5 < est.info["consistency"]["nis_mean"] < 0.55 * 1.5
    s = compare_run(run, ("isam2", "batch")).summary()["methods"]
    for m in ("isam2", "batch"):
        for k in ("nees_mean", "nees_gauge_mean", "nees_aligned_mean", "nees_alignment_corrected", "nis_mean",
                  "nis_inlier_fraction"):
            assert s[m][k] is not None and math.isfinite(s[m][k]), (m, k)
    # measured on this run (seed 1, 30 s, the paper's sigmas, the default Cauchy 2.385 kernel; batch
    # re-solved with the sigmas fitted to its own residuals, the live tracker re-fitting them as it
    # goes): gauge NEES isam2 0.69, batch 0.89; NIS 0.55 / 0.71 (seeds 2, 3: NEES isam2 0.33, 0.21,
    # batch 0.72, 1.09; NIS isam2 0.43, 0.45, batch 0.68, 0.67); within 1.5x either way
    for m, nees, nis in (("isam2", 0.69, 0.55), ("batch", 0.89, 0.71)):
        assert nees / 1.5 < s[m]["nees_gauge_mean"] < nees * 1.5, (m, s[m]["nees_gauge_mean"])
        assert nis / 1.5 < s[m]["nis_mean"] < nis * 1.5, (m, s[m]["nis_mean"])


def test_covariance_factor_scales_reported_covariances_only():
    # noise.covariance_scale multiplies every reported covariance (live and batch) by itself and
    # leaves the estimate alone; covariance_scale_landmarks is for anchored runs and unused here
    from swarm_fg.solvers import EstimatorSettings, estimate_batch
    from swarm_fg.solvers.tracker import estimate_live

    run = _flock(2, 15.0)
    base = EstimatorSettings(initializer="direct")
    scaled = base.with_overrides(covariance_scale=4.0, covariance_scale_landmarks=100.0)
    for est in (estimate_live, estimate_batch):
        a, b = est(run, base), est(run, scaled)
        assert set(a.trajectories) == set(b.trajectories) and a.trajectories
        for rid, ta in a.trajectories.items():
            tb = b.trajectories[rid]
            assert tb.poses == pytest.approx(ta.poses, abs=1e-9)
            assert tb.cov == pytest.approx(4.0 * ta.cov, rel=1e-6, abs=1e-12)
