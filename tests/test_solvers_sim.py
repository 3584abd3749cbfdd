"""The estimators on the simulator's runs: exact recovery without noise, the paper's noise on a flock."""

from __future__ import annotations

import pytest

sim = pytest.importorskip("swarm_fg.sim")

from swarm_fg.core.run import RunLog  # noqa: E402
from swarm_fg.metrics import evaluate  # noqa: E402
from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live  # noqa: E402


def _run(scenario: str, robots: int, duration_s: float, seed: int, noise: bool) -> RunLog:
    res = sim.simulate(sim.SimSettings(scenario, robots, duration_s, seed=seed, noise=noise))
    ev = res.events
    return RunLog.from_events(res.config, ev)


@pytest.mark.parametrize("scenario", ["flock", "rotating"])
def test_noise_free_simulated_run_is_recovered_exactly(scenario):
    run = _run(scenario, 4, 12.0, seed=2, noise=False)
    for est in (estimate_batch(run), estimate_live(run)):
        assert len(est.trajectories) == 4
        m = evaluate(est, run.ground_truth)
        # exact to float rounding: seeds 1-3 of both scenarios, batch and live, 1e-16 to 3e-15 m
        # and 8e-15 to 2.5e-14 rad; 1e-9 leaves room for other machines' rounding (LM and iSAM2
        # stop at a relative tolerance) while any modelling error shows as millimetres
        assert m.max_position_error_m < 1e-9
        assert m.heading.max < 1e-9


def test_flock_with_the_papers_noise_meets_the_accuracy_targets():
    """Issue 3: flock, 5 robots, 120 s, seed 1 (the worst of seeds 1-3), the paper's sigmas to
    start from (batch re-solves with sigmas fitted to its own residuals, live re-fits them as soon
    as it has 150 residuals, then every 30 s): errors and NEES within 1.5x of the measured values (issue 3's targets: 0.03 / 0.05 m)."""
    run = _run("flock", 5, 120.0, seed=1, noise=True)
    s = EstimatorSettings()
    batch = evaluate(estimate_batch(run, s), run.ground_truth)
    live = evaluate(estimate_live(run, s), run.ground_truth)
    # seeds 1-3 (mean error m, NEES): batch 0.0071/2.60, 0.0065/1.02, 0.0031/0.64; live
    # 0.0087/2.05, 0.0061/0.35, 0.0043/0.22 (the paper's sigmas throughout: batch 0.0207/5.41,
    # 0.0104/1.01, 0.0081/0.99; live 0.0194/3.50, 0.0102/0.68, 0.0084/0.75)
    assert batch.mean_position_error_m < 1.5 * 0.0071
    assert live.mean_position_error_m < 1.5 * 0.0087
    assert 2.60 / 1.5 < batch.nees_mean < 2.60 * 1.5
    assert 2.05 / 1.5 < live.nees_mean < 2.05 * 1.5
