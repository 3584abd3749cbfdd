"""Range/bearing noise characterisation (the paper's 61 cm procedure, its Fig. 4).

Two robots sit a known distance apart and one rotates in place; every detection of the other
gives one range sample (true range known) and one bearing sample. From them:

* ``sigma_range_all_m``: standard deviation of all ranges (the paper's 18.6 cm, outliers in);
* ``sigma_range_robust_m``: the Gaussian core without outliers, by iterative 3-sigma clipping
  around the median started from the MAD (corrected for the clipping's truncation), or with a
  fixed threshold like the paper's "> 90 cm" (its 7.2 cm);
* ``sigma_bearing_rad``: the same robust estimate for the wrapped bearing errors, where the
  true bearing comes from ground truth when the log has it, else from the observer's own
  rotation integrated from odometry (bearing = b0 - heading change, b0 fitted as a running
  circular mean so slow drift does not count; wheel slip of a *rotating observer* still leaks
  into it — in the simulator 3.4 deg instead of 1.1 deg — so prefer ground truth, or the
  static robot as the observer, for sigma_bearing);
* recommendations: the robust sigmas for an estimator with a robust kernel, the full sigma for
  a purely Gaussian one (the UKF), and the kernel with its width ``k`` (in sigmas): the
  estimator's default kernel (:data:`DEFAULT_ROBUST_KERNEL`). For Huber the width is Huber's
  minimax threshold for the measured outlier fraction, ``2 phi(k)/k - 2 (1 - Phi(k)) = eps / (1 -
  eps)`` (Huber 1964; reported as ``huber_minimax_k`` whatever the kernel); a redescending kernel
  (Cauchy, Geman-McClure, Tukey) gives gross outliers a weight near 0 whatever their share, so its
  width is the default one (:data:`DEFAULT_ROBUST_WIDTH`).

Pure functions: arrays in, a :class:`NoiseCharacterisation` out; :func:`pair_samples` pulls
the samples of one observer/target pair out of a :class:`~swarm_fg.core.run.RunLog`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..core.convert import wrap_angle
from ..core.errors import CalibrationError, InputError
from ..core.events import GroundTruth, Odometry
from ..core.run import RunLog
from .files import CalibrationFile

__all__ = [
    "RobustStats",
    "PairSamples",
    "NoiseCharacterisation",
    "robust_sigma",
    "spread_sigma",
    "huber_minimax_k",
    "recommended_kernel_width",
    "DEFAULT_ROBUST_KERNEL",
    "DEFAULT_ROBUST_WIDTH",
    "pair_samples",
    "characterise_noise",
    "calibrate_noise_run",
]

log = logging.getLogger(__name__)

_MAD_TO_SIGMA = 1.4826
#: the sweep reports a direction per 2-degree servo step (its RawData rows)
SWEEP_DIRECTION_STEP_RAD = math.radians(2.0)


@dataclass(frozen=True)
class RobustStats:
    """Location and scale of a sample's Gaussian core, with its outliers."""

    center: float  #: mean of the inliers
    sigma: float  #: standard deviation of the inliers (truncation-corrected when clipped)
    n_inliers: int
    n_outliers: int
    threshold: float  #: |x - center| beyond which a sample counted as an outlier (same unit as x)
    inlier_mask: np.ndarray  #: (N,) bool


def truncation_factor(c: float) -> float:
    """Std of a standard normal truncated to [-c, c] (the factor a clipped sample's std is
    divided by)."""
    from scipy.stats import norm

    mass = 2.0 * norm.cdf(c) - 1.0
    return math.sqrt(max(1.0 - 2.0 * c * norm.pdf(c) / mass, 1e-12))


