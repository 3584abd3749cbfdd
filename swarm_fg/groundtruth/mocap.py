"""ArUco motion capture: frames in, :class:`~swarm_fg.core.events.GroundTruth` poses out.

Frame sources yield ``(t, frame_index, image)``: image files in the order given (``t = i /
fps`` + ``t0``), a video file (``t`` from its fps) or a live camera (``t`` = host clock,
``time.time()``, the clock the serial logger uses). :class:`MocapTracker` detects markers,
solves each board's PnP, and turns boards into world poses against the floor plane (see
:mod:`swarm_fg.groundtruth.pose` for the frames). Offline (:func:`run_mocap`) the plane is fitted
once from all frames; live (:meth:`MocapTracker.process`) it is refitted from the frames so far.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.events import GroundTruth
from .aruco import ArucoMarkerDetector, MarkerDetection, load_image_gray, quiet_opencv
from .camera import CameraCalibration
from .markers import MarkerMap
from .pose import (
    BoardObservation,
    GroundPlane,
    estimate_board_poses,
    fit_ground_plane,
    observations_to_ground_truth,
    refine_plane_height,
)

__all__ = [
    "Frame",
    "image_frames",
    "video_frames",
    "camera_frames",
    "MocapSettings",
    "MocapTracker",
    "MocapResult",
    "run_mocap",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Frame:
    """One image with its time."""

    t: float  #: s
    index: int
    image: np.ndarray  #: (H, W) grey or (H, W, 3) BGR uint8
    name: str = ""


def image_frames(paths: Sequence[str | os.PathLike[str]], fps: float = 1.0, t0: float = 0.0) -> Iterator[Frame]:
    """Frames from image files in the given order, ``t = t0 + i / fps``."""

    if fps <= 0:
        raise InputError("--fps must be positive")
    for i, p in enumerate(paths):
        yield Frame(t0 + i / fps, i, load_image_gray(str(p)), str(p))


def video_frames(
    path: str | os.PathLike[str], fps: float | None = None, t0: float = 0.0, max_frames: int | None = None
) -> Iterator[Frame]:
    """Frames of a video file, ``t = t0 + i / fps`` (fps from the file unless given)."""
    import cv2

    if not Path(path).exists():
        raise InputError(f"no such video file: {path}")
    quiet_opencv()
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"cannot open video {path}")
    rate = fps or cap.get(cv2.CAP_PROP_FPS) or 0.0
    if rate <= 0:
        raise InputError(f"{path}: the video has no frame rate; pass --fps")
    try:
        i = 0
        while max_frames is None or i < max_frames:
            ok, img = cap.read()
            if not ok:
                break
            yield Frame(t0 + i / rate, i, img, f"{path}#{i}")
            i += 1
    finally:
        cap.release()


def camera_frames(
    index: int,
    max_frames: int | None = None,
    duration_s: float | None = None,
    width: int | None = None,
    height: int | None = None,
) -> Iterator[Frame]:
    """Frames from a live camera, time-stamped with the host clock (``time.time()``, s)."""
    import cv2

    quiet_opencv()
    cap = cv2.VideoCapture(int(index))
    if not cap.isOpened():
        raise InputError(f"cannot open camera {index}")
    if width and height:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
    start = time.time()
    try:
        i = 0
        while (max_frames is None or i < max_frames) and (duration_s is None or time.time() - start < duration_s):
            ok, img = cap.read()
            t = time.time()
            if not ok:
                raise InputError(f"camera {index} stopped delivering frames")
            yield Frame(t, i, img, f"camera{index}#{i}")
            i += 1
    finally:
        cap.release()


@dataclass(frozen=True)
class MocapSettings:
    """How boards become poses."""

    plane: str = "fit"  #: "fit" (plane through the board origins) or "level" (perpendicular to the optical axis)
    height_m: float | None = None  #: camera height above the board plane, m (fixed; with plane="level")
    refine_height: bool = True  #: refine the plane height from the boards' apparent size
    corner_refinement: str = "edges"  #: "edges" (sub-pixel edge fit), "subpix", "contour" or "none"
    pad_px: int = 50  #: white border added before detection (markers touching the image edge)
    max_reprojection_px: float = 3.0  #: drop board poses whose PnP reprojection RMS exceeds this, px


@dataclass
class MocapResult:
    """What a mocap run produced."""

    ground_truth: list[GroundTruth]
    observations: list[BoardObservation]
    plane: GroundPlane | None
    frames: int = 0
    frames_with_boards: int = 0
    detections_per_robot: dict[int, int] = field(default_factory=dict)
    unknown_markers: dict[int, int] = field(default_factory=dict)  #: detected ids not in the map -> count

    def summary(self) -> dict:
        """JSON-able summary."""
        return {
            "frames": self.frames,
            "frames_with_boards": self.frames_with_boards,
            "poses": len(self.ground_truth),
            "detections_per_robot": self.detections_per_robot,
            "unknown_markers": self.unknown_markers,
            "plane": self.plane.to_dict() if self.plane else None,
        }


class MocapTracker:
    """Detect boards frame by frame; poses against a plane refitted from the frames so far."""

    def __init__(self, camera: CameraCalibration, marker_map: MarkerMap, settings: MocapSettings | None = None) -> None:
        self.camera = camera
        self.marker_map = marker_map
        self.settings = settings or MocapSettings()
        self.detector = ArucoMarkerDetector(
            marker_map.dictionary,
            self.settings.pad_px,
            self.settings.corner_refinement,
            camera.camera_matrix,
            camera.dist_coeffs,
        )
        self.observations: list[BoardObservation] = []
        self.plane: GroundPlane | None = None
        self.frames = 0
        self.frames_with_boards = 0
        self.unknown: dict[int, int] = {}
        self._size_checked = False

    def observe(self, frame: Frame) -> tuple[list[MarkerDetection], list[BoardObservation]]:
        """Detections and board PnP poses of one frame (kept for the plane fit)."""
        h, w = frame.image.shape[:2]
        if not self._size_checked:
            self.camera.check_image_size(w, h)
            self._size_checked = True
        dets = self.detector.detect(frame.image)
        for d in dets:
            if self.marker_map.board_of(d.id) is None:
                self.unknown[d.id] = self.unknown.get(d.id, 0) + 1
        obs = [
            o
            for o in estimate_board_poses(dets, self.marker_map, self.camera, frame.t, frame.index, self.plane)
            if o.reprojection_rms_px <= self.settings.max_reprojection_px
        ]
        self.frames += 1
        self.frames_with_boards += bool(obs)
        self.observations.extend(obs)
        return dets, obs

    def current_plane(self) -> GroundPlane | None:
        """The plane from all observations so far (None before the first board)."""
        s = self.settings
        if s.height_m is not None and s.plane == "level":
            return fit_ground_plane((), "level", s.height_m)
        if not self.observations:
            return None
        recent = self.observations[-2000:]
        plane = fit_ground_plane(recent, s.plane, s.height_m)
        if s.refine_height and s.height_m is None:
            plane = refine_plane_height(plane, recent, self.camera)
        return plane

    def process(self, frame: Frame) -> list[GroundTruth]:
        """Causal use (live camera): this frame's robot poses against the plane known so far."""
        _, obs = self.observe(frame)
        self.plane = self.current_plane()
        if self.plane is None or not obs:
            return []
        return observations_to_ground_truth(obs, self.marker_map, self.plane, self.camera)

    def result(self, ground_truth: list[GroundTruth]) -> MocapResult:
        """Summary of the run so far with the given poses."""
        per: dict[int, int] = {}
        for o in self.observations:
            per[o.robot] = per.get(o.robot, 0) + 1
        return MocapResult(
            ground_truth,
            self.observations,
            self.plane,
            self.frames,
            self.frames_with_boards,
            dict(sorted(per.items())),
            dict(sorted(self.unknown.items())),
        )


def run_mocap(
    frames: Iterable[Frame], camera: CameraCalibration, marker_map: MarkerMap, settings: MocapSettings | None = None
) -> MocapResult:
    """Offline: observe every frame, fit the plane once from all of them, then compute poses."""
    tracker = MocapTracker(camera, marker_map, settings)
    for f in frames:
        tracker.observe(f)
    tracker.plane = tracker.current_plane()
    gt = (
        []
        if tracker.plane is None
        else observations_to_ground_truth(tracker.observations, marker_map, tracker.plane, camera)
    )
    return tracker.result(gt)
