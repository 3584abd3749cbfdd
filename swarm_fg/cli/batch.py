"""``swarm-fg batch RUN.mcap --out EST.mcap``: re-optimise a whole recorded run with
Levenberg-Marquardt over every odometry and range/bearing factor, with marginal covariances.

The output log holds the run's configuration and the estimate on ``/estimates/batch``;
``--csv DIR`` and ``--tum DIR`` also export it (TUM: one file per robot, readable by evo).
Estimator settings: the paper's defaults, then the run's own ``estimator_defaults`` (an MRCLAM
import stores its camera model there), then a TOML file (``--settings``: table ``[estimator]``
or top level, flat setting names of ``swarm_fg.graph.settings.EstimatorSettings``, or grouped
tables such as ``[estimator.noise]``; or a calibration file from ``swarm-fg calibrate noise``,
whose ``[noise]`` table sets sigma_range_m, huber_k and sigma_bearing_rad), then the flags below.
"""

from __future__ import annotations

import argparse

__all__ = [
    "register",
    "run",
    "add_estimator_arguments",
    "estimator_settings",
    "print_learned_sigmas",
    "settings_file_overrides",
]


def add_estimator_arguments(p: argparse.ArgumentParser) -> None:
    """Add the estimator-settings flags shared by ``batch`` and ``track``."""
    from ..core.validate import MAX_DURATION_S, MIN_SIGMA
    from . import _values as v

    g = p.add_argument_group("estimator settings (defaults from the paper)")
    g.add_argument(
        "--settings",
        metavar="FILE.toml",
        default=None,
        help="estimator settings file (TOML [estimator] table of setting names, or grouped "
        "tables such as [estimator.noise]) or a noise calibration from "
        "`swarm-fg calibrate noise` ([noise] table); flags given here override it",
    )
    g.add_argument(
        "--sigma-range",
        type=v.float_in(MIN_SIGMA, 100.0),
        default=None,
        metavar="M",
        help="1-sigma range noise in metres (default: 0.15, then learned from the run); given, it is kept "
        "(no sigma learning unless --learn-sigmas)",
    )
    g.add_argument(
        "--sigma-bearing",
        type=v.float_in(MIN_SIGMA, 10.0),
        default=None,
        metavar="RAD",
        help="1-sigma bearing noise in radians (default: 0.15, then learned from the run); given, it is "
        "kept (no sigma learning unless --learn-sigmas)",
    )
    g.add_argument(
        "--robust",
        choices=("huber", "cauchy", "gemanmcclure", "tukey", "none"),
        default=None,
        help="robust kernel on range/bearing factors (default: cauchy)",
    )
    g.add_argument(
        "--huber-k",
        type=v.positive_float(1e6),
        default=None,
        metavar="K",
        help="robust kernel width in sigmas: Huber's threshold, the Cauchy/Geman-McClure scale, "
        "Tukey's cut-off (default: 2.385)",
    )
    g.add_argument(
        "--keyframe-interval",
        type=v.positive_float(MAX_DURATION_S),
        default=None,
        metavar="S",
        help="seconds between keyframes / live updates (default: 1.0)",
    )
    g.add_argument(
        "--timing",
        choices=("per_detection", "snap"),
        default=None,
        help="evaluate each detection at its own sample time or at the scan's arrival (default: per_detection)",
    )
    g.add_argument(
        "--detections",
        choices=("keyframe", "compact", "auxiliary", "custom"),
        default=None,
        help="how a detection at its own time enters the graph: keyframe (from the observer's keyframe, "
        "a pose of the target at that time or on --target-grid; the default), compact (also the "
        "target's motion since its keyframe folded in: no variable per detection), auxiliary (a pose "
        "variable per robot and detection time) or custom (one exact custom factor; slow)",
    )
    g.add_argument(
        "--target-grid",
        type=v.non_negative_float(MAX_DURATION_S),
        default=None,
        metavar="S",
        help="keyframe detections: the target's pose variables on an S-second grid, each shared by "
        "the detections up to the next grid time, the rest of its motion folded in (S = the "
        "keyframe interval: the target's keyframe); 0 = a pose at each detection's own time, exact "
        "(default: the keyframe interval in live tracking and in batch started from it, 0 in batch "
        "from dead reckoning)",
    )
    g.add_argument("--no-landmarks", action="store_true", help="ignore the run's landmarks/anchors (relative mode)")
    add_learn_sigmas_argument(g)


