"""Ground truth from an ArUco ceiling camera: detection, camera calibration, board poses, mocap.

* :mod:`.aruco` — marker detection (white padding for markers at the image border, sub-pixel
  edge refinement);
* :mod:`.camera` — intrinsics and CAM.toml files (and the original project's calibration);
* :mod:`.charuco` — camera calibration from ChArUco views;
* :mod:`.markers` — which markers each robot carries (MAP.toml);
* :mod:`.pose` — board PnP, the floor plane and the world frame (image y-down -> x right,
  y up, CCW), :class:`~swarm_fg.core.events.GroundTruth` poses;
* :mod:`.mocap` — frame sources (images, video, camera) and the tracking loop;
* :mod:`.synthetic` — rendered test images of boards at known poses.

OpenCV (``cv2``) is imported inside the functions that need it, never at module level.
"""

__all__: list[str] = []
