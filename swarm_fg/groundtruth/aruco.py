"""ArUco marker detection (OpenCV ``cv2.aruco.ArucoDetector``) that also works at image borders.

A marker needs a light quiet zone around it to be found; printed boards cropped to the
markers (like the original ``test_marker.jpg``) touch the image edge and are missed. Every
image is therefore padded with a white border of ``pad_px`` before detection, and the
corners are shifted back into the original image's coordinates.

Pixel coordinates: x right, y down, pixel centres at integers; corners in the marker's own
order top-left, top-right, bottom-right, bottom-left.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import ConfigError, InputError

__all__ = [
    "MarkerDetection",
    "ArucoMarkerDetector",
    "detect_markers",
    "dictionary_id",
    "load_image_gray",
    "refine_corners_edges",
    "quiet_opencv",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MarkerDetection:
    """One decoded marker in an image."""

    id: int
    corners_px: np.ndarray  #: (4, 2) float, TL, TR, BR, BL, original image coordinates

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: ``{"id": .., "corners": [[x, y] * 4]}``."""
        return {"id": int(self.id), "corners": [[float(x), float(y)] for x, y in self.corners_px]}


def dictionary_id(name: str) -> int:
    """OpenCV predefined dictionary constant for a name like ``"DICT_6X6_250"``."""
    import cv2

    key = name.strip().upper()
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    value = getattr(cv2.aruco, key, None)
    if not isinstance(value, int):
        raise ConfigError(f"unknown ArUco dictionary {name!r} (e.g. DICT_6X6_250, DICT_4X4_50, DICT_ARUCO_ORIGINAL)")
    return value


def quiet_opencv() -> None:
    """Keep OpenCV's own warnings off stderr (errors are reported as SwarmFGError instead)."""
    import cv2

    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    except AttributeError:  # pragma: no cover - builds without the logging utils
        pass


def load_image_gray(path: str) -> np.ndarray:
    """Read an image file as 8-bit greyscale (H, W); InputError when unreadable."""
    from pathlib import Path

    import cv2

    if not Path(path).is_file():
        raise InputError(f"no such image file: {path}")
    quiet_opencv()
    _check_image_header(path)
    try:
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    except cv2.error as exc:  # (a decompression bomb: OpenCV refuses sizes over CV_IO_MAX_IMAGE_PIXELS)
        reason = " ".join(str(exc).split()).rsplit("error: ", 1)[-1]
        raise InputError(f"cannot read image {path}: {reason}") from None
    except MemoryError:
        raise InputError(f"cannot read image {path}: too big for memory") from None
    if img is None:
        raise InputError(f"cannot read image {path}")
    return img


#: largest image decoded, pixels (a 16k x 16k frame; cameras give 2-12 Mpx)
MAX_IMAGE_PIXELS = 2**28


