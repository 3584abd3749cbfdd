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
    """Issue 3: flock, 5 robots, 120 s, seed 1 (the worst of seeds 1-3), the paper's sigmas:
    batch mean aligned error under the 3 cm target and live within 1.5x of what it measures;
    NEES within 1.5x either way of the measured values."""
    run = _run("flock", 5, 120.0, seed=1, noise=True)
    s = EstimatorSettings()
    batch = evaluate(estimate_batch(run, s), run.ground_truth)
    live = evaluate(estimate_live(run, s), run.ground_truth)
    # seeds 1-3 (mean error m, NEES): batch 0.0219/5.94, 0.0119/1.34, 0.0093/1.25;
    # live 0.0207/3.85, 0.0116/0.90, 0.0094/0.94
    assert batch.mean_position_error_m < 0.03  # issue 3's target, 1.37x seed 1's 0.0219
    assert live.mean_position_error_m < 0.031  # 1.5x seed 1's 0.0207 (issue 3's target: 0.05)
    assert 5.94 / 1.5 < batch.nees_mean < 5.94 * 1.5
    assert 3.85 / 1.5 < live.nees_mean < 3.85 * 1.5
