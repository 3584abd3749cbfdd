"""``swarm-fg demo``: simulate a 5-robot flock, run every estimator, compare them against truth.

End to end in about a minute: the simulator (the paper's noise: IR range noise, standoff
blind-spot outliers, 2-degree bearings, wheel slip) writes DIR/run.mcap; the paper's UKF, the
live iSAM2 smoother, the batch smoother and per-round direct estimation run on it with the same
initialisation; DIR/report/ gets summary.json, report.md and the figures. Prints the table.
"""

from __future__ import annotations

import argparse

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="simulate a 5-robot flock and compare all estimators (start here)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="swarm_fg_demo", metavar="DIR", help="output folder (default: ./swarm_fg_demo)")
    p.add_argument("--scenario", default="flock", help="simulated scenario (default: flock)")
    p.add_argument("--robots", type=int, default=5, help="number of robots (default: 5)")
    p.add_argument("--duration", type=float, default=120.0, help="simulated time, s (default: 120)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default: 1)")
    p.add_argument("--methods", default="ukf,isam2,batch,direct", help="methods to compare (default: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from pathlib import Path

    from ..compare import compare_run, parse_methods
    from ..errors import InputError
    from ..io.log import read_log, write_log
    from ..sim import SimSettings, simulate
    from ..viz.report import FIGURES, markdown_table, write_report

    methods = parse_methods(args.methods)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create {out}: {exc.strerror}") from None
    show = not args.no_progress and sys.stderr.isatty()
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if show:
            print(f"demo [{time.perf_counter() - t0:5.1f} s] {msg}", file=sys.stderr, flush=True)

    say(f"simulating {args.robots} robots, scenario {args.scenario}, {args.duration:g} s, seed {args.seed} ...")
    settings = SimSettings(args.scenario, args.robots, args.duration, seed=args.seed)
    sim = simulate(settings)
    log_path = out / "run.mcap"
    write_log(log_path, sim.config, sim.events)
    run_log = read_log(log_path)
    comparison = compare_run(run_log, methods, on_method=lambda name: say(f"running {name} ..."))
    report_dir = out / "report"
    paths = write_report(comparison, report_dir, title=f"Demo: {args.robots}-robot {args.scenario}, {args.duration:g} s, seed {args.seed}")
    print(f"swarm-fg demo: {args.robots} robots, scenario {args.scenario}, {args.duration:g} s simulated, seed {args.seed} "
          f"({time.perf_counter() - t0:.0f} s)")
    print()
    print(markdown_table(comparison.summary()))
    print()
    for r in comparison.results.values():
        if r.status != "ok":
            print(f"{r.name} {r.status}: {r.message}")
    print(f"run log:  {log_path}")
    print(f"report:   {paths['report']}")
    print(f"figures:  " + ", ".join(str(report_dir / f) for f in FIGURES))
    return 0