def add_learn_sigmas_argument(p: argparse._ActionsContainer) -> None:
    """Add ``--learn-sigmas`` / ``--no-learn-sigmas`` (the sensor sigmas fitted to the run's own
    residuals, batch and live), shared by ``batch``, ``track`` and ``compare``."""
    p.add_argument(
        "--learn-sigmas",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="fit the range/bearing sigmas (range sigma = a + b * range) to the run's own detection "
        "residuals, no ground truth: batch solves, fits and solves again (about twice the time); the "
        "live tracker fits them once 150 detections have settled and every 30 s after, for the "
        "detections it adds from then on. The fits are in the estimate's info (learned_sigmas). "
        "Default: on, but off when --sigma-range or --sigma-bearing is given and for runs whose "
        "sigmas were calibrated (MRCLAM); a calibration file's [noise] sigmas (--settings) are a start",
    )


def print_learned_sigmas(info: dict, enabled: bool, every_fit: bool = True) -> None:
    """Print the sensor sigmas an estimator learned (``info["learned_sigmas"]``: each fit, or only
    the last), or that it learned none although ``enabled``."""
    fits = info.get("learned_sigmas") or []
    if enabled and not fits:
        print(
            "  sensor sigmas not learned (too few detections with both robots placed): the configured ones throughout"
        )
    for fit in fits if every_fit else fits[-1:]:
        print(
            f"  sensor sigmas learned from the residuals: range {fit['sigma_range_m']:.4f} m + "
            f"{fit['sigma_range_per_m']:.4f} x range, bearing {fit['sigma_bearing_rad']:.4f} rad "
            f"({fit['n_detections']} detections" + ("" if every_fit else f"; the last of {len(fits)} fits") + ")"
        )


def learning_asked(args: argparse.Namespace) -> bool | None:
    """What the flags say of sigma learning: ``--learn-sigmas`` / ``--no-learn-sigmas``, else off
    when ``--sigma-range`` or ``--sigma-bearing`` was typed, else None (the run's defaults decide)."""
    learn = getattr(args, "learn_sigmas", None)
    if learn is None and any(getattr(args, n, None) is not None for n in ("sigma_range", "sigma_bearing")):
        return False  # sigmas the user typed are the ones to use
    return learn


def estimator_settings(args: argparse.Namespace, run_defaults: dict | None = None, **extra):
    """EstimatorSettings: defaults, then the run's own ``params["estimator_defaults"]`` (e.g. the
    MRCLAM camera model), then ``--settings``, then the flags; ConfigError on bad values."""
    from ..graph.settings import EstimatorSettings

    base = EstimatorSettings()
    if run_defaults:
        base = base.with_overrides(**run_defaults)
    if getattr(args, "settings", None):
        base = base.with_overrides(**settings_file_overrides(args.settings))
    flag = lambda name: getattr(args, name, None)  # noqa: E731 - commands offer a subset (compare: --robust only)
    overrides = dict(
        sigma_range_m=flag("sigma_range"),
        sigma_bearing_rad=flag("sigma_bearing"),
        robust=flag("robust"),
        huber_k=flag("huber_k"),
        keyframe_interval_s=flag("keyframe_interval"),
        timing=flag("timing"),
        detection_factor=flag("detections"),
        target_pose_grid_s=flag("target_grid"),
        use_landmarks=False if flag("no_landmarks") else None,
    )
    learn = learning_asked(args)
    if learn is not None:
        overrides["learn_sigmas"] = learn
        if not learn:
            overrides["learn_sigmas_every_s"] = 0.0
        elif base.isam2.learn_sigmas_every_s == 0.0:
            overrides["learn_sigmas_every_s"] = EstimatorSettings().isam2.learn_sigmas_every_s
    overrides.update(extra)
    return base.with_overrides(**overrides)


