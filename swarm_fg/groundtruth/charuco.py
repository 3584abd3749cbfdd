"""Camera calibration from images of a ChArUco board (OpenCV ``CharucoDetector`` + ``calibrateCamera``).

Board spec (``--board``): ``COLSxROWS:SQUARE_M:MARKER_M[:DICTIONARY][:legacy]``, e.g. the
original project's board ``5x7:0.033:0.0165:DICT_6X6_250`` (5 x 7 squares of 3.3 cm with
1.65 cm markers). ``legacy`` selects the pre-4.6 OpenCV pattern for boards with an even
number of rows printed by old generators. Lengths in metres (only their ratio matters for
the intrinsics).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..core.errors import CalibrationError, InputError
from ..core.validate import MAX_BOARD_SIDE, positive
from .aruco import dictionary_id
from .camera import CameraCalibration

__all__ = ["CharucoBoardSpec", "parse_board_spec", "detect_charuco", "calibrate_camera_charuco", "render_charuco_views"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CharucoBoardSpec:
    """A ChArUco board: squares, sizes (m), dictionary."""

    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float
    dictionary: str = "DICT_6X6_250"
    legacy: bool = False

    def create(self):
        """The ``cv2.aruco.CharucoBoard``."""
        import cv2

        d = cv2.aruco.getPredefinedDictionary(dictionary_id(self.dictionary))
        board = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)
        if self.legacy:
            board.setLegacyPattern(True)
        return board


def parse_board_spec(spec: str) -> CharucoBoardSpec:
    """Parse ``COLSxROWS:SQUARE_M:MARKER_M[:DICT][:legacy]``; InputError when malformed."""
    parts = [p.strip() for p in spec.split(":") if p.strip()]
    try:
        cols, rows = (int(v) for v in parts[0].lower().split("x"))
        square, marker = float(parts[1]), float(parts[2])
    except (IndexError, ValueError):
        raise InputError(
            f"bad board spec {spec!r}: expected COLSxROWS:SQUARE_M:MARKER_M[:DICT][:legacy], "
            f"e.g. 5x7:0.033:0.0165:DICT_6X6_250"
        ) from None
    rest = parts[3:]
    legacy = any(p.lower() == "legacy" for p in rest)
    dicts = [p for p in rest if p.lower() != "legacy"]

    if not (2 <= cols <= MAX_BOARD_SIDE and 2 <= rows <= MAX_BOARD_SIDE):
        raise InputError(f"bad board spec {spec!r}: need 2..{MAX_BOARD_SIDE} squares a side, got {cols}x{rows}")
    square = positive(square, f"board spec {spec!r}: the square size (m)", 100.0)
    marker = positive(marker, f"board spec {spec!r}: the marker size (m)", 100.0)
    if not marker < square:
        raise InputError(f"bad board spec {spec!r}: the marker must be smaller than the square")
    spec_obj = CharucoBoardSpec(cols, rows, square, marker, dicts[0] if dicts else "DICT_6X6_250", legacy)
    _check_dictionary_holds(spec_obj, spec)
    return spec_obj


def _check_dictionary_holds(spec_obj: CharucoBoardSpec, text: str) -> None:
    """Refuse a board with more markers (half its squares) than its ArUco dictionary has."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(dictionary_id(spec_obj.dictionary))
    markers = spec_obj.squares_x * spec_obj.squares_y // 2
    available = int(dictionary.bytesList.shape[0])
    if markers > available:
        raise InputError(f"bad board spec {text!r}: {markers} markers, but {spec_obj.dictionary} has only {available}")


def detect_charuco(image: np.ndarray, spec: CharucoBoardSpec, board=None) -> tuple[np.ndarray, np.ndarray]:
    """ChArUco corners in one image: object points (N, 3) m and image points (N, 2) px (N may be 0)."""
    import cv2

    board = board if board is not None else spec.create()
    img = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    det = cv2.aruco.CharucoDetector(board)
    ch_corners, ch_ids, _, _ = det.detectBoard(img)
    if ch_ids is None or len(ch_ids) == 0:
        return np.empty((0, 3)), np.empty((0, 2))
    obj, imgp = board.matchImagePoints(ch_corners, ch_ids)
    return np.asarray(obj, float).reshape(-1, 3), np.asarray(imgp, float).reshape(-1, 2)


def _check_plausible(K: np.ndarray, size: tuple[int, int], n_views: int) -> None:
    """CalibrationError for intrinsics no real camera has: the principal point outside the image,
    or a focal length beyond 20 image widths (views that do not differ in pose leave them free)."""
    w, h = size
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    if not (0 <= cx <= w and 0 <= cy <= h) or not (0 < fx < 20 * w and 0 < fy < 20 * w):
        raise CalibrationError(
            f"the {n_views} views give fx {fx:.0f}, fy {fy:.0f}, cx {cx:.0f}, cy {cy:.0f} px for a {w}x{h} image: "
            "not a camera; take views of the board at different tilts and positions"
        )


