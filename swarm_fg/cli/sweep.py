"""``swarm-fg sweep --out DIR``: a grid of simulated runs compared on Dask, resumable.

Runs every combination of scenarios x robot counts x parameter values x seeds (one simulated
run each; all --methods are compared on it), on a Dask LocalCluster of --workers single-threaded
processes (default), an existing cluster (--scheduler ADDRESS) or in this process (--serial).
Each finished run is stored as DIR/runs/<run-key>.json, the key being a hash of the run's full
settings: rerunning the same command redoes nothing, and a grown grid runs only what is new.
A failing run is recorded with its error and the sweep goes on (failed runs are retried on
the next invocation unless --keep-failed). At the end all stored runs of the grid are
collected into DIR/sweep.csv and DIR/sweep.md (mean and std over seeds per cell) and plots
DIR/*.png.

Parameters: --param NAME=V1,V2 (repeatable), NAME a field of the estimator settings and/or
UKF settings (e.g. sigma_range_m sets both), of the simulator (outlier_rate, n_bins, ...), or
explicitly prefixed: sim.NAME, estimator.NAME, ukf.NAME. Values: numbers, true/false, none.

Grid file (--grid GRID.toml; command-line options override it):

    scenarios = ["flock", "line"]
    robots = [5, 10]
    seeds = "1-10"
    duration_s = 60
    methods = ["ukf", "isam2", "batch"]
    [params]
    sigma_range_m = [0.1, 0.15]
    "sim.outlier_rate" = [0.0, 0.1]
"""

from __future__ import annotations

import argparse

from . import _paths

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    from ..core.validate import MAX_DURATION_S
    from . import _values as v

    p = sub.add_parser(
        "sweep",
        help="run a grid of simulated runs x methods x parameters (Dask), resumable",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", default="sweep", metavar="DIR", help="results folder (default: ./sweep)")
    p.add_argument("--grid", metavar="GRID.toml", help="grid file (options given here override it)")
    p.add_argument("--scenarios", help="comma-separated simulator scenarios (default: flock)")
    p.add_argument("--robots", help="comma-separated robot counts, ranges allowed (default: 5)")
    p.add_argument("--seeds", help="seeds, e.g. 1-10 or 1,3,5 (default: 1)")
    p.add_argument("--duration", type=v.positive_float(MAX_DURATION_S), help="simulated seconds per run (default: 60)")
    p.add_argument("--methods", help="compare methods: ukf,isam2,batch,direct (default: ukf,isam2,batch)")
    p.add_argument(
        "--param", action="append", default=[], metavar="NAME=V1,V2", help="a swept parameter (repeatable; see above)"
    )
    p.add_argument(
        "--landmarks", action="store_true", default=None, help="landmark mode of compare (needs scenarios with anchors)"
    )
    p.add_argument(
        "--dt", type=v.positive_float(MAX_DURATION_S), help="evaluation interval of the metrics, s (default: 1.0)"
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--workers", type=v.positive_int(256), default=2, help="worker processes of the local Dask cluster (default: 2)"
    )
    mode.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask cluster, e.g. tcp://10.0.0.5:8786")
    mode.add_argument("--serial", action="store_true", help="run in this process, without Dask")
    p.add_argument(
        "--dashboard",
        metavar="ADDRESS",
        default=None,
        help="serve the local cluster's Dask dashboard here, e.g. :8787 (default: none)",
    )
    p.add_argument("--keep-failed", action="store_true", help="do not retry runs that failed before")
    p.add_argument("--no-plots", action="store_true", help="write the tables only")
    p.add_argument("--dry-run", action="store_true", help="list the runs (and which are stored) and stop")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _paths.add_force_argument(p)
    p.set_defaults(func=run)


def build_grid(args: argparse.Namespace):
    """The SweepGrid of the grid file and/or options (options win)."""
    from ..app.compare import METHODS
    from ..app.sweep import SweepGrid, grid_from_toml, parse_int_list, parse_names, parse_param, parse_seeds
    from ..sim import SCENARIOS

    over = {
        "scenarios": parse_names(args.scenarios, "scenario", SCENARIOS) if args.scenarios else None,
        "robots": parse_int_list(args.robots, "robot count") if args.robots else None,
        "seeds": parse_seeds(args.seeds) if args.seeds else None,
        "duration_s": args.duration,
        "methods": parse_names(args.methods, "method", METHODS) if args.methods else None,
        "landmarks": args.landmarks,
        "dt_s": args.dt,
    }
    cli_params = tuple(parse_param(t) for t in args.param)
    if args.grid:
        grid = grid_from_toml(args.grid, **over)
        if cli_params:
            merged = dict(grid.params)
            merged.update(dict(cli_params))
            from dataclasses import replace

            grid = replace(grid, params=tuple(merged.items()))
        return grid
    defaults = {
        "scenarios": ("flock",),
        "robots": (5,),
        "seeds": (1,),
        "duration_s": 60.0,
        "methods": ("ukf", "isam2", "batch"),
        "landmarks": False,
        "dt_s": 1.0,
    }
    kw = {k: (v if v is not None else defaults[k]) for k, v in over.items()}
    return SweepGrid(params=cli_params, **kw)


#: address schemes a Dask scheduler listens on
_SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")


def check_scheduler_address(address: str) -> str:
    """``address`` as a Dask scheduler address ``[SCHEME://]HOST:PORT`` (SCHEME one of
    _SCHEDULER_SCHEMES, PORT 1..65535); InputError in one line otherwise, before Dask sees it."""
    import re

    from ..core.errors import InputError

    text = address.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    if scheme not in _SCHEDULER_SCHEMES:
        raise InputError(f"--scheduler {address!r}: unknown scheme {scheme!r} (use {', '.join(_SCHEDULER_SCHEMES)})")
    if scheme == "inproc":
        return text
    m = re.fullmatch(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})", rest)
    if not m or not 1 <= int(m.group(2)) <= 65535:
        raise InputError(f"--scheduler {address!r}: not an address HOST:PORT (e.g. tcp://10.0.0.5:8786)")
    return text