def settings_file_overrides(path: str) -> dict:
    """EstimatorSettings overrides from a TOML file: a calibration file's ``[noise]`` table
    (``swarm-fg calibrate noise``: sigma_range_m, huber_k, sigma_bearing_rad), then an
    ``[estimator]`` table (or, without either, the top level) of flat setting names or group tables
    (``[estimator.noise]``, see :func:`swarm_fg.graph.settings.flatten_groups`); returns flat names."""
    from ..calibration.files import noise_estimator_overrides
    from ..core.errors import ConfigError
    from ..core.tomlfile import read_toml
    from ..graph.settings import EstimatorSettings, flatten_groups

    doc = read_toml(path, "settings file")
    out: dict = {}
    if "noise" in doc:
        if not isinstance(doc["noise"], dict):
            raise ConfigError(f"{path}: [noise] must be a table")
        out.update(noise_estimator_overrides(doc["noise"]))
    if "noise" not in doc and "estimator" not in doc and str(doc.get("format", "")).startswith("swarm_fg.calibration"):
        raise ConfigError(
            f"{path} is a calibration file without a [noise] table: --settings takes a [noise] or [estimator] "
            "table (range laws go to the robots with `calibrate range --push`, or into the registry for --robots)"
        )
    table = doc.get("estimator", {} if "noise" in doc else doc)
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: [estimator] must be a table")
    try:
        out.update(flatten_groups(table, path))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    try:
        EstimatorSettings().with_overrides(**out)  # unknown names or bad values
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"{path}: bad value type: {exc}") from None
    return out


def register(sub: argparse._SubParsersAction) -> None:
    from ._paths import add_force_argument

    p = sub.add_parser(
        "batch",
        help="re-optimise a recorded run (batch Levenberg-Marquardt)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", help="a swarm_fg run log (.mcap), or an MRCLAM run folder (imported in memory)")
    p.add_argument("--out", required=True, metavar="EST.mcap", help="output log with the config and /estimates/batch")
    p.add_argument("--csv", metavar="DIR", default=None, help="also write DIR/batch.csv (all robots)")
    p.add_argument("--tum", metavar="DIR", default=None, help="also write DIR/batch_robot<id>.tum per robot (for evo)")
    p.add_argument(
        "--initializer",
        choices=("placement", "direct"),
        default=None,
        help="how the first robots are placed: one by one from detections, or all at once by "
        "the paper's direct estimation (default: placement)",
    )
    p.add_argument(
        "--init",
        choices=("dead_reckoning", "live"),
        default=None,
        help="LM initial values: odometry-composed guesses, or the live iSAM2 result "
        "(safer on long real runs) (default: dead_reckoning)",
    )
    p.add_argument("--no-covariance", action="store_true", help="skip the marginal covariances (faster)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--self-calibrate",
        choices=("range", "odometry", "both"),
        default=None,
        help="estimate per-robot range scale and/or odometry (forward, angular) scale in the graph",
    )
    p.add_argument(
        "--write-calibration",
        metavar="FILE.toml",
        default=None,
        help="write the run's calibration: the estimated scales (--self-calibrate) and the learned sensor "
        "sigmas as its [noise] table, which a later --settings FILE starts from (needs --self-calibrate or "
        "sigma learning)",
    )
    add_estimator_arguments(p)
    add_force_argument(p)
    p.set_defaults(func=run)


def _check_paths(args: argparse.Namespace) -> None:
    """Refuse outputs that cannot be written or that would overwrite the run or each other."""
    from pathlib import Path

    from ._paths import check_distinct, check_kinds, output_dir, output_file

    output_file(args.out, "--out")
    outputs = [("--out", args.out)]
    if args.csv:
        output_dir(args.csv, "--csv")
        outputs.append(("--csv", Path(args.csv) / "batch.csv"))
    if args.tum:
        output_dir(args.tum, "--tum")
    if getattr(args, "write_calibration", None):
        output_file(args.write_calibration, "--write-calibration", make_parents=True)
        outputs.append(("--write-calibration", args.write_calibration))
    check_distinct([("the run log", args.log), ("--settings", args.settings)], outputs)
    kinds = {"--out": "mcap", "--csv": "csv", "--write-calibration": "calibration"}
    check_kinds([(label, path, kinds[label]) for label, path in outputs])


def _check_tum_paths(args: argparse.Namespace, robot_ids) -> None:
    """Refuse --tum files (known once the run's robots are) that name an input or another output,
    or that would replace a file that is not a TUM trajectory, before the estimate is made."""
    from ..io.export import tum_paths
    from ._paths import check_distinct, check_kinds

    if not args.tum:
        return
    tums = [("--tum", p) for p in tum_paths(args.tum, "batch", robot_ids)]
    others = [
        ("--out", args.out),
        ("--csv", args.csv and f"{args.csv}/batch.csv"),
        ("--write-calibration", getattr(args, "write_calibration", None)),
    ]
    check_distinct([("the run log", args.log), ("--settings", args.settings)] + others, tums)
    check_kinds([(label, p, "tum") for label, p in tums])


def _refuse_write_calibration() -> None:
    from ..core.errors import InputError

    raise InputError(
        "--write-calibration needs --self-calibrate range|odometry|both or sigma learning (--learn-sigmas)"
    )


