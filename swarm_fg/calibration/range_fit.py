"""Power-law range calibration: fit ``magnitude = A * d_m ** B`` to a distance sweep.

Pure functions: arrays in, a :class:`PowerLawFit` out. Distances are metres, magnitudes the
firmware's dimensionless peak strength. Reading sweep files lives in
:mod:`swarm_fg.calibration.range_sweep`, writing calibration files in :mod:`swarm_fg.calibration.files`.

How the valid region is chosen (no hard-coded distance):

1. **Plateau** (hard saturation): the sensor clips at short range, so the shortest distances
   read (almost) the maximum value. Points from the short end whose magnitude is within
   ``plateau_tol`` (relative) of the sweep's maximum form the plateau.
2. **Knee** (soft saturation): just beyond the plateau the readings are compressed and fall
   *below* the power law. Starting right after the plateau, the fit is repeated on the
   remaining points; while the mean log residual of the ``knee_window`` shortest fitted points
   is more than ``knee_sigmas`` standard errors below the line, or the shortest point alone is
   more than ``1.5 * knee_sigmas`` residual scales below it (the scale is the MAD of all
   residuals of that fit), the shortest point is dropped.

The fit itself is least squares on ``log m = log A + B log d`` (what the original project's
spreadsheets did), so its errors are relative; residuals are also reported in magnitude units
and as the range error of the inverted law.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..core.convert import power_law_m_to_cm
from ..core.errors import CalibrationError

__all__ = ["PowerLawFit", "SaturationRegion", "detect_plateau", "fit_power_law", "fit_power_law_points"]

log = logging.getLogger(__name__)

_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class SaturationRegion:
    """The short-range part of a sweep excluded from the fit."""

    plateau_end_m: float | None  #: largest distance of the hard plateau, m (None: no plateau)
    plateau_level: float | None  #: median magnitude on the plateau (dimensionless)
    n_plateau: int  #: points on the plateau
    knee_end_m: float | None  #: largest distance dropped as compressed (soft saturation), m
    n_knee: int  #: points dropped in the knee


@dataclass(frozen=True)
class PowerLawFit:
    """Result of fitting ``magnitude = a * d_m ** b`` (``d`` in metres, ``b`` < 0)."""

    a: float  #: coefficient A (magnitude at 1 m)
    b: float  #: exponent B (dimensionless, negative)
    d_min_m: float  #: shortest distance used by the fit, m
    d_max_m: float  #: longest distance used by the fit, m
    rms_residual: float  #: RMS of (measured - fitted) magnitude over the fitted points
    rms_log_residual: float  #: RMS of the residual of log(magnitude) (relative error)
    rms_range_error_m: float  #: RMS of (inverted law range - true distance) over the fitted points, m
    max_range_error_m: float  #: largest |range error| over the fitted points, m
    n_points: int  #: points used by the fit
    n_total: int  #: points in the sweep (positive magnitudes)
    saturation: SaturationRegion  #: what was excluded at short range
    residuals: tuple[float, ...] = ()  #: magnitude residuals of the fitted points, in distance order
    distances_m: tuple[float, ...] = ()  #: the fitted points' distances, m

    @property
    def a_cm(self) -> float:
        """A of the same law with ``d`` in centimetres (the firmware's SensorCalib1)."""
        return power_law_m_to_cm(self.a, self.b)

    @property
    def firmware_constants(self) -> tuple[float, float]:
        """(SensorCalib1, SensorCalib2) = (A for cm, 1/B) as the original firmware stores them."""
        return self.a_cm, 1.0 / self.b

    def magnitude(self, d_m: np.ndarray | float) -> np.ndarray | float:
        """Predicted magnitude at distance(s) ``d_m`` (m)."""
        return self.a * np.asarray(d_m, dtype=float) ** self.b

    def range_m(self, magnitude: np.ndarray | float) -> np.ndarray | float:
        """Inverted law: distance (m) for magnitude(s); nan for non-positive magnitudes."""
        mm = np.asarray(magnitude, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(mm > 0, (mm / self.a) ** (1.0 / self.b), np.nan)

    def summary(self) -> dict[str, float | int | None]:
        """JSON-able summary; the first five keys are the stable ``--json`` contract."""
        return {
            "A": self.a,
            "B": self.b,
            "d_min_m": self.d_min_m,
            "d_max_m": self.d_max_m,
            "rms_residual": self.rms_residual,
            "rms_log_residual": self.rms_log_residual,
            "rms_range_error_m": self.rms_range_error_m,
            "max_range_error_m": self.max_range_error_m,
            "n_points": self.n_points,
            "n_total": self.n_total,
            "A_cm": self.a_cm,
            "saturation_plateau_end_m": self.saturation.plateau_end_m,
            "saturation_level": self.saturation.plateau_level,
            "knee_end_m": self.saturation.knee_end_m,
        }


def _clean(distance_m: np.ndarray, magnitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(distance_m, dtype=float).ravel()
    m = np.asarray(magnitude, dtype=float).ravel()
    if d.shape != m.shape:
        raise CalibrationError(f"distance and magnitude arrays differ in length ({d.size} vs {m.size})")
    keep = np.isfinite(d) & np.isfinite(m) & (d > 0) & (m > 0)
    if (~keep).any():
        log.info("ignoring %d sweep points with non-positive or missing values", int((~keep).sum()))
    d, m = d[keep], m[keep]
    order = np.argsort(d, kind="stable")
    return d[order], m[order]


def detect_plateau(distance_m: np.ndarray, magnitude: np.ndarray, plateau_tol: float = 0.02) -> int:
    """Number of points, from the shortest distance, that sit on the saturation plateau.

    A point is on the plateau when its magnitude is at least ``(1 - plateau_tol)`` times the
    sweep's maximum; the plateau is the contiguous run of such points from the short end.
    Returns 0 when the shortest point is not saturated. Inputs must be sorted by distance.
    """
    m = np.asarray(magnitude, dtype=float)
    if m.size == 0:
        return 0
    on = m >= (1.0 - plateau_tol) * m.max()
    n = 0
    while n < m.size and on[n]:
        n += 1
    # A single maximal point at the short end is the curve's start, not a plateau.
    return n if n >= 2 else 0


def _loglog_fit(d: np.ndarray, m: np.ndarray) -> tuple[float, float, np.ndarray]:
    x, y = np.log(d), np.log(m)
    design = np.column_stack([np.ones_like(x), x])
    (ln_a, b), *_ = np.linalg.lstsq(design, y, rcond=None)
    return float(np.exp(ln_a)), float(b), y - (ln_a + b * x)


#: largest (least negative) power-law exponent B accepted: a law flatter than d**-0.1 turns a small magnitude
#: error into a huge range error (range = (m / A) ** (1 / B)), and no IR beacon falls off that slowly
RANGE_EXPONENT_MAX = -0.1


def fit_power_law_points(distance_m: np.ndarray, magnitude: np.ndarray) -> tuple[float, float]:
    """Plain log-log least-squares fit of ``m = a d^b`` to all points given; returns ``(a, b)``."""
    d, m = _clean(distance_m, magnitude)
    if d.size < 2 or np.ptp(d) == 0:
        raise CalibrationError("a power-law fit needs at least two distinct distances")
    a, b, _ = _loglog_fit(d, m)
    return a, b


def fit_power_law(
    distance_m: np.ndarray,
    magnitude: np.ndarray,
    *,
    exclude_saturated: bool = True,
    plateau_tol: float = 0.02,
    knee_window: int = 3,
    knee_sigmas: float = 2.0,
    min_points: int = 4,
) -> PowerLawFit:
    """Fit ``magnitude = a * d_m ** b`` to a sweep, excluding saturated short-range readings.

    ``distance_m`` (N,) true distances in metres; ``magnitude`` (N,) readings (dimensionless).
    Points with non-positive or missing values are ignored. With ``exclude_saturated`` the
    plateau and the knee (see the module docstring) are dropped. Raises CalibrationError when
    fewer than ``min_points`` points remain, they are all at one distance, or the fitted exponent
    is not below RANGE_EXPONENT_MAX (-0.1).
    """
    d, m = _clean(distance_m, magnitude)
    n_total = int(d.size)
    if n_total < min_points:
        raise CalibrationError(f"need at least {min_points} valid sweep points, got {n_total}")
    n_plateau = detect_plateau(d, m, plateau_tol) if exclude_saturated else 0
    start = n_plateau
    if exclude_saturated:
        while n_total - start > min_points:
            _, _, res = _loglog_fit(d[start:], m[start:])
            scale = _MAD_TO_SIGMA * float(np.median(np.abs(res - np.median(res))))
            scale = max(scale, 1e-12)
            w = min(knee_window, res.size)
            if res[0] < -1.5 * knee_sigmas * scale or res[:w].mean() < -knee_sigmas * scale / np.sqrt(w):
                start += 1
            else:
                break
    if n_total - start < min_points:
        raise CalibrationError(
            f"only {n_total - start} unsaturated points remain of {n_total} (plateau {n_plateau}); "
            f"the sweep must extend further beyond the saturation region"
        )
    dd, mm = d[start:], m[start:]
    if np.unique(dd).size < 2:
        raise CalibrationError(
            f"the {dd.size} points used are all at {dd[0]:.3f} m: a power-law fit needs readings "
            "at two or more distances"
        )
    a, b, log_res = _loglog_fit(dd, mm)
    if not b < RANGE_EXPONENT_MAX:
        raise CalibrationError(
            f"fitted exponent B = {b:.3g} is not below {RANGE_EXPONENT_MAX}: the magnitude does not "
            "fall with distance (an IR beacon's falls roughly as d**-2)"
        )
    res = mm - a * dd**b
    r_fit = (mm / a) ** (1.0 / b)
    range_err = r_fit - dd
    sat = SaturationRegion(
        plateau_end_m=float(d[n_plateau - 1]) if n_plateau else None,
        plateau_level=float(np.median(m[:n_plateau])) if n_plateau else None,
        n_plateau=n_plateau,
        knee_end_m=float(d[start - 1]) if start > n_plateau else None,
        n_knee=start - n_plateau,
    )
    return PowerLawFit(
        a=a,
        b=b,
        d_min_m=float(dd[0]),
        d_max_m=float(dd[-1]),
        rms_residual=float(np.sqrt(np.mean(res**2))),
        rms_log_residual=float(np.sqrt(np.mean(log_res**2))),
        rms_range_error_m=float(np.sqrt(np.mean(range_err**2))),
        max_range_error_m=float(np.max(np.abs(range_err))),
        n_points=int(dd.size),
        n_total=n_total,
        saturation=sat,
        residuals=tuple(float(x) for x in res),
        distances_m=tuple(float(x) for x in dd),
    )
