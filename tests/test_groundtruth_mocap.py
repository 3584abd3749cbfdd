"""Motion capture accuracy on synthetic ceiling-camera frames, the world frame, ChArUco calibration."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest

from swarm_fg.cli.main import main
from swarm_fg.groundtruth.camera import CameraCalibration, load_camera_calibration
from swarm_fg.groundtruth.charuco import calibrate_camera_charuco, parse_board_spec, render_charuco_views
from swarm_fg.groundtruth.markers import swarm_thesis_marker_map
from swarm_fg.groundtruth.mocap import Frame, MocapSettings, run_mocap
from swarm_fg.groundtruth.synthetic import BoardInScene, board_pose_level_camera, render_boards

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "swarm-thesis"
needs_data = pytest.mark.skipif(not (DATA / "camera_calib.json").exists(), reason="shared swarm-thesis data not present")

HEIGHT_M = 2.2  # the paper's camera height


def _real_camera() -> CameraCalibration:
    from swarm_fg.groundtruth.camera import import_swarm_thesis_calibration

    return import_swarm_thesis_calibration(DATA / "camera_calib.json")


@functools.lru_cache(maxsize=4)
def _scene(n_frames: int, seed: int, tilt_deg: float = 0.0):
    """Rendered frames shared between tests (rendering 1920x1080 frames is the slow part)."""
    return _scene_frames(_real_camera(), n_frames, np.random.default_rng(seed), tilt_rad=math.radians(tilt_deg))


def _scene_frames(cam, n_frames, rng, robots=(2, 3, 4, 5, 6), tilt_rad=0.0):
    mm = swarm_thesis_marker_map(robots)
    truth, frames = {}, []
    for f in range(n_frames):
        scene = []
        placed: list[tuple[float, float]] = []
        for b in mm.boards:
            while True:  # robots do not overlap: centres at least 25 cm apart
                x, y = rng.uniform(-0.9, 0.9), rng.uniform(-0.45, 0.45)
                if all(math.hypot(x - px, y - py) > 0.25 for px, py in placed):
                    break
            placed.append((x, y))
            th = rng.uniform(-math.pi, math.pi)
            truth[(f, b.robot)] = (x, y, th)
            R, t = board_pose_level_camera(x, y, th, b, HEIGHT_M, tilt_rad)
            scene.append(BoardInScene(b, R, t))
        img = render_boards(cam, 1920, 1080, scene, rng=rng, blur_sigma_px=0.8, noise_sigma=3.0)
        frames.append(Frame(t=f / 30.0, index=f, image=img, name=f"synthetic{f}"))
    return mm, truth, frames


def _errors(result, truth):
    pos, head = [], []
    for g in result.ground_truth:
        x, y, th = truth[(round(g.t * 30.0), g.robot)]
        pos.append(math.hypot(g.x_m - x, g.y_m - y))
        head.append(abs(math.remainder(g.theta_rad - th, 2 * math.pi)))
    return np.array(pos), np.array(head)


@needs_data
def test_synthetic_ceiling_frames_pose_accuracy():
    cam = _real_camera()
    mm, truth, frames = _scene(3, 2024)
    results = {}
    for plane in ("fit", "level"):
        res = run_mocap(frames, cam, mm, MocapSettings(plane=plane))
        assert len(res.ground_truth) == 15  # every board of every frame
        # scene seeds 2024, 1-4: plane height within 0.1-2.4 mm of the truth
        assert res.plane.height_m == pytest.approx(HEIGHT_M, abs=0.003)
        pos, head = _errors(res, truth)
        results[plane] = (pos.max(), np.degrees(head.max()))
        # this scene (seed 2024): worst position 0.88 mm (fit) / 0.39 mm (level), heading 0.134 / 0.144 deg;
        # over seeds 1-4 the fit's worst is 1.87 mm, the level's 0.38 mm, headings 0.10-0.14 deg
        limit_m = 0.0015 if plane == "fit" else 0.0006
        assert pos.max() < limit_m, f"{plane}: position error {pos.max() * 1000:.2f} mm"
        assert np.degrees(head.max()) < 0.22, f"{plane}: heading error {np.degrees(head.max()):.3f} deg"
    # the original corner finder alone (contour corners, ~0.5 px inward) is measurably worse
    coarse = run_mocap(frames, cam, mm, MocapSettings(plane="level", corner_refinement="none"))
    assert _errors(coarse, truth)[1].max() > 2 * math.radians(results["level"][1])


@needs_data
def test_tilted_camera_needs_the_fitted_plane():
    cam = _real_camera()
    mm, truth, frames = _scene(3, 1, 3.0)
    res = run_mocap(frames, cam, mm, MocapSettings(plane="fit"))
    # scene seed 1: tilt 3.009 deg, worst position 0.48 mm, heading 0.133 deg; level plane 8.6 mm
    # (seeds 2, 3: tilt 2.64 / 3.10 deg, 1.71 / 1.01 mm, 0.12 / 0.07 deg; level 8.0 / 11.8 mm)
    assert res.plane.tilt_deg() == pytest.approx(3.0, abs=0.05)
    pos, head = _errors(res, truth)
    assert pos.max() < 0.0008 and np.degrees(head.max()) < 0.2
    level = run_mocap(frames, cam, mm, MocapSettings(plane="level"))
    assert _errors(level, truth)[0].max() > 8 * pos.max()  # assuming a level camera costs accuracy


@needs_data
def test_live_tracker_and_video_cli(tmp_path, capsys):
    import cv2

    from swarm_fg.groundtruth.mocap import MocapTracker
    from swarm_fg.io.log import read_log

    cam = _real_camera()
    mm, truth, frames = _scene(3, 2024)
    tracker = MocapTracker(cam, mm)
    causal = [g for f in frames for g in tracker.process(f)]
    assert len(causal) == 15
    # causal poses use only the frames seen so far; still at the millimetre level
    pos = [math.hypot(g.x_m - truth[(round(g.t * 30), g.robot)][0], g.y_m - truth[(round(g.t * 30), g.robot)][1])
           for g in causal]
    assert max(pos) < 0.001  # seed 2024: 0.67 mm (seeds 1-4: 0.38-1.31 mm)
    # the same frames as a video file through the CLI; times from the video's frame rate
    video = tmp_path / "run.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (1920, 1080), False)
    for f in frames:
        w.write(f.image)
    w.release()
    from swarm_fg.groundtruth.camera import save_camera_calibration

    cam_toml = save_camera_calibration(tmp_path / "cam.toml", cam)
    out = tmp_path / "gt.mcap"
    markers = Path(__file__).resolve().parents[1] / "calibration" / "swarm_thesis_markers.toml"
    assert main(["mocap", "--video", str(video), "--camera-calib", str(cam_toml), "--markers", str(markers),
                 "--out", str(out)]) == 0
    assert "floor plane" in capsys.readouterr().out
    gt = read_log(out).ground_truth
    assert len(gt) == 15 and sorted({round(g.t * 30) for g in gt}) == [0, 1, 2]
    errs = [math.hypot(g.x_m - truth[(round(g.t * 30), g.robot)][0], g.y_m - truth[(round(g.t * 30), g.robot)][1])
            for g in gt]
    assert max(errs) < 0.0015  # MJPG compression included: 0.97 mm


@needs_data
def test_world_frame_is_image_right_and_up_with_ccw_headings():
    cam = _real_camera()
    mm = swarm_thesis_marker_map((2,))
    board = mm.boards[0]
    # robot at world (+0.5, +0.3) facing world +y (theta = +90 deg)
    R, t = board_pose_level_camera(0.5, 0.3, math.pi / 2, board, HEIGHT_M)
    img = render_boards(cam, 1920, 1080, [BoardInScene(board, R, t)], noise_sigma=0.0)
    from swarm_fg.groundtruth.aruco import detect_markers

    dets = {d.id: d.corners_px.mean(axis=0) for d in detect_markers(img)}
    cx, cy = cam.camera_matrix[0, 2], cam.camera_matrix[1, 2]
    centre = (dets[0] + dets[1]) / 2
    assert centre[0] > cx and centre[1] < cy  # world +x = image right, world +y = image up
    # facing world +y (image up): board -y is image up, so board +x (marker 0) is image LEFT of marker 1
    assert dets[0][0] < dets[1][0]
    res = run_mocap([Frame(0.0, 0, img)], cam, mm, MocapSettings(plane="level", height_m=HEIGHT_M))
    g = res.ground_truth[0]
    assert (g.x_m, g.y_m) == (pytest.approx(0.5, abs=2e-3), pytest.approx(0.3, abs=2e-3))
    assert g.theta_rad == pytest.approx(math.pi / 2, abs=math.radians(0.5))


def test_charuco_calibration_recovers_intrinsics(tmp_path, capsys):
    spec = parse_board_spec("5x7:0.033:0.0165:DICT_6X6_250")
    K = np.array([[600.0, 0.0, 322.0], [0.0, 605.0, 238.0], [0.0, 0.0, 1.0]])
    truth = CameraCalibration(K, np.array([-0.12, 0.05, 0.001, -0.0005, 0.0]), 640, 480)
    rng = np.random.default_rng(3)
    poses = []
    import cv2

    for _ in range(8):
        R, _ = cv2.Rodrigues(rng.normal(0.0, 0.35, 3))
        t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.3, 0.42)])
        poses.append((R, t - R @ np.array([0.0825, 0.1155, 0.0])))
    views = render_charuco_views(spec, truth, 640, 480, poses, rng)
    cam, report = calibrate_camera_charuco([(str(i), v) for i, v in enumerate(views)], spec, flags=cv2.CALIB_FIX_K3)
    assert len(report["views_used"]) == 8 and report["rms_px"] < 0.5
    assert cam.camera_matrix[0, 0] == pytest.approx(600.0, rel=0.01)
    assert cam.camera_matrix[1, 1] == pytest.approx(605.0, rel=0.01)
    assert cam.camera_matrix[0, 2] == pytest.approx(322.0, abs=4.0)
    assert cam.camera_matrix[1, 2] == pytest.approx(238.0, abs=4.0)
    assert cam.dist_coeffs[0] == pytest.approx(-0.12, abs=0.03)
    # the CLI on the same views written as files
    paths = []
    for i, v in enumerate(views):
        paths.append(str(tmp_path / f"v{i}.png"))
        cv2.imwrite(paths[-1], v)
    out = tmp_path / "cam.toml"
    assert main(["calibrate", "camera", *paths, "--out", str(out), "--fix-k3"]) == 0
    assert "views used" in capsys.readouterr().out
    back = load_camera_calibration(out)
    np.testing.assert_allclose(back.camera_matrix, cam.camera_matrix, rtol=1e-9)
    assert (back.image_width, back.image_height) == (640, 480) and "ChArUco" in back.meta["method"]
    assert main(["calibrate", "camera", paths[0], "--out", str(out)]) == 4  # one view: CalibrationError


@pytest.mark.parametrize(
    "edit, says",
    [
        ({"marker_size_m": "7.1cm"}, "marker_size_m"),
        ({"marker_size_m": 7.1}, "marker_size_m"),  # centimetres typed as metres
        ({"heading_offset_rad": -90}, "heading_offset_rad"),  # degrees typed as radians
        ({"robots": "x"}, "robots"),
        ({"robot": {"center_offset_m": 3}}, "center_offset_m"),
        ({"robot": {"center_offset_m": [0.0]}}, "center_offset_m"),
        ({"robot": {"gap_m": -0.5}}, "gap_m"),
        ({"robot": {"marker_size_m": True}}, "marker_size_m"),
    ],
)
def test_a_hand_edited_marker_map_with_a_wrong_type_or_unit_is_a_one_line_error(tmp_path, capsys, edit, says):
    import tomllib

    import tomlkit

    src = Path(__file__).resolve().parents[1] / "calibration" / "swarm_thesis_markers.toml"
    doc = tomllib.loads(src.read_text())
    for k, v in edit.items():
        if k == "robot":
            doc["robots"][0].update(v)
        else:
            doc[k] = v
    bad = tmp_path / "map.toml"
    bad.write_text(tomlkit.dumps(doc))
    from swarm_fg.core.errors import ConfigError
    from swarm_fg.groundtruth.markers import load_marker_map

    with pytest.raises(ConfigError, match=says):
        load_marker_map(bad)
    img = tmp_path / "f.png"
    import cv2

    cv2.imwrite(str(img), np.zeros((48, 64), np.uint8))
    assert main(["mocap", str(img), "--markers", str(bad)]) != 0
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_mocap_out_refuses_to_write_a_log_without_a_pose(tmp_path, capsys):
    import cv2

    from swarm_fg.groundtruth.camera import save_camera_calibration

    cam_toml = save_camera_calibration(tmp_path / "cam.toml", _real_camera() if DATA.exists() else _synthetic_camera())
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((1080, 1920), 200, np.uint8))
    markers = Path(__file__).resolve().parents[1] / "calibration" / "swarm_thesis_markers.toml"
    out = tmp_path / "gt.mcap"
    assert main(["mocap", str(blank), "--camera-calib", str(cam_toml), "--markers", str(markers), "--out", str(out)]) != 0
    assert "no robot pose" in capsys.readouterr().err and not out.exists()


def _synthetic_camera() -> CameraCalibration:
    return CameraCalibration(np.array([[1400.0, 0, 960], [0, 1400.0, 540], [0, 0, 1]]), np.zeros(5), 1920, 1080)


def test_views_that_leave_the_intrinsics_free_are_refused_and_camera_sizes_are_checked(tmp_path):
    from swarm_fg.core.errors import CalibrationError, ConfigError
    from swarm_fg.groundtruth.camera import save_camera_calibration

    spec = parse_board_spec("5x7:0.033:0.0165:DICT_6X6_250")
    truth = CameraCalibration(np.array([[600.0, 0, 322], [0, 605.0, 238], [0, 0, 1]]), np.zeros(5), 640, 480)
    frontal = (np.eye(3), np.array([-0.0825, -0.1155, 0.35]))
    (view,) = render_charuco_views(spec, truth, 640, 480, [frontal], np.random.default_rng(1))
    with pytest.raises(CalibrationError, match="not a camera"):
        calibrate_camera_charuco([(f"v{i}", view) for i in range(3)], spec)  # one frontal view three times
    cam = _synthetic_camera()
    path = save_camera_calibration(tmp_path / "cam.toml", cam)
    text = path.read_text()
    for bad in (text.replace("image_width = 1920", 'image_width = "1920"'),
                "\n".join(x for x in text.splitlines() if not x.startswith("image_height"))):
        path.write_text(bad)
        with pytest.raises(ConfigError, match="image_width and image_height"):
            load_camera_calibration(path)
