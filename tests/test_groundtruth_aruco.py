"""ArUco detection on the real marker images, marker maps, camera files, the mocap CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from swarm_fg.cli.main import main
from swarm_fg.core.errors import ConfigError
from swarm_fg.groundtruth.aruco import ArucoMarkerDetector, detect_markers, load_image_gray
from swarm_fg.groundtruth.camera import (
    CameraCalibration,
    import_swarm_thesis_calibration,
    load_camera_calibration,
    save_camera_calibration,
)
from swarm_fg.groundtruth.markers import load_marker_map, marker_map_from_dict, swarm_thesis_marker_map
from swarm_fg.io.log import read_log

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "swarm-thesis"
REPO = Path(__file__).resolve().parents[1]
needs_data = pytest.mark.skipif(not (DATA / "test_marker.jpg").exists(), reason="shared swarm-thesis data not present")

_BOARD_CORNERS = {"left": [(0, 300), (399, 300), (399, 699), (0, 699)],
                  "right": [(600, 300), (999, 300), (999, 699), (600, 699)]}


@needs_data
@pytest.mark.parametrize("name, left_id, right_id", [("test_marker.jpg", 5, 4), ("test_marker_repo_root.jpg", 9, 8)])
def test_printable_boards_touching_the_border(name, left_id, right_id):
    img = load_image_gray(str(DATA / name))
    assert img.shape == (1000, 1000)
    # without a white border OpenCV finds nothing: the markers touch the image edges
    assert ArucoMarkerDetector(pad_px=0, refine="none").detect(img) == []
    dets = {d.id: d for d in detect_markers(img, refine="none")}
    assert set(dets) == {left_id, right_id}
    np.testing.assert_allclose(dets[left_id].corners_px, _BOARD_CORNERS["left"], atol=1e-6)
    np.testing.assert_allclose(dets[right_id].corners_px, _BOARD_CORNERS["right"], atol=1e-6)
    # sub-pixel refinements stay within a pixel of the README's corners
    for refine in ("subpix", "edges"):
        d = {m.id: m for m in detect_markers(img, refine=refine)}
        np.testing.assert_allclose(d[left_id].corners_px, _BOARD_CORNERS["left"], atol=1.0)


@needs_data
def test_ceiling_frame_marker_one():
    img = load_image_gray(str(DATA / "ImageTracking_img0_a1b83be.jpg"))
    assert img.shape == (1080, 1920)
    expected = np.array([(1047, 506), (1048, 539), (1015, 539), (1015, 507)], float)
    d = detect_markers(img, refine="none")
    assert [m.id for m in d] == [1]
    np.testing.assert_allclose(d[0].corners_px, expected, atol=0.5)
    cam = import_swarm_thesis_calibration(DATA / "camera_calib.json")
    d2 = ArucoMarkerDetector(refine="edges", camera_matrix=cam.camera_matrix, dist_coeffs=cam.dist_coeffs).detect(img)
    assert [m.id for m in d2] == [1]
    np.testing.assert_allclose(d2[0].corners_px, expected, atol=1.5)


@needs_data
def test_camera_calibration_import_and_round_trip(tmp_path):
    raw = json.loads((DATA / "camera_calib.json").read_text())
    cam = import_swarm_thesis_calibration(DATA / "camera_calib.json")  # the Controller set
    np.testing.assert_array_equal(cam.camera_matrix, raw["Controller"]["camera_matrix"])
    np.testing.assert_array_equal(cam.dist_coeffs, raw["Controller"]["dist_coeffs_k1_k2_p1_p2_k3"])
    npy = import_swarm_thesis_calibration(DATA / "camera_calib_mtx.npy")
    np.testing.assert_array_equal(npy.camera_matrix, raw["ImageTracking"]["camera_matrix"])
    p = save_camera_calibration(tmp_path / "cam.toml", cam)
    back = load_camera_calibration(p)
    np.testing.assert_array_equal(back.camera_matrix, cam.camera_matrix)  # full float precision
    np.testing.assert_array_equal(back.dist_coeffs, cam.dist_coeffs)
    assert (back.image_width, back.image_height) == (1920, 1080)
    assert "swarm-thesis" in back.meta["method"] and "date" in back.meta
    shipped = load_camera_calibration(REPO / "calibration" / "swarm_thesis_camera.toml")
    np.testing.assert_array_equal(shipped.camera_matrix, cam.camera_matrix)
    with pytest.raises(ConfigError, match="1920x1080"):
        back.check_image_size(640, 480)
    with pytest.raises(ConfigError):
        CameraCalibration(np.eye(3) * -1, np.zeros(5))


def test_marker_maps():
    orig = swarm_thesis_marker_map((2, 4))
    b4 = orig.boards[1]
    assert b4.robot == 4 and b4.marker_ids == (4, 5)
    # the original object points (cm): ID 2i at +x: (1.775, 3.55) ... (8.875, -3.55)
    np.testing.assert_allclose(b4.placement(4).object_points()[:, :2] * 100,
                               [(1.775, 3.55), (8.875, 3.55), (8.875, -3.55), (1.775, -3.55)], atol=1e-9)
    np.testing.assert_allclose(b4.placement(5).object_points()[:, :2] * 100,
                               [(-8.875, 3.55), (-1.775, 3.55), (-1.775, -3.55), (-8.875, -3.55)], atol=1e-9)
    assert b4.heading_offset_rad == pytest.approx(-math.pi / 2)
    shipped = load_marker_map(REPO / "calibration" / "swarm_thesis_markers.toml")
    for a, b in zip(shipped.boards, swarm_thesis_marker_map().boards):
        assert a.robot == b.robot and a.heading_offset_rad == pytest.approx(b.heading_offset_rad)
        for ma, mb in zip(a.markers, b.markers):
            np.testing.assert_allclose(ma.object_points(), mb.object_points(), atol=1e-12)
    single = marker_map_from_dict({"robots": [{"id": 7, "markers": [12], "marker_size_m": 0.05}]})
    assert single.board_of(12).robot == 7 and single.board_of(13) is None
    np.testing.assert_allclose(single.boards[0].markers[0].object_points()[0], [-0.025, 0.025, 0.0])
    with pytest.raises(ConfigError, match="marker 1"):
        marker_map_from_dict({"robots": [{"id": 1, "markers": [0, 1]}, {"id": 2, "markers": [1, 2]}]})
    with pytest.raises(ConfigError):
        marker_map_from_dict({"robots": [{"id": 1, "markers": [0, 1, 2]}]})


@needs_data
def test_mocap_cli_detection_only_and_poses(tmp_path, capsys):
    img0 = str(DATA / "ImageTracking_img0_a1b83be.jpg")
    assert main(["mocap", str(DATA / "test_marker.jpg"), img0, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert [[m["id"] for m in f["markers"]] for f in res["frames"]] == [[4, 5], [1]]
    assert len(res["frames"][1]["markers"][0]["corners"]) == 4 and "pose" not in res["frames"][1]["markers"][0]

    cam = str(REPO / "calibration" / "swarm_thesis_camera.toml")
    mmap = str(REPO / "calibration" / "swarm_thesis_markers.toml")
    out = tmp_path / "gt.mcap"
    assert main(["mocap", img0, "--camera-calib", cam, "--markers", mmap, "--json", "--out", str(out),
                 "--t0", "5"]) == 0
    res = json.loads(capsys.readouterr().out)
    marker = res["frames"][0]["markers"][0]
    # a 7.1 cm marker 33 px wide: about 2.2 m below the camera (README)
    assert 2.1 < marker["pose"]["tvec_m"][2] < 2.3
    robots = res["frames"][0]["robots"]
    assert [r["robot"] for r in robots] == [2]  # markers 0/1 = robot 2
    # marker 0 (board +x) is below marker 1 in the image: board +x = image down = world -y (yaw -90 deg);
    # forward = board -y, so heading = yaw(board x) - 90 deg = 180 deg (README: +x points down)
    assert abs(math.remainder(robots[0]["theta_rad"] - math.pi, 2 * math.pi)) < math.radians(5)
    gt = read_log(out).ground_truth
    assert len(gt) == 1 and gt[0].robot == 2 and gt[0].t == pytest.approx(5.0)
    assert main(["mocap", img0, "--out", str(out)]) == 2  # needs a calibration and a map
