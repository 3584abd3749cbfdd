"""``swarm-fg demo``: simulate a 5-robot flock, run every estimator, compare them against truth.

End to end in about a minute, the way a lab would work with real robots:

1. noise calibration: a separate simulated run of the paper's noise test (two robots 0.61 m
   apart, one rotating; another seed, never scored) goes through `swarm-fg calibrate noise`,
   which writes DIR/noise_calibration.toml (sigma of the good ranges, the robust kernel and
   its width, the bearing sigma);
2. the scored run: the simulator (the paper's noise: IR range noise, standoff blind-spot
   outliers, 2-degree bearings, wheel slip) writes DIR/run.mcap;
3. the paper's UKF (its own settings), the live iSAM2 smoother and the batch smoother (starting
   from the calibration of step 1, then fitting their sigmas to the run's own residuals) and
   per-round direct estimation run on it with the same initialisation; DIR/report/ gets
   summary.json, report.md and the figures. Prints the table.

``--no-calibration`` skips step 1: the factor graph then starts from the paper's sigmas (15 cm,
0.15 rad).
"""

from __future__ import annotations

import argparse

from . import _paths

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    from ..core.validate import MAX_DURATION_S, MAX_ROBOTS
    from . import _values as v

    p = sub.add_parser(
        "demo",
        help="simulate a 5-robot flock and compare all estimators (start here)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", default="swarm_fg_demo", metavar="DIR", help="output folder (default: ./swarm_fg_demo)")
    p.add_argument("--scenario", default="flock", help="simulated scenario (default: flock)")
    p.add_argument("--robots", type=v.positive_int(MAX_ROBOTS), default=5, help="number of robots (default: 5)")
    p.add_argument(
        "--duration", type=v.positive_float(MAX_DURATION_S), default=120.0, help="simulated time, s (default: 120)"
    )
    p.add_argument("--seed", type=v.seed, default=1, help="random seed (default: 1)")
    p.add_argument("--methods", default="ukf,isam2,batch,direct", help="methods to compare (default: all)")
    p.add_argument(
        "--no-calibration",
        action="store_true",
        help="skip the noise calibration run: the factor graph uses the paper's sigmas",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    _paths.add_force_argument(p)
    p.set_defaults(func=run)


def _check_demo_files(out, calibration: bool) -> None:
    """Refuse, before simulating, files of the demo folder ``out`` that the demo would replace
    and swarm_fg did not write (or that another swarm-fg process is writing)."""
    from ..viz.report import REPORT_KINDS, report_paths

    files = [("--out", out / "run.mcap", "mcap")]
    if calibration:
        files += [
            ("--out", out / "noise_calibration_run.mcap", "mcap"),
            ("--out", out / "noise_calibration.toml", "calibration"),
        ]
    files += [("--out", path, REPORT_KINDS[key]) for key, path in report_paths(out / "report").items()]
    _paths.check_kinds(files)


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from pathlib import Path

    from ..app.compare import parse_methods
    from ..app.demo import run_demo
    from ..core.errors import InputError
    from ..viz.report import FIGURES, markdown_table

    methods = parse_methods(args.methods)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create {out}: {exc.strerror}") from None
    _check_demo_files(out, calibration=not args.no_calibration)
    show = not args.no_progress and sys.stderr.isatty()
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if show:
            print(f"demo [{time.perf_counter() - t0:5.1f} s] {msg}", file=sys.stderr, flush=True)

    demo = run_demo(
        out, args.scenario, args.robots, args.duration, args.seed, methods, calibration=not args.no_calibration, say=say
    )
    comparison, report_dir = demo.comparison, demo.report_dir
    print(
        f"swarm-fg demo: {args.robots} robots, scenario {args.scenario}, {args.duration:g} s simulated, seed {args.seed} "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    print()
    print(markdown_table(comparison.summary()))
    print()
    for r in comparison.results.values():
        if r.status != "ok":
            print(f"{r.name} {r.status}: {r.message}")
    if demo.calibration_path is not None:
        o = demo.estimator_settings.noise
        print(
            f"noise calibration: {demo.calibration_path} (factor graph: sigma_range {o.sigma_range_m:.3f} m, huber_k "
            f"{o.huber_k:.2f}, sigma_bearing {o.sigma_bearing_rad:.4f} rad, where live and batch start before "
            "fitting their own to the run; the UKF keeps the paper's)"
        )
    print(f"run log:  {demo.log_path}")
    print(f"report:   {demo.paths['report']}")
    print("figures:  " + ", ".join(str(report_dir / f) for f in FIGURES))
    return 0