def robust_sigma(x: np.ndarray, clip_sigmas: float = 3.0, max_iter: int = 50) -> RobustStats:
    """Gaussian core of ``x`` (N,) by iterative clipping at ``clip_sigmas`` around the median.

    Starts from the MAD scale; each pass keeps ``|x - median(inliers)| <= clip_sigmas * sigma``
    and re-estimates sigma as the inliers' standard deviation divided by the truncated-normal
    factor, so an outlier-free Gaussian sample gives an unbiased sigma.
    """
    x = np.asarray(x, dtype=float).ravel()
    if x.size < 3:
        raise CalibrationError(f"need at least 3 samples for a robust spread, got {x.size}")
    center = float(np.median(x))
    sigma = _MAD_TO_SIGMA * float(np.median(np.abs(x - center)))
    if sigma == 0.0:
        sigma = float(np.std(x)) or 1e-12
    factor = truncation_factor(clip_sigmas)
    mask = np.ones(x.size, dtype=bool)
    for _ in range(max_iter):
        new_mask = np.abs(x - center) <= clip_sigmas * sigma
        if new_mask.sum() < 3:
            break
        center = float(np.median(x[new_mask]))
        sigma = float(np.std(x[new_mask], ddof=1)) / factor
        if np.array_equal(new_mask, mask):
            break
        mask = new_mask
    mask = np.abs(x - center) <= clip_sigmas * sigma
    return RobustStats(float(np.mean(x[mask])), sigma, int(mask.sum()), int((~mask).sum()), clip_sigmas * sigma, mask)


def spread_sigma(x: np.ndarray, gross_sigmas: float = 5.0, resolution: float = 0.0) -> tuple[float, int]:
    """Standard deviation of ``x`` (N,) without gross outliers, for errors that need not be
    Gaussian (e.g. two modes): samples farther than ``gross_sigmas`` interquartile sigmas
    (IQR / 1.349) from the median are dropped, the rest keep their full spread. ``resolution``
    is the step of a quantised measurement (the sweep's 2-degree direction grid): the scale is
    at least that step's own spread, step / sqrt(12), since the IQR of quantised errors can
    span a single step and would call the neighbouring step outliers. Returns (sigma, number
    dropped), sigma in the unit of ``x``."""
    x = np.asarray(x, dtype=float).ravel()
    if x.size < 3:
        raise CalibrationError(f"need at least 3 samples for a spread, got {x.size}")
    q25, q50, q75 = np.percentile(x, [25, 50, 75])
    s0 = max((q75 - q25) / 1.349, float(resolution) / math.sqrt(12.0))
    keep = np.abs(x - q50) <= gross_sigmas * s0 if s0 > 0 else np.ones(x.size, dtype=bool)
    if keep.sum() < 3:
        keep = np.ones(x.size, dtype=bool)
    return float(np.std(x[keep], ddof=1)), int(x.size - keep.sum())


#: The estimator's default robust kernel and its width in sigmas: the defaults of
#: ``swarm_fg.graph.settings.NoiseSettings`` (a layer above; tests/test_robust_kernels.py keeps
#: them equal), chosen on benchmarks/results/kernel.md (design notes, "Default robust kernel").
DEFAULT_ROBUST_KERNEL = "cauchy"
DEFAULT_ROBUST_WIDTH = 2.385


def recommended_kernel_width(kernel: str, outlier_fraction: float) -> float:
    """Width in sigmas of ``kernel`` beside the robust sigma: Huber's minimax k for the measured
    ``outlier_fraction`` (0..1) when ``kernel`` is "huber", else :data:`DEFAULT_ROBUST_WIDTH`."""
    return huber_minimax_k(outlier_fraction) if kernel == "huber" else DEFAULT_ROBUST_WIDTH


def huber_minimax_k(outlier_fraction: float) -> float:
    """Huber's minimax threshold k (in sigmas) for an epsilon-contaminated Gaussian.

    Solves ``2 phi(k)/k - 2 (1 - Phi(k)) = eps / (1 - eps)``; eps is clamped to [1e-4, 0.5]
    (eps = 0.05 gives k = 1.40, the classic 1.345 corresponds to eps = 0.058).
    """
    from scipy.optimize import brentq
    from scipy.stats import norm

    eps = min(max(float(outlier_fraction), 1e-4), 0.5)
    target = eps / (1.0 - eps)
    return float(brentq(lambda k: 2.0 * norm.pdf(k) / k - 2.0 * norm.sf(k) - target, 1e-3, 10.0))


