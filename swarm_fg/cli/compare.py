"""``swarm-fg compare RUN.mcap --report DIR``: run estimators on one log and score them against truth.

Runs the chosen methods (ukf: the paper's UKF; isam2: live factor-graph smoother; batch:
batch factor graph; direct: direct estimation per round of scans; and, when asked, gbp / ci:
every robot on its own data plus messages over the simulated RFM69 radio, by Gaussian belief
propagation or covariance intersection, who hears whom taken from the log's ground truth) on
the same log with the same initialisation, and writes DIR/summary.json, DIR/report.md and figures (error vs time,
trajectories, error distribution). Relative mode (default) scores the aligned relative
positions; --landmarks uses the run's anchors and also reports the absolute error.
"""

from __future__ import annotations

import argparse

from . import _paths

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    from ..core.validate import MAX_DURATION_S
    from . import _values as v

    p = sub.add_parser(
        "compare",
        help="compare estimators (UKF, iSAM2, batch, direct) on a run against truth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "log", help="a swarm_fg run log (.mcap) with ground truth, or an MRCLAM run folder (imported in memory)"
    )
    p.add_argument(
        "--methods",
        default="ukf,isam2,batch,direct",
        help="comma-separated methods to run: ukf,isam2,batch,direct (the default) and the decentralized "
        "gbp,ci (need ground truth for the radio; also print each robot's view error, bandwidth and "
        "neighbours' agreement; with --landmarks gbp uses each robot's own landmark detections, ci has no "
        "landmark mode); 'none' for only --estimates",
    )
    p.add_argument("--landmarks", action="store_true", help="landmark mode: use anchors, report absolute error too")
    p.add_argument(
        "--protocol",
        choices=("ours", "colo"),
        default="ours",
        help="scoring protocol: ours (the whole run, 1 s steps; default) or colo (also the CoLo "
        "benchmark's: absolute error over 600 s from 5 s after the latest first Vicon sample, mean "
        "of 1 s bins; needs --landmarks; summary.json methods.*.colo)",
    )
    p.add_argument(
        "--estimates",
        nargs="+",
        default=[],
        metavar="EST",
        help="ready-made estimates to score too: estimate logs (.mcap, their /estimates/<method> "
        "channels), TUM folders or files (NAME_robot<id>.tum, one method per NAME) and CSV files "
        "(t_s, x_m, y_m, theta_rad, a robot column or NAME_robot<id>.csv; cov_xx .. cov_tt optional)",
    )
    p.add_argument(
        "--estimate-time",
        choices=("run", "unix"),
        default="run",
        help="time base of TUM / CSV estimates: s from the run's start (default; what export and "
        "batch --tum write) or Unix time (shifted by the run's epoch_unix_s)",
    )
    p.add_argument("--report", default="report", metavar="DIR", help="report folder (default: ./report)")
    p.add_argument(
        "--dt", type=v.positive_float(MAX_DURATION_S), default=1.0, help="evaluation interval, s (default: 1.0)"
    )
    p.add_argument(
        "--settings",
        metavar="FILE.toml",
        default=None,
        help="estimator settings of the factor-graph methods: an [estimator] table, or a noise "
        "calibration from `swarm-fg calibrate noise` ([noise]: sigma_range_m, huber_k, "
        "sigma_bearing_rad); the UKF keeps the paper's settings",
    )
    p.add_argument(
        "--robust",
        choices=("huber", "cauchy", "gemanmcclure", "tukey", "none"),
        default=None,
        help="robust kernel of the factor-graph methods (default: the estimator's own, cauchy)",
    )
    p.add_argument(
        "--fg-init",
        choices=("direct", "placement"),
        default="direct",
        help="how the factor-graph methods start: direct estimation like the UKF (default) or "
        "joining robots one by one as they see each other",
    )
    from .batch import add_learn_sigmas_argument

    add_learn_sigmas_argument(p)
    p.add_argument(
        "--require-truth",
        action="store_true",
        help="refuse a run without ground truth (default: its estimates are reported unscored)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    _paths.add_force_argument(p)
    p.set_defaults(func=run)


def _check_report_files(args: argparse.Namespace) -> None:
    """Refuse report files (summary.json, report.md, figures) that name an input, or that would
    replace files of the report folder swarm_fg did not write."""
    from ..viz.report import REPORT_KINDS, report_paths

    files = report_paths(args.report)
    outputs = [(f"--report {key}", path) for key, path in files.items()]
    inputs = [("the run log", args.log), ("--settings", args.settings)] + [("--estimates", p) for p in args.estimates]
    _paths.check_distinct(inputs, outputs)
    _paths.check_kinds([(f"--report {key}", path, REPORT_KINDS[key]) for key, path in files.items()])


def _ukf_output_interval() -> float:
    """The output interval of the UKF compare runs (its settings' default), s."""
    from ..baseline.ukf import UKFSettings

    return UKFSettings().output_interval_s


def run(args: argparse.Namespace) -> int:
    import sys

    from ..app.compare import compare_run, parse_methods
    from ..app.estimate_logs import load_estimates, unmatched_lines
    from ..core.errors import EstimationError, InputError
    from ..io.run import read_run
    from ..viz.report import markdown_table, write_report
    from ._paths import input_file, output_dir

    if args.protocol == "colo" and not args.landmarks:
        raise InputError("--protocol colo scores the absolute error: it needs --landmarks")
    methods = () if args.methods.strip() == "none" else parse_methods(args.methods)
    input_file(args.log, "the run log", allow_folder=True)
    if args.settings:
        input_file(args.settings, "--settings")
        from .batch import settings_file_overrides

        settings_file_overrides(args.settings)  # a bad file is refused before the log is read
    for path in args.estimates:
        input_file(path, "--estimates", allow_folder=True)
    output_dir(args.report, "--report")
    _check_report_files(args)
    log = read_run(args.log, show_progress=not args.no_progress)
    estimates = load_estimates(args.estimates, set(methods), log.config, run=log, time_base=args.estimate_time)
    if not methods and not estimates:
        raise InputError("nothing to compare: give --methods or --estimates")
    est_settings = None
    if any(m in methods for m in ("isam2", "batch")):
        from .batch import estimator_settings

        est_settings = estimator_settings(args, log.config.params.get("estimator_defaults"), initializer=args.fg_init)
    from ..core.run import check_run_work

    check_run_work(
        log,
        dt_s=args.dt,
        keyframe_interval_s=est_settings.odometry.keyframe_interval_s if est_settings else None,
        ukf_interval_s=_ukf_output_interval() if "ukf" in methods else None,
    )
    show = not args.no_progress and sys.stderr.isatty()

    def on_method(name: str) -> None:
        if show:
            print(f"compare: running {name} ...", file=sys.stderr, flush=True)

    comparison = compare_run(
        log,
        methods,
        landmarks=args.landmarks,
        estimates=estimates,
        dt_s=args.dt,
        estimator_settings=est_settings,
        on_method=on_method,
        require_truth=args.require_truth,
        protocol=args.protocol,
    )
    paths = write_report(comparison, args.report)
    print(markdown_table(comparison.summary()))
    for name, c in comparison.colo.items():
        err = c["mean_absolute_position_error_m"]
        t0, t1 = c["window_s"]
        print(
            f"{name} on the CoLo protocol ({t0:.1f}-{t1:.1f} s, 1 s bins): " + ("-" if err is None else f"{err:.4f} m")
        )
    from ..decentral.from_log import describe

    for name, r in comparison.results.items():
        if name in ("gbp", "ci") and r.estimate is not None:
            print(describe(name, r.estimate.info))
    for line in unmatched_lines(estimates):
        print(line)
    for r in comparison.results.values():
        if r.status != "ok":
            print(f"{r.name} {r.status}: {r.message}")
    print(f"report: {paths['report']} (summary {paths['summary']}, figures in {paths['report'].parent})")
    if all(r.status == "failed" for r in comparison.results.values()):
        from ..core.atomic import commit_outputs

        commit_outputs()  # the report says why every method failed: it is kept although the command fails
        raise EstimationError(
            f"no method produced a scored result ({len(comparison.results)} failed; see {paths['report']})"
        )
    return 0