def _check_image_header(path: str) -> None:
    """Refuse a PNG or JPEG whose header claims more than MAX_IMAGE_PIXELS, before decoding it."""
    import struct

    try:
        with open(path, "rb") as f:
            head = f.read(64 * 1024)
    except OSError as exc:
        raise InputError(f"cannot read image {path}: {exc.strerror}") from None
    size = None
    if head.startswith(b"\x89PNG\r\n\x1a\n") and len(head) >= 24 and head[12:16] == b"IHDR":
        size = struct.unpack(">II", head[16:24])
    elif head.startswith(b"\xff\xd8"):
        i = 2
        while i + 9 <= len(head) and head[i] == 0xFF:
            marker, length = head[i + 1], struct.unpack(">H", head[i + 2 : i + 4])[0]
            if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
                h, w = struct.unpack(">HH", head[i + 5 : i + 9])
                size = (w, h)
                break
            i += 2 + length
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise InputError(f"image {path} claims {size[0]}x{size[1]} pixels, over the limit of {MAX_IMAGE_PIXELS:,}")


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = img.shape
    x = np.clip(x, 0.0, w - 1.001)
    y = np.clip(y, 0.0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    v00, v01 = img[y0, x0].astype(np.float64), img[y0, x0 + 1].astype(np.float64)
    v10, v11 = img[y0 + 1, x0].astype(np.float64), img[y0 + 1, x0 + 1].astype(np.float64)
    return (v00 * (1 - fx) + v01 * fx) * (1 - fy) + (v10 * (1 - fx) + v11 * fx) * fy


def refine_corners_edges(
    image: np.ndarray,
    corners_px: np.ndarray,
    camera_matrix: np.ndarray | None = None,
    dist_coeffs: np.ndarray | None = None,
    n_samples: int = 12,
    half_width_px: float = 2.5,
) -> np.ndarray | None:
    """Sub-pixel marker corners from the four outer edges of the black square.

    For each side, ``n_samples`` intensity profiles across the edge (bilinear, +-``half_width_px``)
    give the points where the intensity crosses halfway between the dark inside and the bright
    outside; those points are undistorted (when the camera is given, so that edges are straight
    lines), a line is fitted to each side by total least squares, and adjacent lines are
    intersected. The corners are mapped back to distorted pixels. This avoids the inward bias of
    contour corners (about half a pixel) and of ``cornerSubPix`` on L-shaped corners, which matters
    for markers only ~30 px wide. ``image`` float or uint8 grey (H, W); ``corners_px`` (4, 2) in
    its coordinates. Returns (4, 2), or None when an edge has too little contrast.
    """
    import cv2

    img = np.asarray(image)  # sampled values are promoted to float; no full-image copy per marker
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    centre = c.mean(axis=0)
    steps = np.linspace(-half_width_px, half_width_px, int(4 * half_width_px * 2) + 1)
    lines = []
    for i in range(4):
        a, b = c[i], c[(i + 1) % 4]
        side = b - a
        length = float(np.hypot(*side))
        if length < 4.0:
            return None
        tangent = side / length
        normal = np.array([tangent[1], -tangent[0]])
        if normal @ (a - centre) < 0:
            normal = -normal  # outward
        fr = np.linspace(0.2, 0.8, n_samples)
        base = a[None, :] + fr[:, None] * side[None, :]
        px = base[:, None, 0] + steps[None, :] * normal[0]
        py = base[:, None, 1] + steps[None, :] * normal[1]
        prof = _bilinear(img, px, py)  # (n_samples, n_steps), dark -> bright
        q = max(1, prof.shape[1] // 4)
        lo, hi = prof[:, :q].mean(axis=1), prof[:, -q:].mean(axis=1)
        mid = 0.5 * (lo + hi)
        cross = (prof[:, :-1] < mid[:, None]) & (prof[:, 1:] >= mid[:, None])
        ok = (hi - lo >= 10.0) & cross.any(axis=1)
        if ok.sum() < 3:
            return None
        j = np.argmin(np.where(cross, np.abs(steps[:-1])[None, :], np.inf), axis=1)
        rows = np.arange(len(j))
        p0, p1 = prof[rows, j], prof[rows, j + 1]
        frac = (mid - p0) / np.where(p1 > p0, p1 - p0, 1.0)
        offs = steps[j] + frac * (steps[1] - steps[0])
        pts_arr = (base + offs[:, None] * normal[None, :])[ok]
        if camera_matrix is not None:
            # OpenCV's default 5 iterations leave ~1 px of error at k1 = -0.39: iterate to convergence
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
            pts_arr = cv2.undistortPoints(
                pts_arr.reshape(-1, 1, 2), camera_matrix, dist_coeffs, P=camera_matrix, criteria=crit
            ).reshape(-1, 2)
        m = pts_arr.mean(axis=0)
        _, _, vt = np.linalg.svd(pts_arr - m)
        n = vt[1]
        lines.append((n, float(n @ m)))  # n . p = d
    out = np.empty((4, 2))
    for i in range(4):
        (n1, d1), (n2, d2) = lines[(i - 1) % 4], lines[i]
        A = np.array([n1, n2])
        if abs(np.linalg.det(A)) < 1e-6:
            return None
        out[i] = np.linalg.solve(A, [d1, d2])
    if camera_matrix is not None:
        k_inv = np.linalg.inv(camera_matrix)
        norm = (k_inv @ np.column_stack([out, np.ones(4)]).T).T
        proj, _ = cv2.projectPoints(norm, np.zeros(3), np.zeros(3), camera_matrix, dist_coeffs)
        out = proj.reshape(4, 2)
    if np.max(np.abs(out - c)) > 3.0:
        return None  # refinement wandered off: keep the detector's corners
    return out


class ArucoMarkerDetector:
    """A configured detector: dictionary, sub-pixel corner refinement, white padding."""

    def __init__(
        self,
        dictionary: str = "DICT_6X6_250",
        pad_px: int = 50,
        refine: str = "subpix",
        camera_matrix: np.ndarray | None = None,
        dist_coeffs: np.ndarray | None = None,
    ) -> None:
        """``refine``: "none" (the OpenCV default, what the original code used), "subpix",
        "contour", or "edges" (:func:`refine_corners_edges` on top of "subpix"; straight edges in
        undistorted coordinates when ``camera_matrix``/``dist_coeffs`` are given)."""
        import cv2

        self._cv2 = cv2
        self.dictionary_name = dictionary
        self.dictionary = cv2.aruco.getPredefinedDictionary(dictionary_id(dictionary))
        params = cv2.aruco.DetectorParameters()
        methods = {
            "none": cv2.aruco.CORNER_REFINE_NONE,
            "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
            "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        }
        if refine not in methods and refine != "edges":
            raise ConfigError(f"unknown corner refinement {refine!r} (none, subpix, contour, edges)")
        self.refine = refine
        self.camera_matrix = None if camera_matrix is None else np.asarray(camera_matrix, float)
        self.dist_coeffs = None if dist_coeffs is None else np.asarray(dist_coeffs, float)
        params.cornerRefinementMethod = methods.get(refine, cv2.aruco.CORNER_REFINE_SUBPIX)
        if refine in ("subpix", "edges"):
            params.cornerRefinementWinSize = 3
            params.cornerRefinementMaxIterations = 60
            params.cornerRefinementMinAccuracy = 0.005
        self.pad_px = int(pad_px)
        self._detector = cv2.aruco.ArucoDetector(self.dictionary, params)

    def detect(self, image: np.ndarray) -> list[MarkerDetection]:
        """Markers in an 8-bit grey or BGR image, sorted by id."""
        cv2 = self._cv2
        img = np.asarray(image)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.dtype != np.uint8:
            img = np.clip(img, 0, 255).astype(np.uint8)
        pad = self.pad_px
        if pad > 0:
            img = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
        corners, ids, _ = self._detector.detectMarkers(img)
        out = []
        if ids is not None:
            K = self.camera_matrix
            if K is not None and pad > 0:
                K = K.copy()
                K[0, 2] += pad
                K[1, 2] += pad
            for c, i in zip(corners, ids.ravel()):
                cc = np.asarray(c, dtype=float).reshape(4, 2)
                if self.refine == "edges":
                    better = refine_corners_edges(img, cc, K, self.dist_coeffs if K is not None else None)
                    if better is not None:
                        cc = better
                out.append(MarkerDetection(int(i), cc - pad))
        out.sort(key=lambda m: m.id)
        return out


def detect_markers(
    image: np.ndarray, dictionary: str = "DICT_6X6_250", pad_px: int = 50, refine: str = "subpix"
) -> list[MarkerDetection]:
    """One-shot :meth:`ArucoMarkerDetector.detect`."""
    return ArucoMarkerDetector(dictionary, pad_px, refine).detect(image)