@dataclass(frozen=True)
class PairSamples:
    """Detections of ``target`` by ``observer``: arrays of equal length N."""

    observer: int
    target: int
    t: np.ndarray  #: (N,) detection sample times, s
    range_m: np.ndarray  #: (N,) measured ranges, m
    bearing_rad: np.ndarray  #: (N,) measured bearings, rad (CCW)
    true_range_m: np.ndarray | None  #: (N,) true ranges from ground truth, if the log has it
    true_bearing_rad: np.ndarray | None  #: (N,) reference bearings, if they could be derived
    bearing_reference: str  #: "ground_truth", "odometry" or "none"


def _interp_truth(truth: Sequence[GroundTruth], robot: int, t: np.ndarray) -> np.ndarray | None:
    g = [e for e in truth if e.robot == robot]
    if len(g) < 2:
        return None
    tt = np.array([e.t for e in g])
    x = np.interp(t, tt, [e.x_m for e in g])
    y = np.interp(t, tt, [e.y_m for e in g])
    th = np.interp(t, tt, np.unwrap([e.theta_rad for e in g]))
    return np.column_stack([x, y, th])


def _odometry_heading(odometry: Sequence[Odometry], robot: int, t: np.ndarray) -> np.ndarray | None:
    """Heading change (rad) of ``robot`` since its first odometry message, at times ``t``."""
    o = [e for e in odometry if e.robot == robot]
    if not o:
        return None
    to = np.array([e.t for e in o])
    w = np.array([e.omega_radps for e in o])
    heading_at = np.concatenate([[0.0], np.cumsum(w[:-1] * np.diff(to))])
    idx = np.clip(np.searchsorted(to, t, side="right") - 1, 0, len(o) - 1)
    return heading_at[idx] + w[idx] * np.maximum(t - to[idx], 0.0)


def pair_samples(run: RunLog, observer: int | None = None, target: int | None = None) -> PairSamples:
    """Collect the detections of ``target`` by ``observer`` from a run log.

    Without ``observer``/``target`` the pair with the most detections is used (self-detections
    never count). A detection with no target id but the target's beacon bin counts too.
    Reference bearings come from ground truth when both robots have it, else from the
    observer's integrated odometry rotation (the fitted offset is applied later).
    """
    bins = {r.id: r.bin for r in run.config.robots}
    counts: Counter[tuple[int, int]] = Counter()
    for s in run.scans:
        for d in s.detections:
            tgt = d.target
            if tgt is None and d.bin is not None:
                cand = run.config.robots_on_bin(d.bin)
                tgt = cand[0] if len(cand) == 1 else None
            if tgt is not None and tgt != s.robot:
                counts[(s.robot, tgt)] += 1
    if not counts:
        raise InputError("the log has no detections of one robot by another")
    if observer is None or target is None:
        cands = [
            (k, n)
            for k, n in counts.items()
            if (observer is None or k[0] == observer) and (target is None or k[1] == target)
        ]
        if not cands:
            raise InputError(
                f"no detections for observer {observer} / target {target}; pairs present: {sorted(counts)}"
            )
        (observer, target), _ = max(cands, key=lambda kn: kn[1])
    if observer == target:
        raise InputError("observer and target must differ (self-detections are not a noise sample)")
    ts, rs, bs = [], [], []
    for s in run.scans:
        if s.robot != observer:
            continue
        for d in s.detections:
            hit = d.target == target or (
                d.target is None
                and d.bin is not None
                and d.bin == bins.get(target)
                and len(run.config.robots_on_bin(d.bin)) == 1
            )
            if hit and math.isfinite(d.range_m):
                ts.append(d.t)
                rs.append(d.range_m)
                bs.append(d.bearing_rad)
    if not ts:
        raise InputError(f"robot {observer} never detected robot {target}; pairs present: {sorted(counts)}")
    t = np.asarray(ts)
    true_range = true_bearing = None
    ref = "none"
    p_obs = _interp_truth(run.ground_truth, observer, t)
    p_tgt = _interp_truth(run.ground_truth, target, t)
    if p_obs is not None and p_tgt is not None:
        dx, dy = p_tgt[:, 0] - p_obs[:, 0], p_tgt[:, 1] - p_obs[:, 1]
        true_range = np.hypot(dx, dy)
        true_bearing = wrap_angle(np.arctan2(dy, dx) - p_obs[:, 2])
        ref = "ground_truth"
    else:
        heading = _odometry_heading(run.odometry, observer, t)
        if heading is not None:
            true_bearing = -heading  # up to a constant offset, fitted in characterise_noise
            ref = "odometry"
    return PairSamples(
        observer,
        target,
        t,
        np.asarray(rs),
        np.asarray(bs),
        true_range,
        None if true_bearing is None else np.asarray(true_bearing),
        ref,
    )


