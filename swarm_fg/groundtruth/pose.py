"""Robot poses from ArUco boards: PnP per board, the floor plane, and the world frame.

Frames and the transform from the image to our world:

* **camera frame** (OpenCV): x right in the image, y down in the image, z along the optical
  axis (down, toward the floor for a ceiling camera); metres.
* **board frame**: see :mod:`swarm_fg.groundtruth.markers` (z toward the camera).
* **ground plane**: the plane the boards move in, fitted to the board origins of many
  detections (``plane="fit"``: total least squares over all board origins once they spread
  over the floor, else the mean board normal through their centroid), or assumed
  perpendicular to the optical axis (``plane="level"``: height = median board depth or a given
  ``height_m``). Its unit normal ``n`` points toward the camera; the camera is ``h`` above it.
* **world frame** (REP-103, right-handed, z up): origin = the point where the optical axis
  meets the plane (the principal point's ground point; for a level camera the point straight
  below it, and, unlike the foot of the perpendicular, insensitive to a small error in the
  fitted tilt), z = n (up, toward the camera), x = the camera's x axis (image right) projected
  onto the plane, y = z cross x. For a camera looking straight
  down this is ``x_w = x_cam`` (image right), ``y_w = -y_cam`` (image **up**), ``z_w = -z_cam``:
  the image y-down axis is flipped once here, and a heading is CCW as seen from above (the
  camera image is the view from above, unmirrored). A point's world coordinates are
  ``p_w = R_cam_world.T @ (p_cam - o_cam)``.

A board's position is the intersection of the ray through its PnP origin with the plane
(the direction of a PnP translation is far more accurate than its length for small markers);
its heading is the yaw of its +x axis projected onto the plane, plus the board's heading
offset. Of the two IPPE solutions for a planar target, the one whose normal agrees with the
plane is kept once a plane is known.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..core.convert import wrap_angle
from ..core.errors import ConfigError
from ..core.events import GroundTruth
from .aruco import MarkerDetection
from .camera import CameraCalibration
from .markers import MarkerMap, MarkerPlacement, RobotBoard

__all__ = [
    "BoardObservation",
    "GroundPlane",
    "estimate_board_poses",
    "fit_ground_plane",
    "refine_plane_height",
    "board_plane_fit",
    "board_to_ground_truth",
    "observations_to_ground_truth",
    "marker_pose",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BoardObservation:
    """One board's PnP pose in one frame (camera frame, metres)."""

    t: float  #: frame time, s
    frame: int  #: frame index
    robot: int
    R_cam_board: np.ndarray  #: (3, 3) rotation board -> camera
    t_cam_board: np.ndarray  #: (3,) board origin in the camera frame, m
    n_markers: int  #: markers of the board used
    reprojection_rms_px: float
    alternatives: tuple[tuple[np.ndarray, np.ndarray, float], ...] = ()  #: other PnP solutions (R, t, rms px)
    corners_px: np.ndarray | None = None  #: (4M, 2) the board's detected corners, px
    object_xy: np.ndarray | None = None  #: (4M, 2) the same corners in the board frame, m


@dataclass(frozen=True)
class GroundPlane:
    """The floor plane in the camera frame: ``n . p + h = 0``, ``n`` toward the camera."""

    normal_cam: np.ndarray  #: (3,) unit normal pointing toward the camera
    height_m: float  #: distance from the camera centre to the plane, m
    method: str  #: "fit" or "level" (+ "+scale" when the height was refined from board sizes)
    n_points: int = 0
    rms_m: float = 0.0  #: RMS distance of the board origins from the plane, m

    @property
    def origin_cam(self) -> np.ndarray:
        """World origin (where the optical axis meets the plane) in the camera frame, m."""
        nz = float(self.normal_cam[2])
        if nz >= -1e-6:
            raise ConfigError("the camera's optical axis does not meet the floor plane")
        return np.array([0.0, 0.0, self.height_m / -nz])

    @property
    def R_cam_world(self) -> np.ndarray:
        """(3, 3) columns = world x, y, z axes in camera coordinates."""
        z = self.normal_cam
        x = np.array([1.0, 0.0, 0.0]) - z[0] * z
        if np.linalg.norm(x) < 1e-6:
            raise ConfigError("camera x axis is perpendicular to the floor plane; cannot define world x")
        x /= np.linalg.norm(x)
        return np.column_stack([x, np.cross(z, x), z])

    def tilt_deg(self) -> float:
        """Angle between the optical axis and the plane's downward normal, degrees."""
        return math.degrees(math.acos(min(1.0, max(-1.0, -float(self.normal_cam[2])))))

    def to_dict(self) -> dict[str, float | str | list[float]]:
        """JSON-able form."""
        return {
            "normal_cam": [float(v) for v in self.normal_cam],
            "height_m": float(self.height_m),
            "method": self.method,
            "n_points": int(self.n_points),
            "rms_m": float(self.rms_m),
            "tilt_deg": self.tilt_deg(),
        }


