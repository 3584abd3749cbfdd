"""How a detection becomes a factor: one small strategy per form, chosen once from the settings
(:func:`choose_detection_form`).

Every form takes the tick's ready detections one by one (:meth:`DetectionForm.add`) and may
build them all at once at the end (:meth:`DetectionForm.flush`); a detection relates the
observer's and the target's poses at its own time (or the scan's, ``timing="snap"``):

* :class:`KeyframeForm` ("keyframe"): the observer's odometry offset from its keyframe folded
  into the measurement (built-in bearing-range factors from that keyframe); the target's pose
  at the detection time, or on a grid of ``target_pose_grid_s`` with the rest of its motion
  folded in as a shift rotated by the estimated relative heading;
* :class:`CompactForm` ("compact"): also the target's motion since its keyframe folded in
  (no variable per detection), once the pair has been in the graph ``compact_settle_s``;
* :class:`AuxiliaryForm` ("auxiliary"): a pose variable per robot and detection time on both
  sides, tied to its keyframe by the odometry offset;
* :class:`CustomFactorForm` ("custom"): one ``gtsam.CustomFactor`` with both offsets folded in;
* :class:`SelfCalibratingRangeForm` (``self_calibrate_range``): auxiliary poses and the
  range-scale factor of :mod:`selfcal`;
* :class:`ConstantLandmarkForm`: detections of an anchor held constant (``landmark_model``
  "constant", or "auto" live), a unary factor on the observer's keyframe, whatever the form.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import gtsam
import numpy as np

from . import selfcal as _selfcal
from .factors import (
    bearing_range_factor,
    keyframe_range_bearings,
    known_point_range_bearing_factor,
    pose_key,
    range_bearing_factor,
)
from .increment import TIME_TOLERANCE_S, GraphIncrement
from .joining import WaitingDetection
from .keyframes import AuxiliaryPoses
from .odometry import deltas_with_cov
from .settings import DetectionSettings, NoiseSettings, SelfCalSettings
from .state import GraphState, RobotState

__all__ = [
    "AuxiliaryForm",
    "CompactForm",
    "ConstantLandmarkForm",
    "CustomFactorForm",
    "DetectionForm",
    "JOINING_TARGET_GRID_S",
    "KeyframeForm",
    "ReadyDetection",
    "SelfCalibratingRangeForm",
    "choose_detection_form",
]

_EPS_T = TIME_TOLERANCE_S

#: around a join (a pair's first ``compact_settle_s``), target-pose grids are at most this fine,
#: s: a grid pose between keyframes, tied to its keyframe by the odometry, keeps what the
#: target's path says about its heading, which may be all that determines a joining robot
JOINING_TARGET_GRID_S = 0.5


@dataclass
class ReadyDetection:
    """A detection ready for the graph: observer (robot, keyframe index), target robot and
    keyframe index (None for a landmark), range/bearing sigmas (m, rad), the landmark's key."""

    p: WaitingDetection
    ro: RobotState
    ja: int
    rt: RobotState | None
    jb: int | None
    sr: float
    sb: float
    tkey: int | None


class DetectionForm:
    """One way of turning ready detections into factors (see the module doc)."""

    def __init__(self, noise: NoiseSettings, state: GraphState, aux: AuxiliaryPoses) -> None:
        self.noise = noise
        self.state = state
        self.aux = aux

    def add(self, d: ReadyDetection, inc: GraphIncrement, t: float) -> None:
        """Take detection ``d`` of the tick at ``t`` (s): its factor into ``inc`` now or at :meth:`flush`."""
        raise NotImplementedError

    def flush(self, inc: GraphIncrement) -> None:
        """Build what :meth:`add` collected (forms that build at once have nothing to do)."""

    def _emit(self, d: ReadyDetection, factor: gtsam.NonlinearFactor, inc: GraphIncrement) -> None:
        self.state.counts["used_landmark" if d.rt is None else "used_robot"] += 1
        inc.add_detection_factor(d.p.observer, d.p.det, factor)

    def _exact(self, d: ReadyDetection, okey: int, tkey: int) -> gtsam.NonlinearFactor:
        """The range/bearing factor between two pose variables at the detection's own time."""
        n = self.noise
        return range_bearing_factor(
            okey,
            tkey,
            np.zeros(3),
            np.zeros(3),
            d.p.det.range_m,
            d.p.det.bearing_rad,
            d.sr,
            d.sb,
            n.robust,
            n.huber_k,
            is_landmark=d.rt is None,
        )