def calibrate_camera_charuco(
    images: Iterable[tuple[str, np.ndarray]], spec: CharucoBoardSpec, min_corners: int = 8, flags: int = 0
) -> tuple[CameraCalibration, dict]:
    """Intrinsics from ChArUco views: ``images`` yields (name, image) pairs of one size.

    Views with fewer than ``min_corners`` corners are skipped. Returns the calibration (with
    its RMS reprojection error) and a report ``{"views_used", "views_skipped", "corners",
    "per_view_rms_px"}``. CalibrationError with fewer than 3 usable views.
    """
    import cv2

    board = spec.create()
    objs: list[np.ndarray] = []
    imgs: list[np.ndarray] = []
    used: list[str] = []
    skipped: list[str] = []
    size: tuple[int, int] | None = None
    for name, im in images:
        h, w = im.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise InputError(f"{name} is {w}x{h} px but the first image is {size[0]}x{size[1]}: one camera mode only")
        o, p = detect_charuco(im, spec, board)
        if len(o) < min_corners:
            skipped.append(name)
            log.info("%s: only %d ChArUco corners, skipped", name, len(o))
            continue
        objs.append(o.astype(np.float32))
        imgs.append(p.astype(np.float32))
        used.append(name)
    if len(objs) < 3 or size is None:
        raise CalibrationError(
            f"need at least 3 images with >= {min_corners} ChArUco corners of board "
            f"{spec.squares_x}x{spec.squares_y}, got {len(objs)} (skipped {len(skipped)})"
        )
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(objs, imgs, size, None, None, flags=flags)
    _check_plausible(K, size, len(objs))
    per_view = []
    for o, p, rv, tv in zip(objs, imgs, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, rv, tv, K, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - p) ** 2, axis=1)))))
    cam = CameraCalibration(
        camera_matrix=K,
        dist_coeffs=np.asarray(dist).ravel(),
        image_width=size[0],
        image_height=size[1],
        rms_reprojection_px=float(rms),
        meta={
            "method": f"ChArUco {spec.squares_x}x{spec.squares_y} squares {spec.square_m} m, markers "
            f"{spec.marker_m} m, {spec.dictionary}; cv2.calibrateCamera on matched board corners",
            "source": ", ".join(used[:20]) + (" ..." if len(used) > 20 else ""),
            "views": len(used),
        },
    )
    report = {
        "views_used": used,
        "views_skipped": skipped,
        "corners": int(sum(len(o) for o in objs)),
        "per_view_rms_px": per_view,
        "rms_px": float(rms),
    }
    return cam, report


def render_charuco_views(
    spec: CharucoBoardSpec,
    camera: CameraCalibration,
    width: int,
    height: int,
    poses: Sequence[tuple[np.ndarray, np.ndarray]],
    rng: np.random.Generator | None = None,
    noise_sigma: float = 1.0,
    px_per_square: int = 80,
) -> list[np.ndarray]:
    """Synthetic views of the board (for tests): ``poses`` are (R_cam_board (3,3), t_cam_board (3,)) with
    the board's origin at its top-left corner, x right, y down the printed image, z into it."""
    import cv2

    rng = rng if rng is not None else np.random.default_rng(0)
    board = spec.create()
    tw, th = spec.squares_x * px_per_square, spec.squares_y * px_per_square
    tex = board.generateImage((tw, th), marginSize=0, borderBits=1).astype(np.float32)
    m_per_px = spec.square_m / px_per_square
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pts = np.column_stack([uu.ravel(), vv.ravel()]).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    norm = cv2.undistortPoints(pts, camera.camera_matrix, camera.dist_coeffs, criteria=crit).reshape(-1, 2)
    rays = np.column_stack([norm, np.ones(len(norm))])
    views = []
    for R, t in poses:
        R, t = np.asarray(R, float), np.asarray(t, float)
        n = R[:, 2]
        s = (n @ t) / (rays @ n)
        q = (rays * s[:, None] - t) @ R
        mapx = (q[:, 0] / m_per_px - 0.5).reshape(height, width).astype(np.float32)
        mapy = (q[:, 1] / m_per_px - 0.5).reshape(height, width).astype(np.float32)
        img = cv2.remap(tex, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=255)
        img = img * 0.8 + 25 + rng.normal(0.0, noise_sigma, img.shape)
        views.append(np.clip(np.round(img), 0, 255).astype(np.uint8))
    return views
