"""The live view's scene description: ellipses, rays, alignment of truth and other methods."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from swarm_fg.core.events import Detection, GroundTruth, Landmark, RobotInfo, RunConfig
from swarm_fg.core.live_update import LiveUpdate
from swarm_fg.viz.scene import OUTLIER_COLOR, ROBOT_PALETTE, UNKNOWN_TARGET_COLOR, build_scene, covariance_ellipse

CONFIG = RunConfig(robots=tuple(RobotInfo(i, wheel_base_m=0.1) for i in (3, 5, 7)))


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def test_covariance_ellipse_matches_eigendecomposition():
    rng = np.random.default_rng(4)
    for _ in range(200):
        a = rng.normal(size=(2, 2))
        cov = a @ a.T
        major, minor, angle = covariance_ellipse(cov, sigma_scale=2.0)
        w, v = np.linalg.eigh(cov)
        assert major == pytest.approx(2.0 * math.sqrt(w[1]), rel=1e-9)
        assert minor == pytest.approx(2.0 * math.sqrt(max(w[0], 0.0)), rel=1e-7, abs=1e-12)
        assert abs(abs(np.array([math.cos(angle), math.sin(angle)]) @ v[:, 1]) - 1.0) < 1e-9
        assert -math.pi / 2 < angle <= math.pi / 2


def test_covariance_ellipse_known_cases():
    # axis-aligned: sigma_x = 0.3, sigma_y = 0.1 -> 2-sigma semi-axes 0.6 and 0.2 along x
    assert covariance_ellipse(np.diag([0.09, 0.01])) == pytest.approx((0.6, 0.2, 0.0))
    # the same ellipse rotated by 30 degrees
    r = _rot(math.radians(30))
    major, minor, angle = covariance_ellipse(r @ np.diag([0.09, 0.01]) @ r.T, sigma_scale=1.0)
    assert (major, minor, angle) == pytest.approx((0.3, 0.1, math.radians(30)))
    # a circle has no preferred axis; numerical noise below zero is clipped
    assert covariance_ellipse(np.eye(2) * 0.04) == pytest.approx((0.4, 0.4, 0.0))
    assert covariance_ellipse(np.array([[1e-4, 0.0], [0.0, -1e-18]]))[1] == 0.0


def test_ellipse_outline_lies_on_the_two_sigma_contour():
    cov3 = np.array([[0.02, 0.006, 0.0], [0.006, 0.01, 0.0], [0.0, 0.0, 0.05]])
    up = LiveUpdate(1.0, {3: np.array([0.4, -0.2, 1.0])}, {3: cov3})
    (e,) = build_scene(up, CONFIG).ellipses
    pts = e.outline(64) - np.array([0.4, -0.2])
    mahal_sq = np.einsum("ni,ij,nj->n", pts, np.linalg.inv(cov3[:2, :2]), pts)
    assert np.allclose(mahal_sq, 4.0)


def test_rays_start_at_the_observer_and_follow_the_measurement():
    poses = {3: np.array([1.0, 2.0, math.pi / 2]), 5: np.array([0.0, 0.0, 0.0])}
    dets = ((3, Detection(0.9, 0.5, math.pi / 2, 5)),   # observer faces +y; bearing +90 deg -> world -x
            (5, Detection(0.95, 2.0, 0.0, 3)),
            (7, Detection(0.97, 1.0, 0.0, 3)),           # observer 7 has no pose yet: not drawn
            (5, Detection(0.99, 0.3, -math.pi / 2, None)))
    up = LiveUpdate(1.0, poses, detections=dets, outliers=(False, True, False, False))
    rays = build_scene(up, CONFIG).rays
    assert len(rays) == 3
    assert (rays[0].x0_m, rays[0].y0_m) == (1.0, 2.0)
    assert (rays[0].x1_m, rays[0].y1_m) == pytest.approx((0.5, 2.0))
    assert not rays[0].outlier and rays[0].color[:3] == ROBOT_PALETTE[0][:3]  # robot 3 is first in the registry
    assert rays[1].outlier and rays[1].color == OUTLIER_COLOR
    assert (rays[1].x1_m, rays[1].y1_m) == pytest.approx((2.0, 0.0))
    assert rays[2].target is None and rays[2].color == UNKNOWN_TARGET_COLOR
    assert (rays[2].x1_m, rays[2].y1_m) == pytest.approx((0.0, -0.3))
    assert [r.t for r in rays] == [0.9, 0.95, 0.99]


def test_robots_are_coloured_by_registry_and_sized_by_wheel_base():
    poses = {7: np.zeros(3), 3: np.ones(3)}
    s = build_scene(LiveUpdate(0.0, poses), CONFIG)
    assert [g.robot for g in s.robots] == [3, 7]
    assert s.robots[0].color[:3] == ROBOT_PALETTE[0][:3] and s.robots[1].color[:3] == ROBOT_PALETTE[2][:3]
    assert all(g.radius_m == pytest.approx(0.055) for g in s.robots)
    assert build_scene(LiveUpdate(0.0, poses), CONFIG, body_radius_m=0.2).robots[0].radius_m == 0.2


def test_truth_and_other_methods_are_aligned_onto_the_estimate():
    rng = np.random.default_rng(7)
    est = {rid: np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)]) for rid in (3, 5, 7)}
    # truth and a second method: the same shape in another frame (rotated by 0.7 rad, shifted)
    angle, shift = 0.7, np.array([3.0, -2.0])
    moved = {rid: np.array([*(_rot(angle) @ p[:2] + shift), p[2] + angle]) for rid, p in est.items()}
    truth = {rid: GroundTruth(1.0, rid, *p) for rid, p in moved.items()}
    up = LiveUpdate(1.0, est, truth=truth)
    other = LiveUpdate(1.0, moved, method="ukf")
    s = build_scene(up, CONFIG, others=[other])
    assert s.status["truth_mean_error_m"] == pytest.approx(0.0, abs=1e-12)
    for group in (s.truth, s.others):
        for g in group:
            assert (g.x_m, g.y_m) == pytest.approx(tuple(est[g.robot][:2]), abs=1e-12)
            assert math.remainder(g.theta_rad - est[g.robot][2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert {g.method for g in s.others} == {"ukf"} and all(g.kind == "other" for g in s.others)
    # without alignment the truth stays where the mocap put it
    raw = build_scene(up, CONFIG, align=False)
    assert (raw.truth[0].x_m, raw.truth[0].y_m) == pytest.approx(tuple(moved[3][:2]))
    assert "truth_mean_error_m" not in raw.status


def test_truth_is_not_aligned_when_anchors_fix_the_frame():
    cfg = RunConfig(robots=CONFIG.robots, landmarks=(Landmark(99, 1.0, 1.0),))
    up = LiveUpdate(0.0, {3: np.zeros(3), 5: np.array([1.0, 0.0, 0.0])},
                    truth={3: GroundTruth(0.0, 3, 0.5, 0.0, 0.0), 5: GroundTruth(0.0, 5, 1.5, 0.0, 0.0)})
    s = build_scene(up, cfg)
    assert [g.x_m for g in s.truth] == [0.5, 1.5]
    assert [(lm.id, lm.x_m, lm.y_m) for lm in s.landmarks] == [(99, 1.0, 1.0)]


def test_bounds_enclose_everything():
    up = LiveUpdate(0.0, {3: np.array([2.0, -1.0, 0.0])}, {3: np.diag([0.01, 0.01, 0.01])},
                    detections=((3, Detection(0.0, 1.0, 0.0, 5)),))
    xmin, xmax, ymin, ymax = build_scene(up, CONFIG).bounds(margin_m=0.0)
    assert xmin == pytest.approx(2.0 - 0.2) and xmax == pytest.approx(3.0)
    assert ymin == pytest.approx(-1.2) and ymax == pytest.approx(-0.8)
    assert build_scene(LiveUpdate(0.0, {}), CONFIG).bounds() == (-0.5, 0.5, -0.5, 0.5)


def test_scene_module_imports_neither_matplotlib_nor_foxglove():
    code = ("import sys, swarm_fg.viz.scene, swarm_fg.viz.foxglove_stream, swarm_fg.viz.live_plot; "
            "print(sorted(m for m in ('matplotlib', 'foxglove', 'cv2', 'serial') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
