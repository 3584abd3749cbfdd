"""``swarm-fg export LOG --tum DIR | --csv DIR [--method NAME ...]``: a log's estimates and truth as files.

Every estimate channel of the log (``/estimates/<method>``: the live tracker's isam2, batch,
ukf, ...) and its ground truth (as the method ``truth``) become one file per robot and method:
DIR/<method>_robot<id>.tum (t x y z qx qy qz qw, planar; ``evo_ape tum`` reads them as they are)
and/or DIR/<method>_robot<id>.csv (t_s, robot, x_m, y_m, theta_rad and the world-frame
covariance cov_xx .. cov_tt, empty where the method gives none); self-calibration scales the
log carries (``batch --self-calibrate``) go to DIR/<method>_scales.csv with --csv (robot,
quantity, value, sigma). Times are the run's (s from its start). ``swarm-fg compare RUN --estimates DIR`` scores such files back.
"""

from __future__ import annotations

import argparse

from . import _paths

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="write a log's estimates and ground truth as per-robot TUM / CSV files",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", help="a swarm_fg log (.mcap: a run or an estimate log), or an MRCLAM run folder")
    p.add_argument("--tum", metavar="DIR", default=None, help="write DIR/<method>_robot<id>.tum per robot (for evo)")
    p.add_argument(
        "--csv", metavar="DIR", default=None, help="write DIR/<method>_robot<id>.csv per robot (with the covariance)"
    )
    p.add_argument(
        "--method",
        nargs="+",
        default=None,
        metavar="NAME",
        help="only these methods (channel names, 'truth' for the ground truth; default: all)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _paths.add_force_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..app.export_run import export_paths, export_run, run_estimates, run_scales
    from ..core.errors import InputError
    from ..io.run import read_run
    from ._paths import check_distinct, check_kinds, input_file, output_dir

    if not args.tum and not args.csv:
        raise InputError("nothing to write: give --tum DIR and/or --csv DIR")
    input_file(args.log, "the run log", allow_folder=True)
    if args.tum:
        output_dir(args.tum, "--tum")
    if args.csv:
        output_dir(args.csv, "--csv")
    log = read_run(args.log, show_progress=not args.no_progress)
    estimates = run_estimates(log, args.method)
    scales = run_scales(log, args.method)
    files = export_paths(estimates, args.tum, args.csv, scales)
    label = {"tum": "--tum", "csv": "--csv", "scales-csv": "--csv"}
    check_distinct([("the run log", args.log)], [(label[kind], path) for path, kind in files])
    check_kinds([(label[kind], path, kind) for path, kind in files])
    written = export_run(estimates, args.tum, args.csv, scales)
    for name in scales:
        print(f"export: {name}: self-calibration scales" + ("" if args.csv else " (written with --csv only)"))
    for name, est in estimates.items():
        n = sum(len(tr.t) for tr in est.trajectories.values())
        print(f"export: {name}: {len(est.trajectories)} robots, {n} poses")
    where = " and ".join(d for d in (args.tum, args.csv) if d)
    print(f"  wrote {len(written)} files in {where}")
    return 0
