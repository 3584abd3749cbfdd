"""``swarm-fg mocap``: ArUco ceiling-camera motion capture -> ground-truth poses (GT.mcap).

Sources: image files (in the order given, ``t = t0 + i / fps``), ``--video FILE`` (its own fps)
or ``--camera N`` (live, host clock). Without a camera calibration only the markers are
detected (``--json`` prints ids and pixel corners); with ``--camera-calib`` each marker's
pose is added, and with ``--markers MAP.toml`` every robot's world pose (x right / y up in the
image for a camera looking straight down, CCW headings; see swarm_fg.groundtruth.pose).
"""

from __future__ import annotations

import argparse
import json

from . import _paths

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    from ..core.validate import MAX_DURATION_S
    from . import _values as v

    p = sub.add_parser(
        "mocap",
        help="ArUco motion capture from images, a video or a camera",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("images", nargs="*", help="image files (frames in this order)")
    src = p.add_mutually_exclusive_group()
    src.add_argument(
        "--camera", type=v.non_negative_int(255), default=None, metavar="N", help="live camera index (cv2.VideoCapture)"
    )
    src.add_argument("--video", default=None, metavar="FILE", help="video file")
    p.add_argument(
        "--camera-calib",
        default=None,
        metavar="CAM.toml",
        help="camera calibration (swarm-fg calibrate camera / import-camera)",
    )
    p.add_argument(
        "--markers",
        default=None,
        metavar="MAP.toml",
        help="marker map: which markers each robot carries (e.g. calibration/swarm_thesis_markers.toml)",
    )
    p.add_argument("--out", default=None, metavar="GT.mcap", help="write GroundTruth events to this log")
    p.add_argument("--json", action="store_true", help="print detections (and poses) per frame as JSON")
    p.add_argument(
        "--dictionary", default=None, help="ArUco dictionary when no marker map is given (default DICT_6X6_250)"
    )
    p.add_argument(
        "--marker-size",
        type=v.positive_float(100.0),
        default=0.071,
        help="marker side (m) for per-marker poses without a map (default 0.071, the original print)",
    )
    p.add_argument(
        "--fps",
        type=v.positive_float(1e6),
        default=None,
        help="frame rate for time stamps (images: default 1; video: its own)",
    )
    p.add_argument(
        "--t0", type=v.float_in(-1e12, 1e12), default=0.0, help="time of the first image/video frame, s (default 0)"
    )
    p.add_argument(
        "--plane",
        choices=("fit", "level"),
        default="fit",
        help="floor plane: fitted to the boards (default) or perpendicular to the optical axis",
    )
    p.add_argument(
        "--height-m",
        type=v.positive_float(1000.0),
        default=None,
        help="known camera height above the board plane, m (implies --plane level)",
    )
    p.add_argument(
        "--refine",
        choices=("edges", "subpix", "contour", "none"),
        default="edges",
        help="corner refinement (default edges: sub-pixel edge lines)",
    )
    p.add_argument(
        "--frames", type=v.positive_int(10**9), default=None, help="stop after this many frames (video/camera)"
    )
    p.add_argument(
        "--duration", type=v.positive_float(MAX_DURATION_S), default=None, help="stop after this many seconds (camera)"
    )
    _paths.add_force_argument(p)
    p.set_defaults(func=run)


def _frames(args):
    from ..core.errors import InputError
    from ..groundtruth.mocap import camera_frames, image_frames, video_frames

    if args.camera is not None:
        if args.images:
            raise InputError("give either image files or --camera, not both")
        return camera_frames(args.camera, args.frames, args.duration)
    if args.video is not None:
        if args.images:
            raise InputError("give either image files or --video, not both")
        return video_frames(args.video, args.fps, args.t0, args.frames)
    if not args.images:
        raise InputError("no input: give image files, --video FILE or --camera N")
    return image_frames(args.images, 1.0 if args.fps is None else args.fps, args.t0)


def _check_args(args: argparse.Namespace) -> None:
    """Refuse non-positive sizes, rates and limits, and an --out that names an input."""
    import math

    from ..core.errors import InputError
    from ._paths import check_distinct, input_files, output_file

    input_files([("an image", i) for i in args.images])
    input_files([("--video", args.video), ("--camera-calib", args.camera_calib), ("--markers", args.markers)])
    for flag, value in (
        ("--marker-size", args.marker_size),
        ("--fps", args.fps),
        ("--height-m", args.height_m),
        ("--frames", args.frames),
        ("--duration", args.duration),
    ):
        if value is not None and not (value > 0 and math.isfinite(value)):
            raise InputError(f"{flag} must be a positive number, got {value:g}")
    if args.out:
        output_file(args.out, "--out")
        inputs = [("an image", i) for i in args.images]
        inputs += [("--video", args.video), ("--camera-calib", args.camera_calib), ("--markers", args.markers)]
        check_distinct(inputs, [("--out", args.out)])
        output_file(args.out, "--out", kind="mcap")


def run(args: argparse.Namespace) -> int:
    from ._extras import require

    require("cv2")  # the camera extra, before any argument is looked at
    from ..core.errors import InputError
    from ..core.events import RobotInfo, RunConfig
    from ..groundtruth.aruco import ArucoMarkerDetector
    from ..groundtruth.camera import load_camera_calibration
    from ..groundtruth.markers import load_marker_map
    from ..groundtruth.mocap import MocapSettings, MocapTracker
    from ..groundtruth.pose import marker_pose, observations_to_ground_truth
    from ..io.log import LogWriter

    _check_args(args)
    camera = load_camera_calibration(args.camera_calib) if args.camera_calib else None
    mmap = load_marker_map(args.markers) if args.markers else None
    if args.out and (camera is None or mmap is None):
        raise InputError("--out needs --camera-calib CAM.toml and --markers MAP.toml")
    if not args.json and not args.out:
        raise InputError("nothing to do: give --out GT.mcap and/or --json")
    settings = MocapSettings(
        plane="level" if args.height_m is not None else args.plane,
        height_m=args.height_m,
        corner_refinement=args.refine,
    )
    dictionary = args.dictionary or (mmap.dictionary if mmap else "DICT_6X6_250")
    frames = _frames(args)
    live = args.camera is not None

    per_frame: list[dict] = []
    gt_all = []
    tracker = MocapTracker(camera, mmap, settings) if camera is not None and mmap is not None else None
    detector = (
        tracker.detector
        if tracker
        else ArucoMarkerDetector(
            dictionary,
            settings.pad_px,
            args.refine,
            camera.camera_matrix if camera else None,
            camera.dist_coeffs if camera else None,
        )
    )
    writer = None
    if args.out and live:
        cfg = RunConfig(
            robots=tuple(RobotInfo(r) for r in mmap.robot_ids),
            source="mocap",
            params={"camera_calib": args.camera_calib, "markers": args.markers, "plane": settings.plane},
        )
        writer = LogWriter(args.out, cfg)
    try:
        for f in frames:
            if tracker is not None:
                dets, obs = tracker.observe(f)
                if live:
                    tracker.plane = tracker.current_plane()
                    gts = observations_to_ground_truth(obs, mmap, tracker.plane, camera) if tracker.plane else []
                    gt_all.extend(gts)
                    if writer is not None:
                        writer.write_all(gts)
            else:
                if camera is not None:
                    camera.check_image_size(f.image.shape[1], f.image.shape[0])
                dets = detector.detect(f.image)
            if args.json:
                markers = []
                for d in dets:
                    m = d.to_dict()
                    if camera is not None:
                        size = args.marker_size
                        board = mmap.board_of(d.id) if mmap else None
                        if board is not None:
                            size = board.placement(d.id).size_m
                        rv, tv, rms = marker_pose(d, size, camera)
                        m["pose"] = {
                            "rvec": rv.tolist(),
                            "tvec_m": tv.tolist(),
                            "size_m": size,
                            "reprojection_rms_px": rms,
                        }
                    markers.append(m)
                per_frame.append({"image": f.name, "t": f.t, "index": f.index, "markers": markers})
    finally:
        if writer is not None:
            writer.close()

    result = None
    if tracker is not None and not live:
        tracker.plane = tracker.current_plane()
        gt_all = (
            observations_to_ground_truth(tracker.observations, mmap, tracker.plane, camera) if tracker.plane else []
        )
        if args.out and not gt_all:
            why = "no floor plane was found" if not tracker.plane else "no robot's board was seen"
            raise InputError(
                f"no robot pose in {len(tracker.observations)} observations ({why}): {args.out} not written"
            )
        if args.out:
            cfg = RunConfig(
                robots=tuple(RobotInfo(r) for r in mmap.robot_ids),
                source="mocap",
                params={
                    "camera_calib": args.camera_calib,
                    "markers": args.markers,
                    "plane": tracker.plane.to_dict() if tracker.plane else None,
                },
            )
            with LogWriter(args.out, cfg) as w:
                w.write_all(gt_all)
    if tracker is not None:
        result = tracker.result(gt_all)
    if args.json:
        by_frame: dict[float, list] = {}
        for g in gt_all:
            by_frame.setdefault(g.t, []).append(
                {"robot": g.robot, "x_m": g.x_m, "y_m": g.y_m, "theta_rad": g.theta_rad}
            )
        for fr in per_frame:
            if tracker is not None:
                fr["robots"] = by_frame.get(fr["t"], [])
        out = {"frames": per_frame}
        if result is not None:
            out["summary"] = result.summary()
        print(json.dumps(out, indent=2))
        return 0
    s = result.summary()
    print(
        f"{s['frames']} frames, {s['frames_with_boards']} with boards, {s['poses']} poses; per robot "
        f"{s['detections_per_robot']}" + (f"; unknown markers {s['unknown_markers']}" if s["unknown_markers"] else "")
    )
    if result.plane is not None:
        pl = result.plane
        print(
            f"  floor plane ({pl.method}): camera {pl.height_m:.3f} m above it, tilt {pl.tilt_deg():.2f} deg, "
            f"board RMS off-plane {pl.rms_m * 1000:.1f} mm"
        )
    print(f"  wrote {args.out}")
    return 0
