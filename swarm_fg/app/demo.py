"""The demo job: a noise calibration on a simulated noise test, a simulated run, every estimator
compared on it against truth, and the report (``swarm-fg demo``).

1. noise calibration (:func:`calibrate_on_noise_test`): a separate simulated run of the paper's
   noise test (two robots 0.61 m apart, one rotating; another seed, never scored) is
   characterised like ``swarm-fg calibrate noise`` does, giving OUT/noise_calibration.toml;
2. the scored run: the simulator writes OUT/run.mcap;
3. the methods run on it (the factor graph with the calibration of step 1), and OUT/report/
   gets summary.json, report.md and the figures.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["DemoResult", "run_demo", "calibrate_on_noise_test", "CALIBRATION_SEED_OFFSET", "CALIBRATION_DURATION_S"]

#: the calibration run's seed is the demo's plus this (a different run, never scored)
CALIBRATION_SEED_OFFSET = 1000
#: length of the simulated noise test, s (the paper's characterisation ran several minutes)
CALIBRATION_DURATION_S = 300.0


def calibrate_on_noise_test(out, seed: int):
    """Simulate the paper's noise test (2 robots 0.61 m apart, one rotating) with ``seed``, write
    it to ``out/noise_calibration_run.mcap``, characterise it and write
    ``out/noise_calibration.toml``. Returns (calibration path, compare's default
    EstimatorSettings with the calibrated sigma_range_m, huber_k and sigma_bearing_rad)."""
    from ..calibration.files import noise_estimator_overrides, save_calibration
    from ..calibration.noise import calibrate_noise_run
    from ..core.atomic import readable_path
    from ..io.log import read_log, write_log
    from ..sim import SimSettings, simulate
    from ..solvers import EstimatorSettings

    out = Path(out)
    sim = simulate(SimSettings("noise_test", 2, CALIBRATION_DURATION_S, seed=seed))
    run_path = out / "noise_calibration_run.mcap"
    write_log(run_path, sim.config, sim.events)
    _, _, cal = calibrate_noise_run(read_log(readable_path(run_path)), source=str(run_path))
    path = save_calibration(out / "noise_calibration.toml", cal)
    settings = EstimatorSettings(initializer="direct").with_overrides(**noise_estimator_overrides(cal.noise))
    return path, settings


@dataclass
class DemoResult:
    """What :func:`run_demo` made."""

    comparison: Any  #: the :class:`~swarm_fg.app.compare.Comparison`
    log_path: Path  #: the scored run's log
    report_dir: Path  #: the report folder
    paths: dict[str, Path]  #: the report's files (:func:`swarm_fg.viz.report.write_report`)
    calibration_path: Path | None = None  #: the noise calibration (None without it)
    estimator_settings: Any = None  #: the factor graph's calibrated settings (None without calibration)


def run_demo(
    out: str | Path,
    scenario: str,
    robots: int,
    duration_s: float,
    seed: int,
    methods: Sequence[str],
    *,
    calibration: bool = True,
    say: Callable[[str], None] | None = None,
) -> DemoResult:
    """The demo in folder ``out`` (which must exist); ``say(message)`` hears what it is doing."""
    from ..core.atomic import readable_path
    from ..io.log import read_log, write_log
    from ..sim import SimSettings, simulate
    from ..viz.report import write_report
    from .compare import compare_run

    say = say or (lambda _msg: None)
    out = Path(out)
    est_settings = None
    cal_path = None
    if calibration:
        cal_seed = seed + CALIBRATION_SEED_OFFSET
        say(f"noise calibration: simulating the paper's noise test ({CALIBRATION_DURATION_S:g} s, seed {cal_seed}) ...")
        cal_path, est_settings = calibrate_on_noise_test(out, cal_seed)
    say(f"simulating {robots} robots, scenario {scenario}, {duration_s:g} s, seed {seed} ...")
    sim = simulate(SimSettings(scenario, robots, duration_s, seed=seed))
    log_path = out / "run.mcap"
    write_log(log_path, sim.config, sim.events)
    run_log = read_log(readable_path(log_path))  # renamed onto log_path with the report at the end
    comparison = compare_run(
        run_log, methods, estimator_settings=est_settings, on_method=lambda name: say(f"running {name} ...")
    )
    report_dir = out / "report"
    paths = write_report(
        comparison, report_dir, title=f"Demo: {robots}-robot {scenario}, {duration_s:g} s, seed {seed}"
    )
    return DemoResult(comparison, log_path, report_dir, paths, cal_path, est_settings)