class ConstantLandmarkForm(DetectionForm):
    """A detection of an anchor held constant: a unary factor on the observer's keyframe, the
    anchor's sigma added to the measurement's."""

    def __init__(
        self,
        noise: NoiseSettings,
        detections: DetectionSettings,
        state: GraphState,
        aux: AuxiliaryPoses,
        landmarks: dict,
    ) -> None:
        super().__init__(noise, state, aux)
        self.sigma_floor_m = detections.landmark_sigma_floor_m
        self.landmarks = landmarks

    def add(self, d: ReadyDetection, inc: GraphIncrement, t: float) -> None:
        n, p, ro = self.noise, d.p, d.ro
        lm = self.landmarks[p.target]
        sl = max(lm.sigma_m, self.sigma_floor_m)
        d_a = np.array(ro.track.delta(ro.kf_t[d.ja], p.t))
        self._emit(
            d,
            known_point_range_bearing_factor(
                pose_key(ro.rid, d.ja),
                d_a,
                np.array([lm.x_m, lm.y_m]),
                p.det.range_m,
                p.det.bearing_rad,
                math.hypot(d.sr, sl),
                math.hypot(d.sb, sl / max(p.det.range_m, 0.1)),
                n.robust,
                n.huber_k,
            ),
            inc,
        )


class AuxiliaryForm(DetectionForm):
    """A pose variable per robot and detection time on both sides (exact)."""

    def add(self, d: ReadyDetection, inc: GraphIncrement, t: float) -> None:
        okey, tkey = self._keys(d, inc)
        self._emit(d, self._exact(d, okey, tkey), inc)

    def _keys(self, d: ReadyDetection, inc: GraphIncrement) -> tuple[int, int]:
        okey = self.aux.key(d.ro, d.ja, d.p.t, inc)
        tkey = d.tkey if d.rt is None else self.aux.key(d.rt, d.jb, d.p.t, inc)
        return okey, tkey


class SelfCalibratingRangeForm(AuxiliaryForm):
    """Auxiliary poses and the self-calibrating range factor (:func:`selfcal.range_detection_factor`)."""

    def __init__(self, noise: NoiseSettings, selfcal: SelfCalSettings, state: GraphState, aux: AuxiliaryPoses) -> None:
        super().__init__(noise, state, aux)
        self.selfcal = selfcal

    def add(self, d: ReadyDetection, inc: GraphIncrement, t: float) -> None:
        okey, tkey = self._keys(d, inc)
        st = self.state
        self._emit(
            d,
            _selfcal.range_detection_factor(
                self.selfcal,
                self.noise,
                st.scale_keys,
                st.key_exists,
                inc,
                t,
                d.ro.rid,
                None if d.rt is None else d.rt.rid,
                okey,
                tkey,
                d.p.det,
                d.sr,
                d.sb,
            ),
            inc,
        )


class CustomFactorForm(DetectionForm):
    """One ``gtsam.CustomFactor`` per detection with both odometry offsets folded in (exact, slow)."""

    def add(self, d: ReadyDetection, inc: GraphIncrement, t: float) -> None:
        n, p, ro, rt = self.noise, d.p, d.ro, d.rt
        d_a = np.array(ro.track.delta(ro.kf_t[d.ja], p.t))
        d_b = None if rt is None else np.array(rt.track.delta(rt.kf_t[d.jb], p.t))
        self._emit(
            d,
            range_bearing_factor(
                pose_key(ro.rid, d.ja),
                d.tkey if rt is None else pose_key(rt.rid, d.jb),
                d_a,
                d_b,
                p.det.range_m,
                p.det.bearing_rad,
                d.sr,
                d.sb,
                n.robust,
                n.huber_k,
                is_landmark=rt is None,
            ),
            inc,
        )


def _fill_offsets(queries, d_out: np.ndarray, cov_out: np.ndarray) -> None:
    """Rows of ``d_out`` (N, 3) and ``cov_out`` (N, 3, 3): each query (row, robot, t0, t1) gets
    the robot's odometry offset from t0 to t1 (s) and its covariance, all in one numpy pass;
    rows with t1 at t0 are left as they are (zero)."""
    rows, asks = [], []
    for row, r, t0, t1 in queries:
        if abs(t1 - t0) > _EPS_T:
            rows.append(row)
            asks.append((r.track, t0, t1))
    if rows:
        d, c = deltas_with_cov(asks)
        d_out[rows] = d
        cov_out[rows] = c


