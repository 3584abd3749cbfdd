"""The estimators on the simulator's runs: exact recovery without noise, the paper's noise on a flock."""

from __future__ import annotations

import pytest

sim = pytest.importorskip("swarm_fg.sim")

from swarm_fg.events import GroundTruth, Odometry, Scan  # noqa: E402
from swarm_fg.io.log import RunLog  # noqa: E402
from swarm_fg.metrics import evaluate  # noqa: E402
from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live  # noqa: E402


def _run(scenario: str, robots: int, duration_s: float, seed: int, noise: bool) -> RunLog:
    res = sim.simulate(sim.SimSettings(scenario, robots, duration_s, seed=seed, noise=noise))
    ev = res.events
    return RunLog(config=res.config, odometry=[e for e in ev if isinstance(e, Odometry)],
                  scans=[e for e in ev if isinstance(e, Scan)], ground_truth=[e for e in ev if isinstance(e, GroundTruth)])


@pytest.mark.parametrize("scenario", ["flock", "rotating"])
def test_noise_free_simulated_run_is_recovered_to_a_millimetre(scenario):
    run = _run(scenario, 4, 12.0, seed=2, noise=False)
    for est in (estimate_batch(run), estimate_live(run)):
        assert len(est.trajectories) == 4
        m = evaluate(est, run.ground_truth)
        assert m.max_position_error_m < 1e-3
        assert m.heading.max < 1e-3


def test_flock_with_the_papers_noise_meets_the_accuracy_targets():
    """Issue 3: flock, 5 robots, 120 s, seed 1: batch mean aligned error < 3 cm, live < 5 cm."""
    run = _run("flock", 5, 120.0, seed=1, noise=True)
    s = EstimatorSettings()
    batch = evaluate(estimate_batch(run, s), run.ground_truth)
    live = evaluate(estimate_live(run, s), run.ground_truth)
    assert batch.mean_position_error_m < 0.03
    assert live.mean_position_error_m < 0.05
