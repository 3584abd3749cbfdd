"""The operator's picture of the swarm, as plain data: one :class:`Scene` per live update.

Pure (numpy only): both live views draw the same :class:`Scene` — the Foxglove stream turns it
into ``foxglove.SceneUpdate`` entities (:mod:`swarm_fg.viz.foxglove_stream`), the matplotlib
fallback into patches and lines (:mod:`swarm_fg.viz.live_plot`) — so they cannot drift apart.

What a scene holds, all in the estimator's world frame (x, y in metres, angles in radians CCW):

* per robot of the main method a body (disc) and a heading arrow, coloured by robot;
* its 2-sigma covariance ellipse of position (``sigma_scale`` standard deviations along each
  principal axis: for a 2-D Gaussian the 2-sigma ellipse holds 86.5 % of the mass);
* the latest detections as rays from the observer's current pose along the measured bearing, as
  long as the measured range (so a ray that misses its target shows the measurement error), with
  the robust kernel's outliers flagged;
* the ground-truth pose per robot when the source has it (display only), and the poses of other
  methods when several are compared. Both live in frames of their own (the mocap's, another
  estimator's gauge), so by default they are moved by the best-fit rigid transform onto the
  main estimate over the robots both have (default, unless the run has anchors): the operator sees the shape error,
  which is what relative localisation promises; the scene's status then carries
  ``truth_mean_error_m``, the mean aligned position error over those robots;
* the anchors (landmarks) of the run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.events import RunConfig
from ..core.live_update import LiveUpdate
from ..metrics.alignment import align_se2

__all__ = [
    "RGBA",
    "ROBOT_PALETTE",
    "OUTLIER_COLOR",
    "UNKNOWN_TARGET_COLOR",
    "TRUTH_ALPHA",
    "RobotGlyph",
    "CovarianceEllipse",
    "DetectionRay",
    "LandmarkGlyph",
    "Scene",
    "robot_color",
    "covariance_ellipse",
    "build_scene",
]

RGBA = tuple[float, float, float, float]

#: Robot colours (matplotlib's "tab10" values, written out so this module needs no matplotlib).
ROBOT_PALETTE: tuple[RGBA, ...] = tuple(
    (int(h[0:2], 16) / 255.0, int(h[2:4], 16) / 255.0, int(h[4:6], 16) / 255.0, 1.0)
    for h in ("1f77b4", "ff7f0e", "2ca02c", "9467bd", "8c564b", "e377c2", "17becf", "bcbd22", "7f7f7f")
)
#: Colour of a detection the robust kernel down-weighted (red: tab10 "d62728", kept out of the palette).
OUTLIER_COLOR: RGBA = (0.839, 0.153, 0.157, 1.0)
#: Colour of a detection whose target identity is unknown (beacon channel shared).
UNKNOWN_TARGET_COLOR: RGBA = (0.5, 0.5, 0.5, 0.8)
#: Opacity of ground-truth glyphs.
TRUTH_ALPHA = 0.35
#: Opacity of other methods' glyphs.
OTHER_METHOD_ALPHA = 0.6
_DEFAULT_BODY_RADIUS_M = 0.06  # the swarm robots are ~12 cm across


@dataclass(frozen=True)
class RobotGlyph:
    """One robot's pose to draw: body disc of ``radius_m`` at (x_m, y_m), heading ``theta_rad``."""

    robot: int
    x_m: float
    y_m: float
    theta_rad: float
    radius_m: float
    color: RGBA
    method: str  #: the estimator's name, or "truth"
    kind: str  #: "estimate" (main method), "truth", or "other" (another method when comparing)


@dataclass(frozen=True)
class CovarianceEllipse:
    """A position-uncertainty ellipse: centre, semi-axes (m) and the major axis' angle (rad, CCW from x)."""

    robot: int
    cx_m: float
    cy_m: float
    semi_major_m: float
    semi_minor_m: float
    angle_rad: float
    color: RGBA

    def outline(self, n: int = 48) -> np.ndarray:
        """(n, 2) points on the ellipse, world frame, m (closed by joining the last to the first)."""
        s = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        c, sn = math.cos(self.angle_rad), math.sin(self.angle_rad)
        u = self.semi_major_m * np.cos(s)
        v = self.semi_minor_m * np.sin(s)
        return np.column_stack((self.cx_m + c * u - sn * v, self.cy_m + sn * u + c * v))


@dataclass(frozen=True)
class DetectionRay:
    """A detection drawn from the observer's pose along the measured bearing for the measured range."""

    observer: int
    target: int | None
    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    t: float  #: the detection's own sample time, s
    outlier: bool
    color: RGBA


@dataclass(frozen=True)
class LandmarkGlyph:
    """A known anchor point."""

    id: int
    x_m: float
    y_m: float