class _FromObserverKeyframe(DetectionForm):
    """Detections measured from the observer's keyframe, built together at :meth:`flush`: their
    odometry offsets and polar re-expressions computed for all at once in numpy
    (:func:`keyframe_range_bearings`; per detection only the gtsam objects are built in Python).
    Subclasses choose the target's key (:meth:`_target`)."""

    def __init__(
        self, noise: NoiseSettings, detections: DetectionSettings, state: GraphState, aux: AuxiliaryPoses
    ) -> None:
        super().__init__(noise, state, aux)
        self.settle_s = detections.compact_settle_s
        self.heading_sigma_rad = detections.compact_heading_sigma_rad
        self._ready: list[ReadyDetection] = []

    def add(self, d: ReadyDetection, inc: GraphIncrement, t: float) -> None:
        self._ready.append(d)

    def _settled(self, ro: RobotState, rt: RobotState, t: float) -> bool:
        """Both robots in the graph for ``compact_settle_s`` before ``t``: around a join a robot may
        be determined only by what a moving target's path says about that target's heading,
        which a shift rotated by an estimated heading drops."""
        return t >= max(ro.joined_at, rt.joined_at) + self.settle_s

    def _target(self, d: ReadyDetection, t_kf: float, inc: GraphIncrement) -> tuple[int | None, bool, float | None]:
        """The target's side of robot detection ``d`` (not at the target's keyframe time
        ``t_kf``): (its key, or None for a pose at the detection time made later; whether the
        key is not the target's pose at the detection time, the shift carrying the rest of its
        motion; the time (s) from which that offset is needed, None when no offset is)."""
        cached = self.aux.cached(d.rt.rid, d.jb, d.p.t)
        if cached is not None:
            return cached, False, None
        return None, False, t_kf

    def flush(self, inc: GraphIncrement) -> None:
        ready, self._ready = self._ready, []
        if not ready:
            return
        n = len(ready)
        tkeys = [d.tkey for d in ready]
        shift_xy, shift_cov = np.zeros((n, 2)), np.zeros((n, 2, 2))
        need: list[tuple[int, RobotState, float, float]] = []
        settled = [False] * n
        for i, d in enumerate(ready):
            if d.rt is None:
                continue
            t_kf = d.rt.kf_t[d.jb]
            if abs(d.p.t - t_kf) <= _EPS_T:
                tkeys[i] = pose_key(d.rt.rid, d.jb)
                continue
            key, settled[i], t_from = self._target(d, t_kf, inc)
            if key is not None:
                tkeys[i] = key
            if t_from is not None:
                need.append((i, d.rt, t_from, d.p.t))
        # one pass for both sides' odometry offsets (rows n + i: the target's): the observer's
        # offset from its keyframe to each detection time (zero at the keyframe), the target's from its key
        offsets, offsets_cov = np.zeros((2 * n, 3)), np.zeros((2 * n, 3, 3))
        _fill_offsets(
            itertools.chain(
                ((i, d.ro, d.ro.kf_t[d.ja], d.p.t) for i, d in enumerate(ready)),
                ((n + i, r, t0, t1) for i, r, t0, t1 in need),
            ),
            offsets,
            offsets_cov,
        )
        d_a, cov_a, d_b, cov_b = offsets[:n], offsets_cov[:n], offsets[n:], offsets_cov[n:]
        shifted = []
        for i, rt, _, t_det in need:
            if settled[i]:
                shifted.append(i)
            else:
                tkeys[i] = self.aux.key(rt, ready[i].jb, t_det, inc, (d_b[i], cov_b[i]))
        if shifted:
            self._shifts(ready, tkeys, np.array(shifted), d_b, cov_b, shift_xy, shift_cov)
        r, b, cov, zero = keyframe_range_bearings(
            d_a,
            cov_a,
            np.array([d.p.det.range_m for d in ready]),
            np.array([d.p.det.bearing_rad for d in ready]),
            np.array([d.sr for d in ready]),
            np.array([d.sb for d in ready]),
            shift_xy,
            shift_cov,
        )
        r_l, b_l = r.tolist(), b.tolist()
        nz = self.noise
        for i, d in enumerate(ready):
            if zero[i]:
                f = self._degenerate(d, tkeys[i], settled[i], inc)
            else:
                f = bearing_range_factor(
                    pose_key(d.ro.rid, d.ja),
                    tkeys[i],
                    b_l[i],
                    r_l[i],
                    cov[i],
                    nz.robust,
                    nz.huber_k,
                    is_landmark=d.p.is_landmark,
                )
            self._emit(d, f, inc)

    def _shifts(
        self,
        ready: list[ReadyDetection],
        target_keys: list[int],
        rows: np.ndarray,
        d: np.ndarray,
        cov: np.ndarray,
        shift_xy: np.ndarray,
        shift_cov: np.ndarray,
    ) -> None:
        """Rows ``rows`` (M,) of the target shifts (N, 2) and their covariances (N, 2, 2) of the
        detections ``ready[i]`` (of N), i in ``rows``: each target's motion from the pose
        ``target_keys[i]`` (its keyframe, or its pose on the grid), whose odometry offset is
        ``d[i]`` (3,) with covariance ``cov[i]`` (3, 3), as a point shift in the observer's
        keyframe frame: the translation rotated by the current estimate of the two poses'
        relative heading (for a grid pose, its heading when it was created; the solver's
        estimates of auxiliary poses are not cached), with the odometry covariance and
        ``compact_heading_sigma_rad`` on that heading. Rows whose target did not move stay zero."""
        estimates = self.state.estimates
        phi = np.empty(len(rows))
        for m, i in enumerate(rows.tolist()):
            r, key = ready[i], target_keys[i]
            heading = self.aux.heading(key)
            if heading is None:
                heading = estimates[key][2]
            phi[m] = heading - estimates[pose_key(r.ro.rid, r.ja)][2]
        dx, dy = d[rows, 0], d[rows, 1]
        moved = np.abs(dx) + np.abs(dy) >= 1e-12
        c, sn = np.cos(phi), np.sin(phi)
        sx, sy = c * dx - sn * dy, sn * dx + c * dy
        rot = np.empty((len(rows), 2, 2))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = c, -sn, sn, c
        perp = np.stack([-sy, sx], axis=1)
        sh = self.heading_sigma_rad
        cov_xy = rot @ cov[rows, :2, :2] @ rot.transpose(0, 2, 1) + (sh * sh) * (perp[:, :, None] * perp[:, None, :])
        keep = rows[moved]
        shift_xy[keep, 0], shift_xy[keep, 1] = sx[moved], sy[moved]
        shift_cov[keep] = cov_xy[moved]

    def _degenerate(self, d: ReadyDetection, tkey: int, settled: bool, inc: GraphIncrement) -> gtsam.NonlinearFactor:
        """A detection whose target, re-expressed from the observer's keyframe, lies at that
        keyframe's own position (no bearing there): the exact form with auxiliary poses at the
        detection time on both sides (a settled target key is replaced by the target's pose at
        the detection time)."""
        if settled:
            tkey = self.aux.key(d.rt, d.jb, d.p.t, inc)
        okey = self.aux.key(d.ro, d.ja, d.p.t, inc)
        return self._exact(d, okey, tkey)


