"""``swarm-fg ukf RUN.mcap --out EST.mcap``: the paper's UKF baseline over a recorded run.

Writes the causal estimates (each robot's filter mean and covariance as known at each time)
into EST.mcap: the run's configuration and the channel ``/estimates/ukf``.
"""

from __future__ import annotations

import argparse

from . import _paths

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    from ..core.validate import MAX_DURATION_S, MIN_SIGMA
    from . import _values as v

    p = sub.add_parser(
        "ukf",
        help="run the paper's UKF baseline on a recorded run",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", help="a swarm_fg run log (.mcap) with odometry and scans, or an MRCLAM run folder")
    p.add_argument("--out", required=True, help="output log (.mcap) for the estimates (/estimates/ukf)")
    p.add_argument("--landmarks", action="store_true", help="use the run's landmarks (anchors) as known points")
    p.add_argument(
        "--sigma-range",
        type=v.float_in(MIN_SIGMA, 100.0),
        default=None,
        help="1-sigma range noise, m (default: the run's sensor model if it has one, else 0.15, the paper's)",
    )
    p.add_argument(
        "--sigma-range-per-m",
        type=v.non_negative_float(100.0),
        default=None,
        help="extra range sigma per metre of range (default: the run's, else 0)",
    )
    p.add_argument(
        "--sigma-bearing",
        type=v.float_in(MIN_SIGMA, 10.0),
        default=None,
        help="1-sigma bearing noise, rad (default: the run's sensor model, else 0.15, the paper's)",
    )
    p.add_argument(
        "--output-interval",
        type=v.positive_float(MAX_DURATION_S),
        default=0.1,
        help="interval of the written estimates, s (default: 0.1)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _paths.add_force_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..baseline.ukf import UKFSettings, estimate_ukf
    from ..core.errors import InputError
    from ..io.log import LogWriter
    from ..io.run import read_run
    from ._paths import check_distinct, input_file, output_file

    input_file(args.log, "the run log", allow_folder=True)
    output_file(args.out, "--out")
    check_distinct([("the run log", args.log)], [("--out", args.out)])
    output_file(args.out, "--out", kind="mcap")
    log = read_run(args.log, show_progress=not args.no_progress)
    if args.landmarks and not log.config.landmarks:  # as compare --landmarks
        raise InputError("--landmarks needs a run with landmarks (anchors) in its configuration")
    run_sensor = log.config.params.get("estimator_defaults") or {}
    sensor = {k: v for k, v in run_sensor.items() if k in ("sigma_range_m", "sigma_bearing_rad", "sigma_range_per_m")}
    for key, value in (
        ("sigma_range_m", args.sigma_range),
        ("sigma_bearing_rad", args.sigma_bearing),
        ("sigma_range_per_m", args.sigma_range_per_m),
    ):
        if value is not None:
            sensor[key] = value
    settings = UKFSettings(output_interval_s=args.output_interval, use_landmarks=args.landmarks, **sensor)
    from ..core.run import check_run_work

    check_run_work(log, ukf_interval_s=settings.output_interval_s)
    est = estimate_ukf(log, settings, progress=not args.no_progress)
    events = est.to_pose_events()
    with LogWriter(args.out, log.config) as w:
        w.write_all(events)
    info = est.info
    dropped = ", ".join(f"{k} {v}" for k, v in info["dropped"].items() if v) or "none"
    print(
        f"ukf: {len(events)} pose estimates of {len(est.trajectories)} robots written to {args.out} "
        f"({est.runtime_s:.2f} s; initialised at t = {info['t_init_s']:.2f} s, {info['init_status']})"
    )
    print(f"  updates {info['updates']}, detections used {info['detections_used']}, dropped: {dropped}")
    if info["diverged"]:
        print(
            f"  DIVERGED: robots {info['diverged_robots'] or '-'}, covariance resets {info['covariance_resets']}, "
            f"rejected updates {info['rejected_updates']}"
        )
    return 0