def _quiet_dask_logs() -> None:
    """Only warnings from Dask's ``distributed`` (it logs every scheduler and worker start and
    stop at INFO). Its import sets that level from its own configuration, so import it first."""
    import logging

    try:
        import distributed  # noqa: F401
    except ImportError:
        return
    logging.getLogger("distributed").setLevel(logging.WARNING)


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from ..app.sweep import ResultStore, plan, run_sweep

    if args.grid:
        from ._paths import input_file

        input_file(args.grid, "--grid")
    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    grid = build_grid(args)
    specs = grid.expand()
    store = ResultStore(args.out)
    _paths.output_dir(args.out, "--out")
    _paths.check_kinds(
        [
            ("--out", Path(args.out) / name, kind)
            for name, kind in (("sweep.csv", "sweep-csv"), ("sweep.md", "sweep-md"), ("sweep.json", "sweep-json"))
        ]
    )
    if args.dry_run:
        runs = plan(specs, store, retry_failed=not args.keep_failed)
        for s, todo in runs:
            print(
                f"{'todo' if todo else 'done'}  {s.key}  {s.scenario} x{s.robots} seed {s.seed} {dict(s.params) or ''}"
            )
        print(f"{len(specs)} runs, {sum(todo for _, todo in runs)} to do")
        return 0
    if not args.serial and not getattr(args, "verbose", 0):
        _quiet_dask_logs()
    report = run_sweep(
        grid,
        specs,
        args.out,
        serial=args.serial,
        workers=args.workers,
        scheduler=args.scheduler,
        dashboard_address=args.dashboard,
        retry_failed=not args.keep_failed,
        plots=not args.no_plots,
        show_progress=not args.no_progress,
    )
    outcome, errors, paths, plots = report.outcome, report.errors, report.tables, report.plots
    print(
        f"sweep: {outcome.total} runs: {outcome.ran} run now ({report.where}, {outcome.wall_time_s:.1f} s), "
        f"{outcome.skipped} already stored, {outcome.failed} failed now; {len(errors)} stored runs have errors"
    )
    for r in errors[:10]:
        print(f"  {r['key']}: {r.get('error', '')}", file=sys.stderr)
    print(f"table: {paths['md']} and {paths['csv']}" + (f"; {len(plots)} plots in {args.out}" if plots else ""))
    return 0