def run(args: argparse.Namespace) -> int:
    from ..core.progress import progress_bar
    from ..io.export import write_csv, write_tum
    from ..io.log import LogWriter
    from ..io.run import read_run
    from ..solvers import estimate_batch
    from ..solvers.batch import progress_passes
    from ._paths import input_file, input_files

    input_file(args.log, "the run log", allow_folder=True)
    input_files([("--settings", args.settings)])
    _check_paths(args)
    if args.write_calibration and not args.self_calibrate and learning_asked(args) is False:
        _refuse_write_calibration()
    log = read_run(args.log, show_progress=not args.no_progress)
    _check_tum_paths(args, log.config.robot_ids)
    settings = estimator_settings(
        args,
        log.config.params.get("estimator_defaults"),
        batch_init=args.init,
        initializer=args.initializer,
        batch_covariance=False if args.no_covariance else None,
        self_calibrate_range=True if getattr(args, "self_calibrate", None) in ("range", "both") else None,
        self_calibrate_odometry=True if getattr(args, "self_calibrate", None) in ("odometry", "both") else None,
    )
    if args.write_calibration and not (args.self_calibrate or settings.batch.learn_sigmas):
        _refuse_write_calibration()  # this run's defaults do not learn (MRCLAM's)
    if not log.odometry:
        from ..core.errors import InputError

        raise InputError(f"{args.log} has no odometry: nothing to estimate")
    from ..core.run import check_run_work

    check_run_work(log, keyframe_interval_s=settings.odometry.keyframe_interval_s)
    n_events = len(log.odometry) + len(log.scans)
    passes = progress_passes(settings)  # learning the sigmas solves the run more than once
    with progress_bar(total=n_events * passes, desc="batch", enabled=not args.no_progress, unit="ev") as bar:
        est = estimate_batch(log, settings, on_progress=bar.update)
    out_config = log.config
    scales = {
        name: {str(rid): list(v) for rid, v in est.info[name].items()}
        for name in ("range_scale", "beacon_scale", "odometry_scale")
        if est.info.get(name)
    }
    if scales:  # the self-calibration scales travel with the estimate (swarm-fg export writes them)
        from dataclasses import replace

        cal = dict(out_config.params.get("self_calibration") or {})
        cal["batch"] = scales
        out_config = replace(out_config, params={**out_config.params, "self_calibration": cal})
    with LogWriter(args.out, out_config) as w:
        w.write_all(est.to_pose_events())
    extra = []
    if args.csv:
        extra.append(str(write_csv(est, args.csv)))
    if args.tum:
        extra.append(f"{len(write_tum(est, args.tum))} TUM files in {args.tum}")
    info = est.info
    missing = info.get("robots_not_placed") or []
    print(
        f"batch: {len(est.trajectories)} robots, {info.get('keyframes', 0)} keyframes, "
        f"{info.get('factors_added', 0)} factors, {info.get('iterations', 0)} LM iterations, "
        f"runtime {est.runtime_s:.2f} s -> {args.out}" + (f"; not placed: {missing}" if missing else "")
    )
    if getattr(args, "write_calibration", None):
        from ..calibration.files import save_calibration
        from ..graph.selfcal import updated_calibration

        cal = updated_calibration(log.config, info, source=str(args.log))
        fits = info.get("learned_sigmas") or []
        if not fits and not args.self_calibrate:
            from ..core.errors import InputError

            raise InputError(
                f"--write-calibration: nothing to write to {args.write_calibration}: the sensor sigmas were not "
                f"learned (too few detections) and no --self-calibrate was asked for; the estimate is in {args.out}"
            )
        if fits:  # the sensor model this run learned: where the next run starts
            learned = {k: fits[-1][k] for k in ("sigma_range_m", "sigma_range_per_m", "sigma_bearing_rad")}
            cal.noise = {**learned, "robust": settings.noise.robust, "huber_k": settings.noise.huber_k}
        path = save_calibration(args.write_calibration, cal)
        extra.append(f"calibration {path}")
    print_learned_sigmas(info, settings.batch.learn_sigmas)
    for name in ("range_scale", "beacon_scale", "odometry_scale"):
        if info.get(name):
            print(
                f"  {name}: "
                + ", ".join(f"{rid}: " + "/".join(f"{x:.4f}" for x in v) for rid, v in sorted(info[name].items()))
            )
    for line in extra:
        print(f"  wrote {line}")
    return 0
