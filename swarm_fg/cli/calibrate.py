"""``swarm-fg calibrate {range,noise,camera,import-camera}``: sensor and camera calibration.

* ``range SWEEP.csv``: fit magnitude = A d^B (d in m) excluding saturated short-range readings;
  per receiver x transmitter pair when the CSV has ``receiver``/``transmitter`` columns.
* ``noise RUN.mcap --distance 0.61``: range/bearing noise of two robots a known distance
  apart, one rotating (the paper's procedure); recommended sigmas and robust-kernel width.
* ``camera IMAGES... --board SPEC``: camera intrinsics from ChArUco views.
* ``import-camera camera_calib.json``: the original project's calibration as CAM.toml.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from . import _paths

__all__ = ["register", "run_range", "run_noise", "run_camera", "run_import_camera"]

#: a range fit worse than these is reported as poor (the original system's sweep: 0.031 and 0.012 m)
POOR_FIT_LOG_RMS = 0.15
POOR_FIT_RANGE_RMS_M = 0.10

DEFAULT_BOARD = "5x7:0.033:0.0165:DICT_6X6_250"


def register(sub: argparse._SubParsersAction) -> None:
    from . import _values as v

    p = sub.add_parser(
        "calibrate",
        help="range power-law fits, noise characterisation, camera calibration",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    csub = p.add_subparsers(dest="calibrate_command", metavar="WHAT", required=True)

    r = csub.add_parser(
        "range",
        help="fit the range power law to a distance sweep (CSV)",
        description="Fit magnitude = A * d^B (d in metres) to a calibration sweep, excluding the "
        "saturated short-range plateau and the compressed knee after it automatically. "
        "CSV layouts: 'Dist (cm),Return strength' (one sweep) or "
        "'receiver,transmitter,distance_cm,magnitude' (per pair).",
    )
    r.add_argument("sweep", help="sweep CSV (distance unit taken from the header: cm, mm or m)")
    r.add_argument(
        "--robot",
        type=v.int_in(2, 254),
        default=None,
        help="receiver robot id the sweep belongs to (default: a [default] entry for all robots, "
        "or the file's receiver column)",
    )
    r.add_argument("--out", default=None, help="write the calibration TOML here (e.g. calibration/robot_3.toml)")
    r.add_argument("--plot", default=None, help="write a figure of the fit and its residuals (PNG)")
    r.add_argument(
        "--json", action="store_true", help="print the fit as JSON (A, B, d_min_m, d_max_m, rms_residual, ...)"
    )
    r.add_argument("--units", choices=("cm", "mm", "m"), default=None, help="distance unit if the header has none")
    r.add_argument("--keep-saturated", action="store_true", help="fit all points (no saturation exclusion)")
    r.add_argument(
        "--plateau-tol",
        type=v.float_in(0.0, 1.0, hi_open=True),
        default=0.02,
        help="relative distance to the maximum that counts as saturated (default 0.02)",
    )
    r.add_argument(
        "--knee-sigmas",
        type=v.non_negative_float(1e6),
        default=2.0,
        help="drop short-range points whose mean log residual is this many standard errors below the line (default 2)",
    )
    r.add_argument(
        "--push",
        action="store_true",
        help="write the constants into robot --robot's EEPROM (SensorCalib1 = A for cm, SensorCalib2 = 1/B) "
        "through the gateway: DUMP, change the two fields, SET_CONSTS",
    )
    r.add_argument("--port", default=None, help="gateway serial device for --push")
    r.add_argument("--protocol", choices=("legacy", "v2"), default="legacy", help="gateway protocol for --push")
    _paths.add_force_argument(r)
    r.set_defaults(func=run_range)

    n = csub.add_parser(
        "noise",
        help="range/bearing noise from a two-robot log (one rotating)",
        description="Characterise range and bearing noise from a log where two robots sit a known "
        "distance apart and one rotates in place (the paper's 61 cm test); recommends "
        "sigma_range, sigma_bearing and the robust kernel with its width (Huber's minimax threshold "
        "for the outlier share reported beside).",
    )
    n.add_argument("log", help="run log (.mcap) with scans (and ground truth or odometry)")
    n.add_argument(
        "--distance",
        type=v.positive_float(1000.0),
        default=None,
        help="true distance between the robots, m (default: from the log's ground truth)",
    )
    n.add_argument(
        "--observer",
        type=v.non_negative_int(10**6),
        default=None,
        help="observing robot id (default: the busiest pair)",
    )
    n.add_argument(
        "--target", type=v.non_negative_int(10**6), default=None, help="observed robot id (default: the busiest pair)"
    )
    n.add_argument(
        "--outlier-above",
        type=v.positive_float(1000.0),
        default=None,
        help="count ranges above this (m) as outliers, like the paper's 0.9 m (default: 3-sigma clipping)",
    )
    n.add_argument("--plot", default=None, help="write the range histogram with the Gaussian fits (PNG)")
    n.add_argument("--json", action="store_true", help="print the result as JSON")
    n.add_argument("--out", default=None, help="write the recommendations as a calibration TOML [noise] table")
    _paths.add_force_argument(n)
    n.set_defaults(func=run_noise)

    c = csub.add_parser(
        "camera",
        help="camera intrinsics from ChArUco board images",
        description="Calibrate a camera from images of a ChArUco board (cv2.aruco.CharucoDetector, "
        "cv2.calibrateCamera). Board spec COLSxROWS:SQUARE_M:MARKER_M[:DICT][:legacy].",
    )
    c.add_argument("images", nargs="+", help="board images (one camera, one resolution)")
    c.add_argument(
        "--board", default=DEFAULT_BOARD, help=f"ChArUco board spec (default: the original project's {DEFAULT_BOARD})"
    )
    c.add_argument("--out", required=True, help="camera calibration TOML to write (CAM.toml)")
    c.add_argument(
        "--min-corners", type=v.positive_int(10**6), default=8, help="skip views with fewer board corners (default 8)"
    )
    c.add_argument("--fix-k3", action="store_true", help="fix the k3 distortion term at 0 (few or central views)")
    c.add_argument("--json", action="store_true", help="print the result as JSON")
    _paths.add_force_argument(c)
    c.set_defaults(func=run_camera)

    i = csub.add_parser(
        "import-camera",
        help="convert the original camera_calib.json / .npy into CAM.toml",
        description="Convert the original swarm-thesis camera calibration (camera_calib.json, or "
        "camera_calib_mtx.npy with its _dist.npy) into a swarm_fg CAM.toml.",
    )
    i.add_argument("source", help="camera_calib.json or camera_calib_mtx.npy")
    i.add_argument(
        "--set",
        dest="which",
        default="Controller",
        choices=("Controller", "ImageTracking"),
        help="which set of camera_calib.json (default: Controller, the one used at run time; the .npy "
        "files hold one set and ignore this)",
    )
    i.add_argument(
        "--size",
        type=v.image_size,
        default=(1920, 1080),
        metavar="WxH",
        help="image size WxH the calibration belongs to (default 1920x1080)",
    )
    i.add_argument("--out", required=True, help="CAM.toml to write")
    _paths.add_force_argument(i)
    i.set_defaults(func=run_import_camera)


def _check_outputs(args: argparse.Namespace, inputs: list) -> Path | None:
    """Check --out (a calibration TOML; missing folders are created) and --plot against each
    other and ``inputs``; returns the file the figure will be written to (None without --plot)."""
    from ._paths import check_distinct, figure_file, output_file

    if args.out:
        output_file(args.out, "--out", make_parents=True)
    plot = figure_file(args.plot) if args.plot else None
    check_distinct(inputs, [("--out", args.out), ("--plot", plot)])
    _paths.check_kinds([("--out", args.out, "calibration"), ("--plot", plot, "figure")])
    return plot


def _check_outputs_file(out: str, inputs: list) -> None:
    """Check the camera TOML to write (``--out``) against the inputs."""
    from ._paths import check_distinct, output_file

    output_file(out, "--out")
    check_distinct(inputs, [("--out", out)])
    output_file(out, "--out", kind="camera")


def _fmt(v: float | None, scale: float = 1.0, digits: int = 3) -> str:
    return "n/a" if v is None else f"{v * scale:.{digits}f}"


def run_range(args: argparse.Namespace) -> int:
    from ..calibration.files import CalibrationFile, save_calibration
    from ..calibration.range_fit import fit_power_law
    from ..calibration.range_sweep import read_sweep_csv
    from ..core.errors import CalibrationError, InputError

    if args.push and (args.port is None or args.robot is None):
        raise InputError("--push needs --port DEVICE (the gateway) and --robot ID (the robot to program)")
    from ._paths import input_file

    input_file(args.sweep, "the sweep")
    plot = _check_outputs(args, [("the sweep", args.sweep)])
    sweep = read_sweep_csv(args.sweep, args.units)
    if sweep.receiver is not None and args.robot is not None:
        receivers = sorted(set(sweep.receiver.tolist()))
        if args.robot not in receivers:
            raise InputError(
                f"--robot {args.robot}: the sweep's receiver column holds robots {receivers}; give one of "
                "them, or leave --robot out to calibrate each"
            )
    kw = dict(exclude_saturated=not args.keep_saturated, plateau_tol=args.plateau_tol, knee_sigmas=args.knee_sigmas)
    pooled = fit_power_law(sweep.distance_m, sweep.magnitude, **kw)
    if pooled.rms_log_residual > POOR_FIT_LOG_RMS or pooled.rms_range_error_m > POOR_FIT_RANGE_RMS_M:
        print(
            f"swarm-fg calibrate range: warning: a poor fit (range error RMS {pooled.rms_range_error_m * 100:.1f} cm, "
            f"{pooled.rms_log_residual * 100:.0f} % in log magnitude; the original sweep's: 1.2 cm, 3 %): check the "
            "distances' unit and the sweep",
            file=sys.stderr,
        )
    groups = sweep.groups()
    per_pair = {}
    per_rx = {}
    skipped: list[str] = []

    def fit_or_skip(what: str, idx):
        """The fit of the rows ``idx``; a group too thin to fit is skipped (named) and the others kept."""
        try:
            return fit_power_law(sweep.distance_m[idx], sweep.magnitude[idx], **kw)
        except CalibrationError as exc:
            skipped.append(f"{what}: {exc}")
            return None

    if sweep.receiver is not None:
        for rx in sorted(set(sweep.receiver.tolist())):
            fit = fit_or_skip(f"receiver {rx}", sweep.receiver == rx)
            if fit is not None:
                per_rx[rx] = fit
        if sweep.transmitter is not None:
            for (rx, tx), idx in sorted(groups.items()):
                fit = fit_or_skip(f"pair {rx} <- {tx}", idx)
                if fit is not None:
                    per_pair[(rx, tx)] = fit
    if args.robot is not None and sweep.receiver is not None and args.robot not in per_rx:
        own = f"receiver {args.robot}: "
        raise CalibrationError(f"--robot {args.robot}: {next(w for w in skipped if w.startswith(own))}")
    for why in skipped:
        print(f"swarm-fg calibrate range: skipped {why}", file=sys.stderr)

    def entry(f):
        return {
            "range_a": f.a,
            "range_b": f.b,
            "d_min_m": f.d_min_m,
            "d_max_m": f.d_max_m,
            "rms_residual": f.rms_residual,
            "rms_range_error_m": f.rms_range_error_m,
            "n_points": f.n_points,
            "saturation_end_m": f.saturation.plateau_end_m,
            "firmware_sensor_calib1": f.firmware_constants[0],
            "firmware_sensor_calib2": f.firmware_constants[1],
        }

    if args.out:
        cal = CalibrationFile(
            meta={
                "method": (
                    "power law magnitude = range_a * d_m^range_b, least squares in log-log; saturated plateau "
                    f"(within {args.plateau_tol:g} of the maximum) and compressed knee excluded automatically"
                    if not args.keep_saturated
                    else "power law, log-log least squares on all points"
                ),
                "source": str(args.sweep),
                "tool": "swarm-fg calibrate range",
            }
        )
        if per_rx:
            cal.robots = {rx: entry(f) for rx, f in per_rx.items()}
            cal.pairs = {k: entry(f) for k, f in per_pair.items()}
            cal.default = entry(pooled) if args.robot is None else None
        elif args.robot is not None:
            cal.robots = {args.robot: entry(pooled)}
        else:
            cal.default = entry(pooled)
        save_calibration(args.out, cal)
    if args.plot:
        from ..calibration.plots import plot_range_fit

        plot = plot_range_fit(pooled, sweep.distance_m, sweep.magnitude, plot, title=f"Range calibration: {args.sweep}")
    if args.push:
        _push(args, per_rx.get(args.robot, pooled))
    if args.json:
        out = pooled.summary()
        if per_rx:
            out["receivers"] = {str(k): f.summary() for k, f in per_rx.items()}
        if per_pair:
            out["pairs"] = [{"receiver": k[0], "transmitter": k[1], **f.summary()} for k, f in per_pair.items()]
        print(json.dumps(out, indent=2))
        return 0
    f = pooled
    print(f"{args.sweep}: {f.n_total} points, fitted {f.n_points} from {f.d_min_m:.3f} to {f.d_max_m:.3f} m")
    print(f"  magnitude = {f.a:.5g} * d_m^{f.b:.4f}   (= {f.a_cm:.5g} * d_cm^{f.b:.4f})")
    print(
        f"  firmware constants: SensorCalib1 = {f.firmware_constants[0]:.5g}, SensorCalib2 = {f.firmware_constants[1]:.5f}"
    )
    sat = f.saturation
    if sat.plateau_end_m is not None:
        print(
            f"  saturated: plateau at {sat.plateau_level:.3g} up to {sat.plateau_end_m:.3f} m ({sat.n_plateau} points)"
            + (f", knee up to {sat.knee_end_m:.3f} m ({sat.n_knee} points)" if sat.knee_end_m else "")
        )
    print(
        f"  residuals: RMS {f.rms_residual:.4g} (magnitude), {f.rms_log_residual * 100:.2f} % (relative), "
        f"range RMS {f.rms_range_error_m * 100:.2f} cm, max {f.max_range_error_m * 100:.2f} cm"
    )
    for rx, g in per_rx.items():
        print(f"  receiver {rx}: A = {g.a:.5g}, B = {g.b:.4f}, valid {g.d_min_m:.2f}-{g.d_max_m:.2f} m")
    for (rx, tx), g in per_pair.items():
        print(f"  pair {rx}<-{tx}: A = {g.a:.5g}, B = {g.b:.4f}, valid {g.d_min_m:.2f}-{g.d_max_m:.2f} m")
    if args.out:
        print(f"  wrote {args.out}")
    if plot:
        print(f"  wrote {plot}")
    if args.push:
        print(f"  pushed SensorCalib1/2 to robot {args.robot} via {args.port}")
    return 0


def _push(args: argparse.Namespace, fit) -> None:
    """Write the fitted law into the robot's EEPROM (SensorCalib1 = A for cm, SensorCalib2 = 1/B)
    through the gateway (dump, change the two fields, SET_CONSTS)."""
    from ..app.gateway import push_sensor_calibration
    from ..core.errors import SwarmFGError

    calib1, calib2 = fit.firmware_constants
    try:
        push_sensor_calibration(args.port, args.protocol, args.robot, float(calib1), float(calib2))
    except SwarmFGError as exc:
        raise SwarmFGError(f"pushing the constants to robot {args.robot} failed: {exc}") from None


def _keep_existing_calibration(path: str, cal):
    """``cal``'s [noise] table on top of what the calibration file at ``path`` already holds (its
    range laws, pairs, default), and a note of what was kept ("" when there was no such file)."""
    import dataclasses

    from ..calibration.files import load_calibration_file
    from ..core.errors import SwarmFGError

    if not Path(path).is_file():
        return cal, ""
    try:
        old = load_calibration_file(path)
    except SwarmFGError:
        return cal, ""  # not a calibration file: the output check decides whether it may be replaced
    kept = [name for name, has in (("robots", old.robots), ("pairs", old.pairs), ("default", old.default)) if has]
    merged = dataclasses.replace(old, noise=cal.noise, meta={**old.meta, "noise": cal.meta})
    return merged, (f" (its {', '.join(kept)} kept)" if kept else "")


def run_noise(args: argparse.Namespace) -> int:
    from ..calibration.files import save_calibration
    from ..calibration.noise import calibrate_noise_run
    from ..core.errors import InputError
    from ..io.log import read_log

    if args.distance is not None and not args.distance > 0:
        raise InputError("--distance must be positive (metres)")
    from ._paths import input_file

    input_file(args.log, "the run log")
    plot = _check_outputs(args, [("the run log", args.log)])
    run = read_log(args.log)
    ps, nc, cal = calibrate_noise_run(
        run, args.observer, args.target, args.distance, args.outlier_above, source=str(args.log)
    )
    rec = {
        k: cal.noise[k]
        for k in ("sigma_range_m", "sigma_range_gaussian_m", "robust", "huber_k", "sigma_bearing_rad")
        if k in cal.noise
    }
    if args.plot:
        from ..calibration.plots import plot_noise_histogram

        plot = plot_noise_histogram(nc, ps.range_m, plot, title=f"Range, robot {ps.observer} seeing {ps.target}")
    kept = ""
    if args.out:
        cal, kept = _keep_existing_calibration(args.out, cal)
        save_calibration(args.out, cal)
    if args.json:
        print(json.dumps({"observer": ps.observer, "target": ps.target, **nc.summary(), "recommended": rec}, indent=2))
        return 0
    print(
        f"{args.log}: robot {ps.observer} seeing {ps.target}, {nc.n_samples} detections, "
        f"true distance {nc.true_distance_m:.3f} m"
    )
    print(
        f"  range: mean {nc.mean_range_m:.3f} m, sigma {nc.sigma_range_all_m * 100:.1f} cm with outliers, "
        f"{nc.sigma_range_robust_m * 100:.1f} cm without ({nc.n_range_outliers} outliers, "
        f"{nc.outlier_fraction * 100:.1f} %), inlier bias {nc.range_bias_m * 100:+.1f} cm"
    )
    if nc.sigma_bearing_rad is not None:
        print(
            f"  bearing ({nc.bearing_reference} reference): sigma {nc.sigma_bearing_rad:.4f} rad "
            f"({math.degrees(nc.sigma_bearing_rad):.2f} deg), {nc.n_bearing_outliers} outliers"
        )
    else:
        print("  bearing: no reference (no ground truth and no odometry for the observer)")
    print(
        f"  recommended: sigma_range_m = {rec['sigma_range_m']:.4f} with the {rec['robust']} kernel at "
        f"huber_k = {rec['huber_k']:.2f} (robust estimator; Huber's minimax k for this outlier share "
        f"{nc.huber_minimax_k:.2f}); sigma_range_m = {rec['sigma_range_gaussian_m']:.4f} for a Gaussian-only filter"
        + (f"; sigma_bearing_rad = {rec['sigma_bearing_rad']:.4f}" if "sigma_bearing_rad" in rec else "")
    )
    if args.out:
        print(f"  wrote {args.out}: its [noise] table{kept}")
    if plot:
        print(f"  wrote {plot}")
    return 0


def run_camera(args: argparse.Namespace) -> int:
    import cv2

    from ..core.progress import progress
    from ..groundtruth.aruco import load_image_gray
    from ..groundtruth.camera import save_camera_calibration
    from ..groundtruth.charuco import calibrate_camera_charuco, parse_board_spec
    from ._paths import input_files

    input_files([("an image", i) for i in args.images])
    _check_outputs_file(args.out, [("an image", i) for i in args.images])
    spec = parse_board_spec(args.board)
    flags = cv2.CALIB_FIX_K3 if args.fix_k3 else 0
    images = ((p, load_image_gray(p)) for p in progress(args.images, total=len(args.images), desc="views"))
    cam, report = calibrate_camera_charuco(images, spec, args.min_corners, flags)
    save_camera_calibration(args.out, cam)
    if args.json:
        print(
            json.dumps(
                {
                    "camera_matrix": cam.camera_matrix.tolist(),
                    "dist_coeffs": cam.dist_coeffs.tolist(),
                    "image_size": [cam.image_width, cam.image_height],
                    **report,
                },
                indent=2,
            )
        )
        return 0
    k = cam.camera_matrix
    print(
        f"{len(report['views_used'])} views used ({len(report['views_skipped'])} skipped), {report['corners']} corners, "
        f"RMS reprojection {report['rms_px']:.3f} px"
    )
    print(
        f"  fx {k[0, 0]:.2f}  fy {k[1, 1]:.2f}  cx {k[0, 2]:.2f}  cy {k[1, 2]:.2f} px; "
        f"dist {', '.join(f'{v:.5f}' for v in cam.dist_coeffs)}"
    )
    print(f"  wrote {args.out}")
    return 0


def run_import_camera(args: argparse.Namespace) -> int:
    from ..groundtruth.camera import import_swarm_thesis_calibration, save_camera_calibration

    w, h = args.size
    from ._paths import input_file

    input_file(args.source, "the source")
    _check_outputs_file(args.out, [("the source", args.source)])
    cam = import_swarm_thesis_calibration(args.source, args.which, image_size=(w, h))
    save_camera_calibration(args.out, cam)
    k = cam.camera_matrix
    # (the .npy files hold one set only: the set named is the one recorded as the source, not --set)
    print(
        f"{cam.meta.get('source', args.source)}: fx {k[0, 0]:.3f} fy {k[1, 1]:.3f} cx {k[0, 2]:.3f} cy {k[1, 2]:.3f} px, "
        f"{w}x{h}; wrote {args.out}"
    )
    return 0