def _orient(normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    n = normal / np.linalg.norm(normal)
    return -n if float(n @ point) > 0 else n  # toward the camera: n . p < 0 for plane points


def estimate_board_poses(
    detections: Sequence[MarkerDetection],
    marker_map: MarkerMap,
    camera: CameraCalibration,
    t: float = 0.0,
    frame: int = 0,
    plane: GroundPlane | None = None,
    refine: bool = True,
) -> list[BoardObservation]:
    """PnP pose of every robot board with at least one detected marker in one frame.

    Uses ``cv2.solvePnPGeneric`` with ``SOLVEPNP_IPPE`` on all corners of the board's detected
    markers, then Levenberg-Marquardt refinement (``solvePnPRefineLM``). With a ``plane``, the
    solution whose board normal is closest to the plane normal is kept; otherwise the one with
    the lower reprojection error. Markers not in the map are ignored.
    """
    import cv2

    groups: dict[int, tuple[RobotBoard, list[MarkerDetection]]] = {}
    for d in detections:
        b = marker_map.board_of(d.id)
        if b is not None:
            groups.setdefault(b.robot, (b, []))[1].append(d)
    out = []
    K, dist = camera.camera_matrix, camera.dist_coeffs
    for robot, (board, dets) in sorted(groups.items()):
        obj = np.concatenate([board.placement(d.id).object_points() for d in dets]).astype(np.float64)
        img = np.concatenate([d.corners_px for d in dets]).astype(np.float64)
        try:
            n_sol, rvecs, tvecs, _errs = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
        except cv2.error as exc:
            log.debug("PnP failed for robot %d: %s", robot, exc)
            continue
        sols = []
        for rv, tv in zip(rvecs[:n_sol], tvecs[:n_sol]):
            rv, tv = rv.reshape(3, 1).copy(), tv.reshape(3, 1).copy()
            if refine:
                rv, tv = cv2.solvePnPRefineLM(obj, img, K, dist, rv, tv)
            proj, _ = cv2.projectPoints(obj, rv, tv, K, dist)
            rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
            R, _ = cv2.Rodrigues(rv)
            if float(tv[2, 0]) <= 0:
                continue  # behind the camera
            sols.append((R, tv.ravel(), rms))
        if not sols:
            continue
        sols.sort(key=lambda s: s[2])
        if plane is not None:
            sols = _by_plane(sols, plane)
        R, tv, rms = sols[0]
        out.append(BoardObservation(t, frame, robot, R, tv, len(dets), rms, tuple(sols[1:]), img, obj[:, :2]))
    return out


def _by_plane(sols: list, plane: GroundPlane) -> list:
    """Solutions that reproject about as well as the best, most plane-parallel first."""
    best = min(s[2] for s in sols)
    ok = [s for s in sols if s[2] <= 2.0 * best + 0.5]
    ok.sort(key=lambda s: -float(s[0][:, 2] @ plane.normal_cam))
    return ok + [s for s in sols if all(s is not o for o in ok)]


def fit_ground_plane(
    observations: Sequence[BoardObservation],
    mode: str = "fit",
    height_m: float | None = None,
    min_spread_m: float = 0.05,
) -> GroundPlane:
    """The floor plane from board poses (see the module docstring for the modes).

    ``fit``: total least squares through the board origins once their second principal spread
    exceeds ``min_spread_m`` (RMS), with 3-sigma trimming; before that (one board, boards in a
    line) the ``level`` normal through their centroid, because the normal of a single ~30 px
    board is uncertain by degrees, which would shift the world origin by decimetres. ``level``: normal = -optical axis, height =
    ``height_m`` or the median board depth. ConfigError without observations.
    """
    if mode == "level" and height_m is not None:
        return GroundPlane(np.array([0.0, 0.0, -1.0]), float(height_m), "level")
    if not observations:
        raise ConfigError("no board was detected, so the floor plane is unknown (give a camera height)")
    pts = np.array([o.t_cam_board for o in observations])
    if mode == "level":
        return GroundPlane(np.array([0.0, 0.0, -1.0]), float(np.median(pts[:, 2])), "level", len(pts))
    if mode != "fit":
        raise ConfigError(f"unknown plane mode {mode!r} (fit, level)")
    centroid = pts.mean(axis=0)
    method = "level"  # until the boards spread out: a small board's own normal is off by degrees
    normal = np.array([0.0, 0.0, -1.0])
    if len(pts) >= 3:
        keep = np.ones(len(pts), dtype=bool)
        for _ in range(2):
            c = pts[keep].mean(axis=0)
            _, s, vt = np.linalg.svd(pts[keep] - c, full_matrices=False)
            if s[1] / math.sqrt(keep.sum()) < min_spread_m:
                break
            n = _orient(vt[2], c)
            res = (pts - c) @ n
            sigma = max(1.4826 * float(np.median(np.abs(res[keep]))), 1e-4)
            normal, centroid, method = n, c, "fit"
            new_keep = np.abs(res) <= 3.0 * sigma
            if new_keep.sum() < 3 or np.array_equal(new_keep, keep):
                break
            keep = new_keep
    h = -float(normal @ centroid)
    res = pts @ normal + h
    return GroundPlane(normal, h, method, len(pts), float(np.sqrt(np.mean(res**2))))


def _plane_points(corners_px: np.ndarray, plane: GroundPlane, camera: CameraCalibration) -> np.ndarray | None:
    """World xy (m) where the rays through pixel corners (N, 2) meet the plane; None if any misses."""
    import cv2

    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    norm = cv2.undistortPoints(
        np.asarray(corners_px, float).reshape(-1, 1, 2), camera.camera_matrix, camera.dist_coeffs, criteria=crit
    ).reshape(-1, 2)
    rays = np.column_stack([norm, np.ones(len(norm))])
    denom = rays @ plane.normal_cam
    if np.any(denom >= -1e-9):
        return None
    p_cam = rays * (-plane.height_m / denom)[:, None]
    p_w = (p_cam - plane.origin_cam) @ plane.R_cam_world
    return p_w[:, :2]


def _rigid_2d(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, float]:
    """Least-squares rotation angle, translation and similarity scale mapping src (N,2) onto dst."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    sxx = float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    sxy = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    ang = math.atan2(sxy, sxx)
    c, s = math.cos(ang), math.sin(ang)
    R = np.array([[c, -s], [s, c]])
    scale = math.hypot(sxx, sxy) / float(np.sum(a * a))
    return ang, md - R @ ms, scale


def board_plane_fit(
    obs: BoardObservation, plane: GroundPlane, camera: CameraCalibration
) -> tuple[float, float, float, float] | None:
    """Board origin (x, y) m and board +x yaw (rad) in the world, from its corners' rays on the
    plane (a 2D rigid fit), and the similarity scale of that fit (1 = plane height consistent)."""
    if obs.corners_px is None or obs.object_xy is None:
        return None
    pw = _plane_points(obs.corners_px, plane, camera)
    if pw is None:
        return None
    ang, t, scale = _rigid_2d(obs.object_xy, pw)
    return float(t[0]), float(t[1]), ang, scale


def refine_plane_height(
    plane: GroundPlane, observations: Sequence[BoardObservation], camera: CameraCalibration
) -> GroundPlane:
    """Plane at the height that makes the boards' projected size match their printed size.

    For a plane at the wrong height ``h`` every board's corner rays land scaled by
    ``h / h_true``; the median over all observations of ``h / scale`` is the refined height.
    """
    hs = []
    for o in observations:
        r = board_plane_fit(o, plane, camera)
        if r is not None and r[3] > 0:
            hs.append(plane.height_m / r[3])
    if not hs:
        return plane
    h = float(np.median(hs))
    return GroundPlane(plane.normal_cam, h, plane.method + "+scale", plane.n_points, plane.rms_m)


def board_to_ground_truth(
    obs: BoardObservation, board: RobotBoard, plane: GroundPlane, camera: CameraCalibration | None = None
) -> GroundTruth | None:
    """World-frame robot pose of one board observation (None if it misses the plane).

    With ``camera`` (and the observation's corners) the pose is a 2D rigid fit of the board's
    corners to their rays' intersections with the plane; otherwise the ray through the PnP
    origin and the PnP x axis projected onto the plane are used.
    """
    Rcw = plane.R_cam_world
    fit = board_plane_fit(obs, plane, camera) if camera is not None else None
    if fit is not None:
        px, py, yaw, _ = fit
    else:
        u = obs.t_cam_board / np.linalg.norm(obs.t_cam_board)
        denom = float(plane.normal_cam @ u)
        if denom >= -1e-9:
            return None
        p_w = Rcw.T @ ((-plane.height_m / denom) * u - plane.origin_cam)
        xb = Rcw.T @ obs.R_cam_board[:, 0]
        px, py, yaw = float(p_w[0]), float(p_w[1]), math.atan2(xb[1], xb[0])
    theta = wrap_angle(yaw + board.heading_offset_rad)
    c, s = math.cos(theta), math.sin(theta)
    dx, dy = board.center_offset_m
    return GroundTruth(obs.t, obs.robot, float(px + c * dx - s * dy), float(py + s * dx + c * dy), theta)


def observations_to_ground_truth(
    observations: Sequence[BoardObservation],
    marker_map: MarkerMap,
    plane: GroundPlane,
    camera: CameraCalibration | None = None,
) -> list[GroundTruth]:
    """World-frame poses for many observations, time-ordered (see :func:`board_to_ground_truth`)."""
    boards = {b.robot: b for b in marker_map.boards}
    out = []
    for o in observations:
        obs = o
        if o.alternatives:  # re-pick the IPPE solution against the final plane
            cands = [(o.R_cam_board, o.t_cam_board, o.reprojection_rms_px)] + list(o.alternatives)
            R, tv, rms = _by_plane(cands, plane)[0]
            if R is not o.R_cam_board:
                obs = BoardObservation(o.t, o.frame, o.robot, R, tv, o.n_markers, rms, (), o.corners_px, o.object_xy)
        g = board_to_ground_truth(obs, boards[o.robot], plane, camera)
        if g is not None:
            out.append(g)
    out.sort(key=lambda g: (g.t, g.robot))
    return out


def marker_pose(
    detection: MarkerDetection, size_m: float, camera: CameraCalibration
) -> tuple[np.ndarray, np.ndarray, float]:
    """Pose of one square marker of side ``size_m`` (m): ``(rvec (3,), tvec (3,) m, reprojection RMS px)``
    in the camera frame (``cv2.SOLVEPNP_IPPE_SQUARE``, then LM refinement)."""
    import cv2

    obj = MarkerPlacement(detection.id, 0.0, 0.0, size_m).object_points()
    img = np.asarray(detection.corners_px, float).reshape(4, 2)
    ok, rv, tv = cv2.solvePnP(obj, img, camera.camera_matrix, camera.dist_coeffs, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        raise ConfigError(f"PnP failed for marker {detection.id}")
    rv, tv = cv2.solvePnPRefineLM(obj, img, camera.camera_matrix, camera.dist_coeffs, rv, tv)
    proj, _ = cv2.projectPoints(obj, rv, tv, camera.camera_matrix, camera.dist_coeffs)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    return rv.ravel(), tv.ravel(), rms