@dataclass(frozen=True)
class NoiseCharacterisation:
    """Measured sensor noise and the estimator settings it suggests (SI units)."""

    n_samples: int
    true_distance_m: float  #: the known separation (mean true range when from ground truth)
    mean_range_m: float  #: mean of all ranges
    sigma_range_all_m: float  #: std of all ranges (outliers in)
    rms_range_error_m: float  #: RMS of (range - true range), outliers in
    range_center_m: float  #: mean of the inlier ranges
    range_bias_m: float  #: inlier mean minus the true distance
    sigma_range_robust_m: float  #: std of the inlier ranges
    range_outlier_threshold_m: float  #: |range - centre| above which a range was an outlier, m
    n_range_outliers: int
    outlier_fraction: float
    sigma_bearing_rad: float | None  #: robust std of the bearing errors (None: no reference)
    sigma_bearing_all_rad: float | None  #: std of all bearing errors
    bearing_reference: str  #: "ground_truth", "odometry" or "none"
    n_bearing_outliers: int
    recommended_sigma_range_m: float  #: for a robust-kernel estimator (= robust sigma)
    recommended_sigma_range_gaussian_m: float  #: for a Gaussian-only estimator (= all-sample sigma)
    recommended_sigma_bearing_rad: float | None
    recommended_huber_k: float  #: width in sigmas of ``recommended_robust`` (EstimatorSettings.huber_k)
    huber_minimax_k: float  #: Huber's minimax threshold in sigmas for the measured outlier fraction
    recommended_robust: str  #: the robust kernel the width is for (the estimator's default)
    range_errors_m: np.ndarray  #: (N,) range - true range
    range_inliers: np.ndarray  #: (N,) bool
    bearing_errors_rad: np.ndarray | None  #: (N,) wrapped bearing errors

    def summary(self) -> dict[str, float | int | str | None]:
        """JSON-able summary (scalars only)."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if not isinstance(getattr(self, f.name), np.ndarray) and f.name != "bearing_errors_rad"
        }


def _remove_local_offset(err: np.ndarray, window: int) -> tuple[np.ndarray, float]:
    """Subtract from each wrapped error the circular mean of its neighbours (+-window, itself
    excluded); returns the residuals and the factor that undoes the neighbours' own noise."""
    n = err.size
    window = max(1, min(window, (n - 1) // 2))
    c, s = np.cos(err), np.sin(err)
    cc, cs = np.concatenate([[0.0], np.cumsum(c)]), np.concatenate([[0.0], np.cumsum(s)])
    lo = np.clip(np.arange(n) - window, 0, n)
    hi = np.clip(np.arange(n) + window + 1, 0, n)
    sum_c, sum_s = cc[hi] - cc[lo] - c, cs[hi] - cs[lo] - s
    count = (hi - lo - 1).astype(float)
    offset = np.arctan2(sum_s, sum_c)
    # residual variance = sigma^2 (1 + 1/count): scale back
    factor = 1.0 / math.sqrt(1.0 + 1.0 / float(np.mean(count)))
    return np.atleast_1d(wrap_angle(err - offset)), factor


def characterise_noise(
    range_m: np.ndarray,
    true_range_m: float | np.ndarray,
    bearing_rad: np.ndarray | None = None,
    reference_bearing_rad: np.ndarray | None = None,
    bearing_reference: str = "ground_truth",
    *,
    outlier_threshold_m: float | None = None,
    clip_sigmas: float = 3.0,
    offset_window: int = 15,
) -> NoiseCharacterisation:
    """Noise statistics of N range (and bearing) samples against a known geometry.

    ``range_m`` (N,) measured ranges; ``true_range_m`` scalar or (N,) true ranges, m.
    ``bearing_rad``/``reference_bearing_rad`` (N,) measured and reference bearings, rad; with
    ``bearing_reference == "odometry"`` the reference is known up to a constant, whose circular
    mean over the ``offset_window`` samples on either side (not the sample itself) is removed
    first, so slow odometry drift (wheel slip) does not count as noise. ``outlier_threshold_m`` replaces the clipping for ranges by a fixed
    rule ``range > threshold`` (the paper's 0.9 m). Samples with a non-finite range or truth are left out.
    Raises CalibrationError for fewer than 5 samples, or ranges that do not vary at all (no noise
    to measure: a sigma of 0 would make every later estimator refuse the file).
    """
    r = np.asarray(range_m, dtype=float).ravel()
    truth = np.broadcast_to(np.asarray(true_range_m, dtype=float), r.shape)
    finite = np.isfinite(r) & np.isfinite(truth)
    if not finite.all():
        r, truth = r[finite], truth[finite]
        if bearing_rad is not None and reference_bearing_rad is not None:
            bearing_rad = np.asarray(bearing_rad, dtype=float).ravel()[finite]
            reference_bearing_rad = np.asarray(reference_bearing_rad, dtype=float).ravel()[finite]
    n = r.size
    if n < 5:
        raise CalibrationError(f"need at least 5 detections to characterise noise, got {n}")
    if np.ptp(r - truth) == 0.0:
        raise CalibrationError(
            f"all {n} range errors are equal ({float(r[0] - truth[0]):+.4f} m): the ranges do not "
            "vary, so they carry no noise to measure (is this a real or noisy simulated run?)"
        )
    err = r - truth
    if outlier_threshold_m is not None:
        inl = r <= outlier_threshold_m
        if inl.sum() < 3:
            raise CalibrationError(f"fewer than 3 ranges at or below {outlier_threshold_m} m")
        stats = RobustStats(
            float(np.mean(err[inl])),
            float(np.std(err[inl], ddof=1)),
            int(inl.sum()),
            int((~inl).sum()),
            float(outlier_threshold_m - np.mean(truth)),
            inl,
        )
    else:
        stats = robust_sigma(err, clip_sigmas)
    if not stats.sigma > 0.0:
        raise CalibrationError(
            f"the robust range spread of {n} samples is 0 (most ranges are identical): no noise level to recommend"
        )
    frac = stats.n_outliers / n
    b_err = sig_b = sig_b_all = None
    n_b_out = 0
    if bearing_rad is not None and reference_bearing_rad is not None:
        raw = wrap_angle(np.asarray(bearing_rad, float) - np.asarray(reference_bearing_rad, float))
        raw = np.atleast_1d(raw)
        correction = 1.0
        if bearing_reference == "odometry":
            raw, correction = _remove_local_offset(raw, offset_window)
        b_err = raw
        # not robust_sigma's iterative clipping: the bearing error is not a Gaussian core plus
        # outliers but (the sweep alternating direction) often two modes ~1-2 deg apart, and the
        # clipping then keeps one mode and calls the other outliers (0.2 deg instead of 1.2 deg)
        sig_b, n_b_out = spread_sigma(b_err, resolution=SWEEP_DIRECTION_STEP_RAD)
        sig_b, sig_b_all = sig_b * correction, float(np.std(b_err, ddof=1)) * correction
    else:
        bearing_reference = "none"
    return NoiseCharacterisation(
        n_samples=n,
        true_distance_m=float(np.mean(truth)),
        mean_range_m=float(np.mean(r)),
        sigma_range_all_m=float(np.std(r - truth + np.mean(truth), ddof=1)),
        rms_range_error_m=float(np.sqrt(np.mean(err**2))),
        range_center_m=float(np.mean(truth)) + stats.center,
        range_bias_m=stats.center,
        sigma_range_robust_m=stats.sigma,
        range_outlier_threshold_m=stats.threshold,
        n_range_outliers=stats.n_outliers,
        outlier_fraction=frac,
        sigma_bearing_rad=sig_b,
        sigma_bearing_all_rad=sig_b_all,
        bearing_reference=bearing_reference,
        n_bearing_outliers=n_b_out,
        recommended_sigma_range_m=stats.sigma,
        recommended_sigma_range_gaussian_m=float(np.std(err, ddof=1)),
        recommended_sigma_bearing_rad=sig_b,
        recommended_huber_k=recommended_kernel_width(DEFAULT_ROBUST_KERNEL, frac),
        huber_minimax_k=huber_minimax_k(frac),
        recommended_robust=DEFAULT_ROBUST_KERNEL,
        range_errors_m=err,
        range_inliers=stats.inlier_mask,
        bearing_errors_rad=b_err,
    )


#: how far (m) the log's true separation may stray from --distance before the two disagree
DISTANCE_AGREEMENT_M = 0.05


def _check_distance_against_truth(distance_m: float, true_range_m: np.ndarray) -> None:
    """CalibrationError when the log's ground truth contradicts ``distance_m`` (another unit, or
    robots that moved: the noise test is two robots standing a fixed distance apart)."""
    d = true_range_m[np.isfinite(true_range_m)]
    if len(d) == 0:
        return
    lo, hi = float(np.min(d)), float(np.max(d))
    if hi - lo > 2 * DISTANCE_AGREEMENT_M:
        raise CalibrationError(
            f"the log's ground truth has the pair {lo:.3f}-{hi:.3f} m apart: not the noise test's fixed distance "
            "(two robots standing apart, one rotating in place)"
        )
    if abs(float(np.median(d)) - distance_m) > DISTANCE_AGREEMENT_M:
        raise CalibrationError(
            f"--distance {distance_m:g} m disagrees with the log's ground truth ({float(np.median(d)):.3f} m): "
            "give it in metres, or leave it out to use the ground truth"
        )


def calibrate_noise_run(
    run: RunLog,
    observer: int | None = None,
    target: int | None = None,
    distance_m: float | None = None,
    outlier_threshold_m: float | None = None,
    source: str = "",
):
    """Noise characterisation of a two-robot calibration log (the paper's 61 cm test), as a
    calibration file whose ``[noise]`` table the estimators take (``--settings``).

    ``observer``/``target``: robot ids (default: the busiest pair); ``distance_m``: the true
    separation, m (default: from the log's ground truth; CalibrationError without either).
    Returns (PairSamples, NoiseCharacterisation, CalibrationFile).
    """

    ps = pair_samples(run, observer, target)
    if distance_m is not None:
        if not distance_m > 0:
            raise CalibrationError("the true distance must be positive (metres)")
        truth: float | np.ndarray = distance_m
        if ps.true_range_m is not None:
            _check_distance_against_truth(distance_m, ps.true_range_m)
    elif ps.true_range_m is not None:
        truth = ps.true_range_m
    else:
        raise CalibrationError("the log has no ground truth: give the true separation (--distance, m)")
    nc = characterise_noise(
        ps.range_m,
        truth,
        ps.bearing_rad,
        ps.true_bearing_rad,
        ps.bearing_reference,
        outlier_threshold_m=outlier_threshold_m,
    )
    rec = {
        "sigma_range_m": nc.recommended_sigma_range_m,
        "sigma_range_gaussian_m": nc.recommended_sigma_range_gaussian_m,
        "robust": nc.recommended_robust,
        "huber_k": nc.recommended_huber_k,
        "huber_minimax_k": nc.huber_minimax_k,
    }
    if nc.recommended_sigma_bearing_rad is not None:
        rec["sigma_bearing_rad"] = nc.recommended_sigma_bearing_rad
    cal = CalibrationFile(
        meta={
            "method": "noise characterisation: two robots a known distance apart, one rotating; robust sigma "
            f"by iterative 3-sigma clipping; the {DEFAULT_ROBUST_KERNEL} kernel at {DEFAULT_ROBUST_WIDTH:g} sigmas "
            "(huber_minimax_k: Huber's minimax k for the outlier share, for a Huber kernel)",
            "source": source,
            "tool": "swarm-fg calibrate noise",
        },
        noise={
            **rec,
            "observer": ps.observer,
            "target": ps.target,
            "n_samples": nc.n_samples,
            "true_distance_m": nc.true_distance_m,
            "sigma_range_all_m": nc.sigma_range_all_m,
            "outlier_fraction": nc.outlier_fraction,
            "range_bias_m": nc.range_bias_m,
            "bearing_reference": nc.bearing_reference,
        },
    )
    return ps, nc, cal
