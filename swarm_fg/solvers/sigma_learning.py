"""Sensor sigmas learned from a run's own detection residuals (no ground truth).

A solution of the whole log predicts every detection: the observer's and the target's poses at
the detection's sample time are their keyframe poses before it composed with their own
odometry up to that time, and the prediction is the range and bearing between them (as
:func:`swarm_fg.models.sensor.predict_range_bearing`, for all detections at once; a landmark target
sits at its surveyed position). The differences to the measured range and bearing are the run's residuals, from which
:func:`fit_sigmas` fits the estimator's range/bearing model

    sigma_range(r) = sigma_range_m + sigma_range_per_m * r,    sigma_bearing = sigma_bearing_rad

(``sigma_range_m`` at least :data:`RANGE_FLOOR_M`, ``sigma_bearing_rad`` at least
:data:`BEARING_FLOOR_RAD`) by maximum likelihood on the inliers (iterative clipping at ``clip_sigmas`` of the current
model, corrected for the clipping's truncation), so blind-spot outliers and misattributed peaks
do not inflate it. The sigmas are the root mean square about zero of the Gaussian core: a
bias the estimator does not model (a beacon's brightness, a bearing offset) is an error it has
to be told about.

Residuals at a solution that the same detections fitted are a little smaller than the errors
(the estimate took dof from them); with odometry much tighter than the detections, as in the
swarm, that share is small, and ``benchmarks/bench_learn_sigmas.py`` measures what is left
against the simulator's own noise model.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.optimize import minimize

from ..calibration.noise import robust_sigma, truncation_factor
from ..core.blas import single_thread_blas
from ..core.convert import wrap_angle
from ..core.errors import EstimationError
from ..core.estimate import SwarmEstimate
from ..core.events import Landmark, Scan
from ..core.run import RunLog
from ..graph.odometry import OdometryTrack, compose_delta, deltas_with_cov
from ..graph.settings import NoiseSettings, OdometrySettings

__all__ = [
    "DetectionResiduals",
    "LearnedSigmas",
    "OnlineSigmas",
    "detection_residuals",
    "detection_rows",
    "residuals_of",
    "fit_sigmas",
    "keyframe_gap_s",
    "MIN_DETECTIONS",
]

#: fewer usable residuals than this and no sigma is learned (the fit would be noise itself)
MIN_DETECTIONS = 50
#: the learned range sigma's constant term and the bearing sigma are at least these (m, rad): a
#: noise-free simulation would otherwise give factors as tight as float rounding
RANGE_FLOOR_M = 1e-3
BEARING_FLOOR_RAD = 1e-3


@dataclass(frozen=True)
class DetectionResiduals:
    """Residuals of a run's detections at a solution, each (N,): predicted range (m), measured
    minus predicted range (m) and bearing (rad, wrapped to (-pi, pi])."""

    range_pred_m: np.ndarray
    range_err_m: np.ndarray
    bearing_err_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.range_pred_m)


@dataclass(frozen=True)
class LearnedSigmas:
    """The fitted sensor model (units as :class:`~swarm_fg.graph.settings.NoiseSettings`) and the
    sample it came from."""

    sigma_range_m: float
    sigma_range_per_m: float
    sigma_bearing_rad: float
    n_detections: int  #: residuals used
    n_range_inliers: int
    n_bearing_inliers: int

    def applied_to(self, noise: NoiseSettings) -> NoiseSettings:
        """``noise`` with these sigmas (its kernel and correlation model kept)."""
        return replace(
            noise,
            sigma_range_m=self.sigma_range_m,
            sigma_range_per_m=self.sigma_range_per_m,
            sigma_bearing_rad=self.sigma_bearing_rad,
        )

    def summary(self) -> dict[str, float | int]:
        """JSON-ready figures (``info["learned_sigmas"]`` of a batch estimate)."""
        return asdict(self)


def _tracks(run: RunLog) -> dict[int, OdometryTrack]:
    tracks = {}
    for rid, (t, v, w) in run.odometry_by_robot().items():
        t, v, w = (np.asarray(a, dtype=float) for a in (t, v, w))
        ok = np.isfinite(t) & np.isfinite(v) & np.isfinite(w)
        t, v, w = t[ok], v[ok], w[ok]
        if len(t) == 0:
            continue
        keep = np.concatenate(([True], np.diff(t) > 0))  # strictly increasing, as add_many needs
        tr = OdometryTrack(rid, OdometrySettings().noise_params())
        tr.add_many(t[keep], v[keep], w[keep])
        tracks[rid] = tr
    return tracks


def keyframe_gap_s(keyframe_interval_s: float) -> float:
    """How long after its keyframe (s) a detection may be predicted from it with the odometry:
    two keyframe intervals, at least 2 s (a robot's keyframes are that far apart at most, but
    for gaps in its odometry)."""
    return max(2.0, 2.0 * keyframe_interval_s)


#: one detection for :func:`residuals_of`: (observer id, target id, sample time s, range m, bearing rad)
DetectionRow = tuple[int, int, float, float, float]


def detection_rows(scans: Iterable[Scan]) -> list[DetectionRow]:
    """The usable detections of ``scans`` with an identity other than their observer, as rows."""
    rows = []
    for scan in scans:
        for d in scan.detections:
            if d.target is not None and d.target != scan.robot and d.is_usable():
                rows.append((scan.robot, d.target, d.t, d.range_m, d.bearing_rad))
    return rows


def detection_residuals(
    run: RunLog,
    estimate: SwarmEstimate,
    landmarks: Mapping[int, Landmark] | None = None,
    max_gap_s: float = 2.0,
) -> DetectionResiduals:
    """Residuals of ``run``'s detections at ``estimate`` (its keyframe poses, world frame), the
    poses between keyframes from ``run``'s own odometry as recorded (:func:`residuals_of`, with
    ``max_gap_s``). ``landmarks``: id -> surveyed landmark (landmark mode), or None. The
    estimate's self-calibrated range scales (``info["range_scale"]``, ``info["beacon_scale"]``:
    measured = observer's scale x target beacon's x true range) divide the measured ranges, so
    the fit holds the sensor's noise, not the scale errors the estimate already found; its
    odometry scales are not applied (a second-order effect over a keyframe gap)."""
    trajs = {rid: (tr.t, tr.poses) for rid, tr in estimate.trajectories.items()}
    return residuals_of(
        _scale_corrected(detection_rows(run.scans), estimate.info), _tracks(run), trajs, landmarks, max_gap_s
    )


def _scale_corrected(rows: list[DetectionRow], info: Mapping) -> list[DetectionRow]:
    """``rows`` with each range divided by the estimated receiver and beacon scales (1 where none)."""
    receiver = {int(k): float(v[0]) for k, v in (info.get("range_scale") or {}).items()}
    beacon = {int(k): float(v[0]) for k, v in (info.get("beacon_scale") or {}).items()}
    if not receiver and not beacon:
        return rows
    return [(o, tgt, t, r / (receiver.get(o, 1.0) * beacon.get(tgt, 1.0)), b) for o, tgt, t, r, b in rows]


def residuals_of(
    rows: Sequence[DetectionRow],
    tracks: Mapping[int, OdometryTrack],
    keyframes: Mapping[int, tuple[np.ndarray, np.ndarray]],
    landmarks: Mapping[int, Landmark] | None = None,
    max_gap_s: float = 2.0,
) -> DetectionResiduals:
    """Residuals of detection ``rows`` at keyframe poses ``keyframes`` (robot id -> (times (K,) s,
    increasing; poses (K, 3) world frame)), each pose between keyframes being the keyframe's
    composed with the robot's odometry ``tracks`` up to the sample time.

    A row counts when its observer and its target (a robot of ``keyframes``, or a landmark of
    ``landmarks``) both have a keyframe at most ``max_gap_s`` s before the sample time and
    odometry from it; the others are left out.
    """
    lms = dict(landmarks or {})
    rows = [r for r in rows if r[0] in keyframes and (r[1] in keyframes or r[1] in lms)]
    n = len(rows)
    poses = {0: np.full((n, 3), np.nan), 1: np.full((n, 3), np.nan)}  # observer, robot target
    queries: list[tuple[OdometryTrack, float, float]] = []
    slots: list[tuple[int, int, np.ndarray]] = []  # (which, index, keyframe pose)
    for i, (obs, tgt, t, _, _) in enumerate(rows):
        for which, rid in ((0, obs), (1, tgt)):
            if which == 1 and rid not in keyframes:
                continue  # a landmark
            (kf_t, kf_poses), track = keyframes[rid], tracks.get(rid)
            k = int(np.searchsorted(kf_t, t, side="right")) - 1
            if track is None or k < 0 or t - kf_t[k] > max_gap_s:
                continue
            t_first, t_last = track.t_first, track.t_last
            if t_first is None or t_last is None or kf_t[k] < t_first or t > t_last + max_gap_s:
                continue
            queries.append((track, float(kf_t[k]), float(t)))
            slots.append((which, i, kf_poses[k]))
    if queries:
        deltas, _ = deltas_with_cov(queries)
        for (which, i, p0), d in zip(slots, deltas, strict=True):
            poses[which][i] = compose_delta(p0, d)
    target_xy = poses[1][:, :2].copy()
    for i, row in enumerate(rows):
        if row[1] not in keyframes:
            lm = lms[row[1]]
            target_xy[i] = (lm.x_m, lm.y_m)
    ok = np.isfinite(poses[0]).all(axis=1) & np.isfinite(target_xy).all(axis=1)
    o, q = poses[0][ok], target_xy[ok]
    dx, dy = q[:, 0] - o[:, 0], q[:, 1] - o[:, 1]
    r_pred = np.hypot(dx, dy)
    b_pred = np.arctan2(dy, dx) - o[:, 2]
    meas = np.array([(r[3], r[4]) for r in rows], dtype=float).reshape(n, 2)[ok]
    r_err = meas[:, 0] - r_pred
    b_err = wrap_angle(meas[:, 1] - b_pred)
    return DetectionResiduals(r_pred, r_err, b_err)


def _fit_range(r: np.ndarray, e: np.ndarray, clip: float, factor: float) -> tuple[float, float, int]:
    """ML fit of sigma(r) = a + b r on the clipped residuals; returns (a, b, inliers)."""
    start = robust_sigma(e, clip)
    a = max(math.hypot(start.sigma, start.center), RANGE_FLOOR_M)  # about zero: a bias counts as error
    b = 0.0
    mask = np.zeros(len(e), dtype=bool)
    r_scale = float(np.median(r)) or 1.0

    def nll(x: np.ndarray, rr: np.ndarray, ee: np.ndarray) -> tuple[float, np.ndarray]:
        s = x[0] + x[1] * rr
        w = 1.0 / s - ee * ee / s**3
        return float(np.sum(np.log(s) + 0.5 * (ee / s) ** 2)), np.array([w.sum(), (w * rr).sum()])

    with single_thread_blas():  # a 2-parameter fit: BLAS threads only cost their start-up
        for _ in range(30):
            new_mask = np.abs(e) <= clip * (a + b * r)
            if new_mask.sum() < 3:
                break
            res = minimize(
                nll,
                np.array([a, b * r_scale]),
                args=(r[new_mask] / r_scale, e[new_mask]),
                jac=True,
                method="L-BFGS-B",
                bounds=[(RANGE_FLOOR_M, 100.0), (0.0, 100.0)],
            )
            a, b = float(res.x[0]) / factor, float(res.x[1]) / r_scale / factor
            if np.array_equal(new_mask, mask):
                break
            mask = new_mask
    return max(a, RANGE_FLOOR_M), b, int(mask.sum())


def fit_sigmas(res: DetectionResiduals, clip_sigmas: float = 3.0) -> LearnedSigmas:
    """The estimator's sensor sigmas fitted to ``res`` (see the module docstring).

    Raises :class:`~swarm_fg.core.errors.EstimationError` when fewer than
    :data:`MIN_DETECTIONS` residuals are finite."""
    ok = np.isfinite(res.range_pred_m) & np.isfinite(res.range_err_m) & np.isfinite(res.bearing_err_rad)
    ok &= res.range_pred_m > 0
    if ok.sum() < MIN_DETECTIONS:
        raise EstimationError(
            f"learning the sensor sigmas needs at least {MIN_DETECTIONS} detections with a predicted "
            f"observer and target, got {int(ok.sum())}"
        )
    r, e, be = res.range_pred_m[ok], res.range_err_m[ok], res.bearing_err_rad[ok]
    factor = truncation_factor(clip_sigmas)
    a, b, n_r = _fit_range(r, e, clip_sigmas, factor)
    bs = robust_sigma(be, clip_sigmas)
    sigma_b = max(math.hypot(bs.sigma, bs.center), BEARING_FLOOR_RAD)
    return LearnedSigmas(a, b, sigma_b, int(ok.sum()), n_r, bs.n_inliers)


class OnlineSigmas:
    """The live tracker's sensor sigmas, re-fitted as the run goes (causal, no ground truth).

    Detections are noted as they arrive. At each update, those at least ``settle_s`` s old are
    predicted from the smoother's current estimate (:func:`residuals_of`) and their residuals join
    a buffer of the newest ``keep`` ones; once it holds ``min_residuals``, :meth:`update` returns
    the model fitted to it (:func:`fit_sigmas`), which the tracker gives to the detections it
    builds from then on. Updates are due every ``settle_s`` s until the first fit (the factors
    built before it keep the configured sigmas for good); after it, the buffer is refilled every
    ``predict_every_s`` s (default ``every_s``; a fixed-lag smoother needs its detections predicted
    before their keyframes leave the window) and re-fitted every ``every_s`` s. Residuals at a
    causal estimate carry its error too, so these sigmas lean large.
    """

    def __init__(
        self,
        every_s: float,
        settle_s: float = 2.0,
        min_residuals: int = 150,
        keep: int = 5000,
        predict_every_s: float | None = None,
    ) -> None:
        self.every_s = float(every_s)
        self.settle_s = float(settle_s)
        self.predict_every_s = self.every_s if predict_every_s is None else float(predict_every_s)
        self.min_residuals = max(int(min_residuals), MIN_DETECTIONS)
        self._rows: list[DetectionRow] = []  # noted, not yet predicted
        self._res: list[DetectionResiduals] = []
        self._n_res = 0
        self.keep = int(keep)
        self._next_t = -math.inf  # the next update
        self._next_fit_t = -math.inf  # the next re-fit, once there is a fit
        #: every fit so far: (run time s, LearnedSigmas)
        self.fits: list[tuple[float, LearnedSigmas]] = []

    def note(self, scan: Scan) -> None:
        """Remember the usable detections of an arriving scan."""
        self._rows.extend(detection_rows((scan,)))

    def due(self, t: float) -> bool:
        """Whether an update is due at run time ``t`` (s)."""
        if self._next_t == -math.inf:
            self._next_t = t + self.settle_s
        return t >= self._next_t

    def horizon(self, t: float) -> float | None:
        """The earliest sample time (s) of the detections an update at ``t`` would predict, None
        if there are none (the keyframes older than that are not needed)."""
        cut = t - self.settle_s
        times = [r[2] for r in self._rows if r[2] <= cut]
        return min(times) if times else None

    def update(
        self,
        t: float,
        tracks: Mapping[int, OdometryTrack],
        keyframes: Mapping[int, tuple[np.ndarray, np.ndarray]],
        landmarks: Mapping[int, Landmark] | None = None,
        max_gap_s: float = 2.0,
    ) -> LearnedSigmas | None:
        """Predict the settled detections at ``keyframes`` (as :func:`residuals_of`, with
        ``max_gap_s``) and, when due, re-fit; returns the new model, or None (no re-fit due, or
        too few residuals buffered)."""
        cut = t - self.settle_s
        settled = [r for r in self._rows if r[2] <= cut]
        self._rows = [r for r in self._rows if r[2] > cut]
        if settled:
            res = residuals_of(settled, tracks, keyframes, landmarks, max_gap_s)
            if len(res):
                self._res.append(res)
                self._n_res += len(res)
        while self._n_res > self.keep:  # drop the oldest
            first, extra = self._res[0], self._n_res - self.keep
            if len(first) <= extra:
                self._res.pop(0)
                self._n_res -= len(first)
            else:
                self._res[0] = DetectionResiduals(
                    first.range_pred_m[extra:], first.range_err_m[extra:], first.bearing_err_rad[extra:]
                )
                self._n_res -= extra
        if self.fits and t < self._next_fit_t - 1e-9:
            self._next_t = min(t + self.predict_every_s, self._next_fit_t)
            return None
        if self._n_res < self.min_residuals:
            self._next_t = t + self.settle_s  # until the first fit: as soon as enough are in
            return None
        joined = DetectionResiduals(
            *(
                np.concatenate([getattr(r, f) for r in self._res])
                for f in ("range_pred_m", "range_err_m", "bearing_err_rad")
            )
        )
        fit = fit_sigmas(joined)
        self.fits.append((t, fit))
        self._next_fit_t = t + self.every_s
        self._next_t = min(t + self.predict_every_s, self._next_fit_t)
        return fit