class KeyframeForm(_FromObserverKeyframe):
    """The keyframe form, the target's pose variables on a grid of ``grid_s`` after its keyframe
    (0: at each detection's own time)."""

    def __init__(
        self, noise: NoiseSettings, detections: DetectionSettings, state: GraphState, aux: AuxiliaryPoses, grid_s: float
    ) -> None:
        super().__init__(noise, detections, state, aux)
        self.grid_s = grid_s

    def _target(self, d: ReadyDetection, t_kf: float, inc: GraphIncrement) -> tuple[int | None, bool, float | None]:
        if self.grid_s > 0.0:
            g = self.grid_s if self._settled(d.ro, d.rt, d.p.t) else min(self.grid_s, JOINING_TARGET_GRID_S)
            t_grid = t_kf + math.floor((d.p.t - t_kf) / g + 1e-9) * g
            if d.p.t - t_grid > _EPS_T:  # between grid times: the pose at the one before, and a shift
                return self.aux.key(d.rt, d.jb, t_grid, inc), True, t_grid
            return None, False, t_kf
        return super()._target(d, t_kf, inc)


class CompactForm(_FromObserverKeyframe):
    """The compact form: a settled pair's target at its keyframe, its motion since as a shift."""

    def _target(self, d: ReadyDetection, t_kf: float, inc: GraphIncrement) -> tuple[int | None, bool, float | None]:
        if self._settled(d.ro, d.rt, d.p.t):
            return pose_key(d.rt.rid, d.jb), True, t_kf
        return super()._target(d, t_kf, inc)


def choose_detection_form(
    noise: NoiseSettings,
    detections: DetectionSettings,
    selfcal: SelfCalSettings,
    state: GraphState,
    aux: AuxiliaryPoses,
    target_grid_s: float,
) -> DetectionForm:
    """The form the settings ask for (``target_grid_s``: the keyframe form's resolved grid, s)."""
    form = detections.detection_factor
    if form == "custom":
        return CustomFactorForm(noise, state, aux)
    if selfcal.self_calibrate_range:
        return SelfCalibratingRangeForm(noise, selfcal, state, aux)
    if form == "keyframe":
        return KeyframeForm(noise, detections, state, aux, target_grid_s)
    if form == "compact":
        return CompactForm(noise, detections, state, aux)
    return AuxiliaryForm(noise, state, aux)
