"""Camera intrinsics (pinhole + OpenCV distortion) and their TOML files.

CAM.toml layout (``format = "swarm_fg.camera/1"``)::

    format = "swarm_fg.camera/1"
    image_width = 1920                       # px
    image_height = 1080                      # px
    camera_matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]   # px
    dist_coeffs = [k1, k2, p1, p2, k3]       # OpenCV model, dimensionless
    rms_reprojection_px = 0.41               # optional: calibration quality

    [meta]
    method = "ChArUco, cv2.calibrateCamera on matched board corners"
    date = "2026-12-14T10:00:00+00:00"
    source = "calib_images/*.jpg"

Pixel coordinates: x right, y down, pixel centres at integers (OpenCV).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration.files import utc_now_iso
from ..core.atomic import write_file
from ..core.errors import ConfigError, InputError
from ..core.tomlfile import read_toml

__all__ = ["CameraCalibration", "load_camera_calibration", "save_camera_calibration", "import_swarm_thesis_calibration"]

FORMAT = "swarm_fg.camera/1"


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics of one camera."""

    camera_matrix: np.ndarray  #: (3, 3) K in pixels
    dist_coeffs: np.ndarray  #: (N,) OpenCV distortion coefficients (k1, k2, p1, p2[, k3, ...])
    image_width: int | None = None  #: px, the size the calibration belongs to (None = unknown)
    image_height: int | None = None  #: px
    rms_reprojection_px: float | None = None  #: RMS reprojection error of the calibration, px
    meta: dict[str, Any] = field(default_factory=dict)  #: method, date, source

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=float)
        d = np.asarray(self.dist_coeffs, dtype=float).ravel()
        if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ConfigError(f"camera_matrix must be a 3x3 matrix with positive focal lengths, got {k.tolist()}")
        if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
            raise ConfigError(f"dist_coeffs must have 4, 5, 8, 12 or 14 finite values, got {d.size}")
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)

    def check_image_size(self, width: int, height: int) -> None:
        """ConfigError when an image's size differs from the calibrated one (if known)."""
        if (
            self.image_width is not None
            and self.image_height is not None
            and (width, height) != (self.image_width, self.image_height)
        ):
            raise ConfigError(
                f"image is {width}x{height} px but the camera calibration is for "
                f"{self.image_width}x{self.image_height} px"
            )


def _num_list(v: Any, where: str) -> np.ndarray:
    try:
        return np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: not a list of numbers") from None


def load_camera_calibration(path: str | os.PathLike[str]) -> CameraCalibration:
    """Read a CAM.toml file; InputError if missing, ConfigError if invalid."""
    p = Path(path)
    data = read_toml(p, "camera calibration file")
    if data.get("format", FORMAT) != FORMAT:
        raise ConfigError(f"{p}: unsupported camera calibration format {data.get('format')!r}")
    for key in ("camera_matrix", "dist_coeffs"):
        if key not in data:
            raise ConfigError(f"{p}: missing {key!r}")
    sizes = [data.get("image_width"), data.get("image_height")]
    if any(v is not None for v in sizes) and not all(
        isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in sizes
    ):
        raise ConfigError(f"{p}: image_width and image_height must both be positive integers (pixels), got {sizes}")
    return CameraCalibration(
        camera_matrix=_num_list(data["camera_matrix"], f"{p} camera_matrix"),
        dist_coeffs=_num_list(data["dist_coeffs"], f"{p} dist_coeffs"),
        image_width=sizes[0],
        image_height=sizes[1],
        rms_reprojection_px=data.get("rms_reprojection_px"),
        meta=dict(data.get("meta", {})),
    )


def save_camera_calibration(path: str | os.PathLike[str], cam: CameraCalibration) -> Path:
    """Write ``cam`` as CAM.toml (full float precision); a missing date is set to now."""
    import tomlkit

    doc: dict[str, Any] = {"format": FORMAT}
    if cam.image_width is not None and cam.image_height is not None:
        doc["image_width"] = int(cam.image_width)
        doc["image_height"] = int(cam.image_height)
    doc["camera_matrix"] = [[float(x) for x in row] for row in cam.camera_matrix]
    doc["dist_coeffs"] = [float(x) for x in cam.dist_coeffs]
    if cam.rms_reprojection_px is not None and math.isfinite(cam.rms_reprojection_px):
        doc["rms_reprojection_px"] = float(cam.rms_reprojection_px)
    meta = {k: v for k, v in cam.meta.items() if v is not None}
    meta.setdefault("date", utc_now_iso())
    doc["meta"] = meta

    return write_file(
        path, "# swarm_fg camera calibration: pixels, OpenCV distortion model\n" + tomlkit.dumps(doc), "camera"
    )


def import_swarm_thesis_calibration(
    path: str | os.PathLike[str],
    which: str = "Controller",
    dist_path: str | os.PathLike[str] | None = None,
    image_size: tuple[int, int] | None = (1920, 1080),
) -> CameraCalibration:
    """Convert the original project's camera calibration into a :class:`CameraCalibration`.

    ``path`` is either ``camera_calib.json`` (sets ``"Controller"`` — the one the original
    controller loaded at run time — or ``"ImageTracking"``, chosen by ``which``) or the
    ``camera_calib_mtx.npy`` file, with ``dist_path`` the ``camera_calib_dist.npy`` (default:
    the same name with ``_dist``). ``image_size`` (width, height) px: the original frames are
    1920x1080 (its calibration script passed a wrong size, so the file does not record it).
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"no such file: {p}")
    if p.suffix.lower() == ".json":
        from ..core.tomlfile import read_json

        try:
            data = read_json(p, "camera calibration file")
        except ConfigError as exc:
            raise InputError(str(exc)) from None
        try:
            entry = data[which]
            k, d = entry["camera_matrix"], entry["dist_coeffs_k1_k2_p1_p2_k3"]
        except json.JSONDecodeError as exc:
            raise InputError(f"{p}: not JSON: {exc}") from None
        except (KeyError, TypeError):
            sets = sorted(data) if isinstance(data, dict) else []
            raise InputError(
                f"{p}: no calibration set {which!r} with camera_matrix and dist_coeffs_k1_k2_p1_p2_k3 (sets: {sets})"
            ) from None
        source = f"{p.name} [{which}]"
    elif p.suffix.lower() == ".npy":
        dp = Path(dist_path) if dist_path else p.with_name(p.name.replace("_mtx", "_dist"))
        try:
            k, d = np.load(p), np.load(dp)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read {p} / {dp}: {exc}") from None
        source = f"{p.name} + {dp.name}"
    else:
        raise InputError(f"{p}: expected camera_calib.json or camera_calib_mtx.npy")
    w, h = image_size if image_size else (None, None)
    return CameraCalibration(
        camera_matrix=np.asarray(k, dtype=float),
        dist_coeffs=np.asarray(d, dtype=float).ravel(),
        image_width=w,
        image_height=h,
        meta={
            "method": "imported from the original swarm-thesis ChArUco calibration (OpenCV 3 "
            "calibrateCameraCharuco, board 5x7, square 3.3 cm, marker 1.65 cm)",
            "source": source,
        },
    )
