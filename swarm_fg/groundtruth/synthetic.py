"""Synthetic camera images of ArUco boards at known poses (for tests and benchmarks).

Each pixel is rendered exactly through the camera model: its ``supersample`` x ``supersample``
sub-pixel positions are undistorted (``cv2.undistortPoints`` with 50 iterations, converged to
1e-12 px within 700 px of the principal point for the original camera), their rays are
intersected with the board plane, and the board is evaluated analytically there (white paper,
black marker cells from the dictionary), so the image carries the camera's real distortion
without resampling a texture. Then Gaussian blur (optics/motion) and Gaussian
pixel noise are applied. Floors are a grey, lightly textured background.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .aruco import dictionary_id
from .camera import CameraCalibration
from .markers import RobotBoard

__all__ = ["BoardInScene", "render_boards", "board_pose_level_camera"]


@dataclass(frozen=True)
class BoardInScene:
    """A board placed in the camera frame."""

    board: RobotBoard
    R_cam_board: np.ndarray  #: (3, 3)
    t_cam_board: np.ndarray  #: (3,) m


def board_pose_level_camera(
    x_m: float, y_m: float, theta_rad: float, board: RobotBoard, height_m: float, tilt_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame pose ``(R_cam_board, t_cam_board)`` of ``board`` for a robot at world
    (x, y, theta) (the world frame of :mod:`swarm_fg.groundtruth.pose`), under a camera
    ``height_m`` above the floor, looking down and pitched by ``tilt_rad`` about its own x axis
    (0 = straight down: world x = image right, y = image up). The world origin is where the
    optical axis meets the floor, as in ``GroundPlane``."""
    ct, st = math.cos(tilt_rad), math.sin(tilt_rad)
    R_c_f = np.array([[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]]) @ np.diag([1.0, -1.0, -1.0])
    cam_f = np.array([0.0, 0.0, height_m])
    axis_f = R_c_f[2, :]  # optical axis in floor coordinates
    origin_f = cam_f + (height_m / -axis_f[2]) * axis_f
    psi = theta_rad - board.heading_offset_rad
    c, s = math.cos(psi), math.sin(psi)
    R_f_b = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ox, oy = board.center_offset_m
    ch, sh = math.cos(theta_rad), math.sin(theta_rad)
    # board origin = robot centre minus the centre offset (robot frame)
    bx, by = x_m - (ch * ox - sh * oy), y_m - (sh * ox + ch * oy)
    p_f = np.array([bx + origin_f[0], by + origin_f[1], 0.0])
    return R_c_f @ R_f_b, R_c_f @ (p_f - cam_f)


def _marker_bits(dictionary: str, marker_id: int) -> np.ndarray:
    import cv2

    d = cv2.aruco.getPredefinedDictionary(dictionary_id(dictionary))
    n = d.markerSize + 2
    img = cv2.aruco.generateImageMarker(d, marker_id, n, borderBits=1)
    return (img > 127).astype(np.float64)  # (n, n), 1 = white, row 0 = marker top


def render_boards(
    camera: CameraCalibration,
    width: int,
    height: int,
    scene: Sequence[BoardInScene],
    dictionary: str = "DICT_6X6_250",
    *,
    paper_margin_m: float = 0.01,
    supersample: int = 4,
    blur_sigma_px: float = 0.7,
    noise_sigma: float = 2.0,
    black: float = 25.0,
    white: float = 225.0,
    floor: float = 110.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """An 8-bit grey (height, width) image of the boards in ``scene`` seen by ``camera``."""
    import cv2

    rng = rng if rng is not None else np.random.default_rng(0)
    K, dist = camera.camera_matrix, camera.dist_coeffs
    bg = rng.normal(0.0, 1.0, (height // 16 + 2, width // 16 + 2))
    img = floor + 12.0 * cv2.resize(bg, (width, height), interpolation=cv2.INTER_CUBIC)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    S = int(supersample)
    offs = (np.arange(S) + 0.5) / S - 0.5
    for item in scene:
        b, R, t = item.board, np.asarray(item.R_cam_board, float), np.asarray(item.t_cam_board, float)
        corners = np.concatenate([m.object_points() for m in b.markers])[:, :2]
        lo, hi = corners.min(axis=0) - paper_margin_m, corners.max(axis=0) + paper_margin_m
        edge = np.linspace(0.0, 1.0, 9)
        outline = np.array(
            [[lo[0] + (hi[0] - lo[0]) * a, lo[1] + (hi[1] - lo[1]) * c] for a in edge for c in (0, 1)]
            + [[lo[0] + (hi[0] - lo[0]) * c, lo[1] + (hi[1] - lo[1]) * a] for a in edge for c in (0, 1)]
        )
        proj, _ = cv2.projectPoints(
            np.column_stack([outline, np.zeros(len(outline))]), cv2.Rodrigues(R)[0], t.reshape(3, 1), K, dist
        )
        proj = proj.reshape(-1, 2)
        x0, y0 = np.floor(proj.min(axis=0)).astype(int) - 3
        x1, y1 = np.ceil(proj.max(axis=0)).astype(int) + 3
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width - 1), min(y1, height - 1)
        if x1 <= x0 or y1 <= y0:
            continue
        us = (np.arange(x0, x1 + 1)[:, None] + offs[None, :]).ravel()
        vs = (np.arange(y0, y1 + 1)[:, None] + offs[None, :]).ravel()
        uu, vv = np.meshgrid(us, vs)
        pts = np.column_stack([uu.ravel(), vv.ravel()]).reshape(-1, 1, 2)
        norm = cv2.undistortPoints(pts, K, dist, criteria=crit).reshape(-1, 2)
        rays = np.column_stack([norm, np.ones(len(norm))])
        n = R[:, 2]
        s = (n @ t) / (rays @ n)
        q = (rays * s[:, None] - t) @ R  # board-frame coordinates (rows: R^T (P - t))
        val = np.full(len(q), np.nan)
        on_paper = (q[:, 0] >= lo[0]) & (q[:, 0] <= hi[0]) & (q[:, 1] >= lo[1]) & (q[:, 1] <= hi[1]) & (s > 0)
        val[on_paper] = white
        for m in b.markers:
            bits = _marker_bits(dictionary, m.id)
            ncell = bits.shape[0]
            c, sn = math.cos(m.yaw_rad), math.sin(m.yaw_rad)
            dx, dy = q[:, 0] - m.x_m, q[:, 1] - m.y_m
            lx, ly = c * dx + sn * dy, -sn * dx + c * dy
            half = 0.5 * m.size_m
            inside = on_paper & (np.abs(lx) < half) & (np.abs(ly) < half)
            col = np.clip(((lx[inside] + half) / m.size_m * ncell).astype(int), 0, ncell - 1)
            row = np.clip(((half - ly[inside]) / m.size_m * ncell).astype(int), 0, ncell - 1)
            val[inside] = np.where(bits[row, col] > 0.5, white, black)
        roi = img[y0 : y1 + 1, x0 : x1 + 1]
        h_roi, w_roi = roi.shape
        sub = val.reshape(h_roi, S, w_roi, S)
        bgs = np.repeat(np.repeat(roi, S, axis=0), S, axis=1).reshape(h_roi, S, w_roi, S)
        sub = np.where(np.isnan(sub), bgs, sub)
        img[y0 : y1 + 1, x0 : x1 + 1] = sub.mean(axis=(1, 3))
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        img = img + rng.normal(0.0, noise_sigma, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)