@dataclass(frozen=True)
class Scene:
    """Everything one frame of the live view shows (see the module docstring)."""

    t: float  #: time of the update, s
    method: str  #: main method's name
    robots: tuple[RobotGlyph, ...] = ()
    ellipses: tuple[CovarianceEllipse, ...] = ()
    rays: tuple[DetectionRay, ...] = ()
    truth: tuple[RobotGlyph, ...] = ()
    others: tuple[RobotGlyph, ...] = ()
    landmarks: tuple[LandmarkGlyph, ...] = ()
    status: dict[str, Any] = field(default_factory=dict)

    def bounds(self, margin_m: float = 0.25) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) in m enclosing every glyph, plus ``margin_m``; a 1 m box if empty."""
        xs: list[float] = []
        ys: list[float] = []
        for g in (*self.robots, *self.truth, *self.others):
            xs += [g.x_m - g.radius_m, g.x_m + g.radius_m]
            ys += [g.y_m - g.radius_m, g.y_m + g.radius_m]
        for e in self.ellipses:
            r = e.semi_major_m
            xs += [e.cx_m - r, e.cx_m + r]
            ys += [e.cy_m - r, e.cy_m + r]
        for r in self.rays:
            xs += [r.x0_m, r.x1_m]
            ys += [r.y0_m, r.y1_m]
        for lm in self.landmarks:
            xs.append(lm.x_m)
            ys.append(lm.y_m)
        finite = [(x, y) for x, y in zip(xs, ys) if math.isfinite(x) and math.isfinite(y)]
        if not finite:
            return (-0.5, 0.5, -0.5, 0.5)
        fx, fy = zip(*finite)
        return (min(fx) - margin_m, max(fx) + margin_m, min(fy) - margin_m, max(fy) + margin_m)


def robot_color(robot: int, config: RunConfig | None = None, alpha: float = 1.0) -> RGBA:
    """The colour of ``robot``: its registry position in ``config`` (else its id) picks a palette entry."""
    return _color_from_index(_palette_index(config).get(robot, robot), alpha)


def _palette_index(config: RunConfig | None) -> dict[int, int]:
    return {} if config is None else {rid: i for i, rid in enumerate(config.robot_ids)}


def _color_from_index(index: int, alpha: float) -> RGBA:
    r, g, b, _ = ROBOT_PALETTE[index % len(ROBOT_PALETTE)]
    return (r, g, b, alpha)


def covariance_ellipse(cov_xy: np.ndarray, sigma_scale: float = 2.0) -> tuple[float, float, float]:
    """Semi-axes and orientation of the ``sigma_scale``-sigma ellipse of a 2x2 position covariance.

    ``cov_xy``: (2, 2) world-frame covariance of (x, y), m^2. Returns (semi_major_m, semi_minor_m,
    angle_rad) with the angle of the major axis CCW from world x, in (-pi/2, pi/2] (0 for a
    circle). A slightly non-symmetric or negative-semidefinite input (numerical noise) is
    symmetrised and clipped at zero.
    """
    a = float(cov_xy[0][0])
    d = float(cov_xy[1][1])
    b = 0.5 * (float(cov_xy[0][1]) + float(cov_xy[1][0]))
    # closed-form eigen-decomposition of a symmetric 2x2 matrix
    mean = 0.5 * (a + d)
    half_gap = math.hypot(0.5 * (a - d), b)
    lam_major = max(mean + half_gap, 0.0)
    lam_minor = max(mean - half_gap, 0.0)
    angle = 0.5 * math.atan2(2.0 * b, a - d) if half_gap > 0.0 else 0.0
    if angle <= -math.pi / 2:
        angle += math.pi
    return (sigma_scale * math.sqrt(lam_major), sigma_scale * math.sqrt(lam_minor), angle)


class _Style:
    """Per-robot colour index and body radius for one scene build (computed once)."""

    def __init__(self, config: RunConfig | None, body_radius_m: float | None) -> None:
        self.index = _palette_index(config)
        self.radius: dict[int, float] = {}
        if config is not None:
            for r in config.robots:
                self.radius[r.id] = body_radius_m if body_radius_m is not None else 0.55 * r.wheel_base_m
        self.default_radius = body_radius_m if body_radius_m is not None else _DEFAULT_BODY_RADIUS_M

    def color(self, robot: int, alpha: float) -> RGBA:
        return _color_from_index(self.index.get(robot, robot), alpha)

    def glyphs(
        self, poses: Mapping[int, tuple[float, float, float]], method: str, kind: str, alpha: float
    ) -> tuple[RobotGlyph, ...]:
        return tuple(
            RobotGlyph(
                rid, *poses[rid], self.radius.get(rid, self.default_radius), self.color(rid, alpha), method, kind
            )
            for rid in sorted(poses)
        )


def _wrap(angle_rad: float) -> float:
    """Scalar wrap to (-pi, pi] (``convert.wrap_angle`` without numpy's per-call overhead)."""
    r = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if r <= -math.pi else r


def _as_tuples(poses: Mapping[int, Any]) -> dict[int, tuple[float, float, float]]:
    out = {}
    for rid, p in poses.items():
        x, y, th = (np.asarray(p, dtype=float)[:3]).tolist()
        out[rid] = (x, y, th)
    return out


def _aligned(
    poses: Mapping[int, tuple[float, float, float]], onto: Mapping[int, tuple[float, float, float]]
) -> dict[int, tuple[float, float, float]]:
    """``poses`` moved by the rigid transform that best maps them onto ``onto`` (common robots)."""
    common = sorted(set(poses) & set(onto))
    if not common:
        return dict(poses)
    angle, trans = align_se2(np.array([poses[r][:2] for r in common]), np.array([onto[r][:2] for r in common]))
    c, s = math.cos(angle), math.sin(angle)
    tx, ty = float(trans[0]), float(trans[1])
    return {rid: (c * x - s * y + tx, s * x + c * y + ty, _wrap(th + angle)) for rid, (x, y, th) in poses.items()}


def build_scene(
    update: LiveUpdate,
    config: RunConfig | None = None,
    others: Sequence[LiveUpdate] = (),
    sigma_scale: float = 2.0,
    body_radius_m: float | None = None,
    align: bool | None = None,
) -> Scene:
    """Turn one live update (plus, when comparing, the latest updates of other methods) into a :class:`Scene`.

    ``update.poses[robot]`` (3,) (x_m, y_m, theta_rad) and ``update.covs[robot]`` (3, 3) are in the
    world frame; a robot without a covariance gets no ellipse. A ray starts at the observer's pose
    in this update (a detection whose observer has no pose is skipped) and ends at
    ``observer ⊕ (range cos bearing, range sin bearing)``; it is an outlier when
    ``update.outliers`` flags it. ``body_radius_m`` None: 0.55 × each robot's wheel base.
    ``align``: move truth and other methods onto the main estimate (see the module docstring);
    None: align unless the run has anchors (landmarks fix the world frame, so truth is shown as is).
    """
    if align is None:
        align = not (config is not None and config.landmarks)
    style = _Style(config, body_radius_m)
    poses = _as_tuples(update.poses)
    robots = style.glyphs(poses, update.method, "estimate", 1.0)
    ellipses = []
    for rid in sorted(update.covs):
        if rid not in poses:
            continue
        cov = np.asarray(update.covs[rid], dtype=float)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov[:2, :2])):
            continue
        a, b, ang = covariance_ellipse(cov[:2, :2].tolist(), sigma_scale)
        x, y, _ = poses[rid]
        ellipses.append(CovarianceEllipse(rid, x, y, a, b, ang, style.color(rid, 0.9)))
    rays = []
    n_flags = len(update.outliers)
    for k, (observer, det) in enumerate(update.detections):
        pose = poses.get(observer)
        if pose is None:
            continue
        x0, y0, th = pose
        phi = th + det.bearing_rad
        outlier = bool(update.outliers[k]) if k < n_flags else False
        if outlier:
            color = OUTLIER_COLOR
        elif det.target is None:
            color = UNKNOWN_TARGET_COLOR
        else:
            color = style.color(observer, 0.8)
        rays.append(
            DetectionRay(
                observer,
                det.target,
                x0,
                y0,
                x0 + det.range_m * math.cos(phi),
                y0 + det.range_m * math.sin(phi),
                det.t,
                outlier,
                color,
            )
        )
    status = dict(update.status)
    truth_poses = {rid: (g.x_m, g.y_m, g.theta_rad) for rid, g in update.truth.items()}
    if align and truth_poses:
        truth_poses = _aligned(truth_poses, poses)
        common = sorted(set(truth_poses) & set(poses))
        if common:
            status["truth_mean_error_m"] = sum(
                math.hypot(truth_poses[r][0] - poses[r][0], truth_poses[r][1] - poses[r][1]) for r in common
            ) / len(common)
    truth = style.glyphs(truth_poses, "truth", "truth", TRUTH_ALPHA)
    other_glyphs: list[RobotGlyph] = []
    for o in others:
        if o.method == update.method:
            continue
        o_poses = _as_tuples(o.poses)
        if align:
            o_poses = _aligned(o_poses, poses)
        other_glyphs.extend(style.glyphs(o_poses, o.method, "other", OTHER_METHOD_ALPHA))
    landmarks = tuple(LandmarkGlyph(lm.id, lm.x_m, lm.y_m) for lm in (config.landmarks if config else ()))
    return Scene(
        update.t, update.method, robots, tuple(ellipses), tuple(rays), truth, tuple(other_glyphs), landmarks, status
    )
