"""The estimator core's claims, measured side by side on the same simulated runs.

Each seed is one simulated flock (5 robots, 60 s, the hardware's noise: blind-spot outliers,
wheel slip, sweeps with per-detection sample times). On every run the factor graph (live iSAM2
and batch LM) is run with the noise calibration the demo derives from its noise test, three
ways: as shipped (per-detection timing, Cauchy kernel), with every detection snapped to its scan's
arrival time, and without a robust kernel; the paper's UKF runs with the paper's settings.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("swarm_fg.sim")

from swarm_fg.app.compare import compare_run  # noqa: E402
from swarm_fg.core.run import RunLog  # noqa: E402
from swarm_fg.metrics import evaluate  # noqa: E402
from swarm_fg.sim import SimSettings, simulate  # noqa: E402
from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live  # noqa: E402

SEEDS = (1, 2, 3)

#: the noise calibration ``swarm-fg demo`` measures on its separate noise-test run (README), kept
#: throughout (not re-fitted to the run's residuals: tests/test_sigma_learning.py measures that)
CALIBRATED = EstimatorSettings(initializer="direct", use_landmarks=False, sigma_range_m=0.066, robust="cauchy", huber_k=2.385,
                               sigma_bearing_rad=0.0205, live_covariance=True, learn_sigmas=False,
                               learn_sigmas_every_s=0.0)
VARIANTS = {
    "shipped": CALIBRATED,
    "snap": replace(CALIBRATED, timing="snap"),
    "no_kernel": replace(CALIBRATED, robust="none"),
}


def _run(seed: int) -> RunLog:
    res = simulate(SimSettings("flock", 5, 60.0, seed=seed))
    ev = res.events
    return RunLog.from_events(res.config, ev)


@pytest.fixture(scope="module")
def measured() -> dict[int, dict[str, tuple[float, float]]]:
    """Per seed: method -> (mean aligned position error m, NEES); methods "ukf" and
    "<batch|live>_<variant>"."""
    out: dict[int, dict[str, tuple[float, float]]] = {}
    for seed in SEEDS:
        run = _run(seed)
        row = {}
        ukf = compare_run(run, ("ukf",)).results["ukf"]
        assert ukf.status == "ok", ukf.message
        row["ukf"] = (ukf.metrics.mean_position_error_m, ukf.metrics.nees_mean)
        for name, s in VARIANTS.items():
            for solver, fn in (("batch", estimate_batch), ("live", estimate_live)):
                m = evaluate(fn(run, s), run.ground_truth)
                row[f"{solver}_{name}"] = (m.mean_position_error_m, m.nees_mean)
        out[seed] = row
    return out


def _err(measured, seed, key):
    return measured[seed][key][0]


def test_the_smoother_beats_the_ukf(measured):
    """Live iSAM2 and batch LM each have less than 0.33x the UKF's mean error on every seed
    (seeds 1-3, 5 robots, 60 s: live/ukf 0.19, 0.19, 0.15; batch/ukf 0.22, 0.15, 0.13)."""
    for seed in SEEDS:
        ukf = _err(measured, seed, "ukf")
        for solver in ("live", "batch"):
            assert _err(measured, seed, f"{solver}_shipped") < 0.33 * ukf, (seed, solver, measured[seed])


def test_per_detection_timing_beats_snapping_to_the_scan_arrival(measured):
    """Each detection at its own sample time within the ~1 s sweep is more accurate than the
    whole scan at its arrival time, on every seed and by about a third on average, and only it
    keeps the covariances consistent (snapping's NEES is 3-60x higher with the calibrated 0.02 rad
    bearing sigma). Seeds 1-3: batch per-detection / snap 0.0115/0.0138, 0.0054/0.0093,
    0.0027/0.0087 m; live 0.0096/0.0132, 0.0068/0.0101, 0.0032/0.0092 m; ratio of the means 0.62
    batch, 0.60 live."""
    for solver in ("batch", "live"):
        own = [_err(measured, s, f"{solver}_shipped") for s in SEEDS]
        snap = [_err(measured, s, f"{solver}_snap") for s in SEEDS]
        assert all(a < b for a, b in zip(own, snap)), (solver, own, snap)
        assert np.mean(own) < 0.8 * np.mean(snap), (solver, own, snap)
    nees_own = np.mean([measured[s]["batch_shipped"][1] for s in SEEDS])
    nees_snap = np.mean([measured[s]["batch_snap"][1] for s in SEEDS])
    assert nees_snap > 3.0 * nees_own  # measured: 23.7 vs 1.91


def test_the_kernel_beats_no_kernel_with_blind_spot_outliers(measured):
    """The hardware's standoff blind spots read ranges 1.5-3x too long; the default (Cauchy)
    kernel on range/bearing keeps them from pulling the estimate: less than 0.6x the error
    without a kernel on every seed (seeds 1-3: batch 0.42, 0.25, 0.14; live 0.30, 0.35, 0.17)."""
    for seed in SEEDS:
        for solver in ("batch", "live"):
            robust, plain = _err(measured, seed, f"{solver}_shipped"), _err(measured, seed, f"{solver}_no_kernel")
            assert robust < 0.6 * plain, (seed, solver, robust, plain)


#: measured per seed (5 robots, 60 s, calibrated settings): mean aligned error m, NEES (dim 2)
MEASURED = {
    1: {"batch": (0.0115, 4.10), "live": (0.0096, 1.74), "ukf": (0.0518, 18.95)},
    2: {"batch": (0.0054, 0.91), "live": (0.0068, 0.72), "ukf": (0.0350, 9.98)},
    3: {"batch": (0.0027, 0.72), "live": (0.0032, 0.58), "ukf": (0.0211, 1.99)},
}


@pytest.mark.parametrize("seed", SEEDS)
def test_accuracy_and_consistency_sit_at_what_was_measured(measured, seed):
    """Errors at most 1.5x and NEES within 1.5x either way of the values measured on each seed
    (``MEASURED``; a fixed seed is deterministic up to float rounding, so 1.5x is headroom for
    solver paths on other machines, not for noise)."""
    for method, (err, nees) in MEASURED[seed].items():
        key = method if method == "ukf" else f"{method}_shipped"
        got_err, got_nees = measured[seed][key]
        assert got_err < 1.5 * err, (seed, method, got_err)
        assert nees / 1.5 < got_nees < 1.5 * nees, (seed, method, got_nees)
