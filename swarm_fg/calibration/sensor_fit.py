"""The sensor-model fit of a run with landmarks and ground truth (the MRCLAM calibration window).

:func:`fit_sensor_model` fits range and bearing noise on robot-to-landmark detections against
interpolated ground truth and the surveyed landmarks: a Student-t model whose range scale grows
with range (:class:`SensorFit`). It gave ``swarm_fg.io.mrclam.MRCLAM_ESTIMATOR_DEFAULTS`` on the
first 120 s of MRCLAM dataset 6 (``MRCLAM_CALIBRATION_WINDOW_S``; docs/mrclam.md). A calibration
step: run it on a window that is not scored.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError
from ..core.events import Detection, Event, GroundTruth, RunConfig, Scan

__all__ = ["SensorFit", "fit_sensor_model"]


@dataclass(frozen=True)
class SensorFit:
    """Range/bearing noise fitted from landmark measurements against truth (see :func:`fit_sensor_model`).

    The residuals are modelled as Student-t: range error = bias + s(r) * t_nu with
    s(r) = sigma_range_m + sigma_range_per_m * r, bearing error = bias + sigma_bearing_rad * t_nu.
    A Student-t likelihood is what a Cauchy kernel with ``k = sqrt(nu)`` applied to residuals
    whitened by these sigmas minimises (weight 1 / (1 + z^2 / nu)), hence ``cauchy_k``.
    """

    n: int  #: measurements used
    sigma_range_m: float  #: range scale at zero range, m
    sigma_range_per_m: float  #: growth of the range scale per metre of range, m/m
    sigma_bearing_rad: float  #: bearing scale, rad
    nu_range: float  #: Student-t degrees of freedom of the range residuals (large = Gaussian)
    nu_bearing: float  #: Student-t degrees of freedom of the bearing residuals
    range_bias_m: float  #: location of the range residual (measured - true), m
    bearing_bias_rad: float  #: location of the bearing residual, rad
    outlier_fraction: float  #: share of measurements with a range or bearing residual beyond 5 scales
    bins: tuple[tuple[float, float, float], ...] = ()  #: (range bin median m, range MAD-sigma m, bearing MAD-sigma rad)

    @property
    def cauchy_k(self) -> float:
        """Cauchy kernel width (whitened units) matching the fitted tails: sqrt of the smaller nu."""
        return math.sqrt(min(self.nu_range, self.nu_bearing))


def _robust_sigma(x: np.ndarray) -> float:
    """1.4826 * median absolute deviation from the median."""
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if len(x) else float("nan")


def _student_t_fit(x: np.ndarray, r: np.ndarray | None) -> tuple[float, float, float, float]:
    """Maximum-likelihood Student-t fit of residuals ``x``; scale a + b*r when ``r`` is given.

    Returns (a, b, nu, location); nu is kept within [1, 200].
    """
    from scipy.optimize import minimize
    from scipy.special import gammaln

    s0 = max(_robust_sigma(x), 1e-6)
    mu0 = float(np.median(x))

    def unpack(p: np.ndarray) -> tuple[float, float, float, float]:
        p = np.clip(p, -30.0, 30.0)
        a = math.exp(p[0])
        b = math.exp(p[1]) if r is not None else 0.0
        nu = 1.0 + 199.0 / (1.0 + math.exp(-p[2]))
        return a, b, nu, float(p[3])

    def nll(p: np.ndarray) -> float:
        a, b, nu, mu = unpack(p)
        scale = a + b * r if r is not None else np.full(len(x), a)
        z2 = ((x - mu) / scale) ** 2
        return float(
            np.sum(np.log(scale) + 0.5 * (nu + 1.0) * np.log1p(z2 / nu))
            - len(x) * (gammaln(0.5 * (nu + 1.0)) - gammaln(0.5 * nu) - 0.5 * math.log(nu))
        )

    best = None
    for nu_logit in (-3.0, 0.0):
        p0 = np.array([math.log(s0 * 0.5), math.log(s0 * 0.1 + 1e-6), nu_logit, mu0 / s0])
        res = minimize(lambda q: nll(np.array([q[0], q[1], q[2], q[3] * s0])), p0, method="BFGS")
        if best is None or res.fun < best.fun:
            best = res
    q = best.x
    return unpack(np.array([q[0], q[1], q[2], q[3] * s0]))


def fit_sensor_model(
    config: RunConfig, events: Sequence[Event], t_start_s: float = 0.0, t_end_s: float = 120.0, n_bins: int = 6
) -> SensorFit:
    """Fit range and bearing noise on robot-to-landmark detections in [t_start_s, t_end_s).

    Needs the run's ground truth (interpolated linearly at each detection time; a detection
    outside a robot's truth span or in a truth gap is not used) and its landmarks: this is a
    *calibration* step, to be run on a window that is not scored. Maximum likelihood of a
    Student-t model (see :class:`SensorFit`); per-range-bin MAD sigmas are kept as a check.
    """
    lm = {mark.id: (mark.x_m, mark.y_m) for mark in config.landmarks}
    truth: dict[int, list[GroundTruth]] = {}
    dets: list[tuple[int, Detection]] = []
    for e in events:
        if isinstance(e, GroundTruth):
            truth.setdefault(e.robot, []).append(e)
        elif isinstance(e, Scan):
            for d in e.detections:
                if d.target in lm and t_start_s <= d.t < t_end_s:
                    dets.append((e.robot, d))
    gaps = {int(k): v for k, v in config.params.get("truth_gaps_s", {}).items()}
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for robot in sorted({r for r, _ in dets}):
        gs = truth.get(robot)
        if not gs:
            continue
        g = np.array([(e.t, e.x_m, e.y_m, e.theta_rad) for e in gs])
        dd = np.array([(d.t, d.range_m, d.bearing_rad, *lm[d.target]) for r, d in dets if r == robot])
        t = dd[:, 0]
        ok = (t >= g[0, 0]) & (t <= g[-1, 0])
        for ga, gb in gaps.get(robot, []):
            ok &= ~((t > ga) & (t < gb))
        dd, t = dd[ok], t[ok]
        x = np.interp(t, g[:, 0], g[:, 1])
        y = np.interp(t, g[:, 0], g[:, 2])
        th = np.interp(t, g[:, 0], np.unwrap(g[:, 3]))
        r_true = np.hypot(dd[:, 3] - x, dd[:, 4] - y)
        b_res = np.remainder(dd[:, 2] - (np.arctan2(dd[:, 4] - y, dd[:, 3] - x) - th) + math.pi, 2 * math.pi) - math.pi
        parts.append((dd[:, 1], r_true, b_res))
    n_used = sum(len(p[0]) for p in parts)
    if n_used < 20:
        raise InputError(
            f"only {n_used} landmark detections with truth in [{t_start_s}, {t_end_s}) s; "
            "need at least 20 to fit a sensor model"
        )
    rm, rt, br = (np.concatenate([p[i] for p in parts]) for i in range(3))
    rr = rm - rt
    a, b, nu_r, mu_r = _student_t_fit(rr, rt)
    s_b, _, nu_b, mu_b = _student_t_fit(br, None)
    outlier = (np.abs(rr - mu_r) > 5 * (a + b * rt)) | (np.abs(br - mu_b) > 5 * s_b)
    bins = []
    edges = np.quantile(rt, np.linspace(0, 1, n_bins + 1))
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (rt >= lo) & (rt <= hi)
        if sel.sum() >= 5:
            bins.append((float(np.median(rt[sel])), _robust_sigma(rr[sel]), _robust_sigma(br[sel])))
    return SensorFit(
        n=len(rm),
        sigma_range_m=a,
        sigma_range_per_m=b,
        sigma_bearing_rad=s_b,
        nu_range=nu_r,
        nu_bearing=nu_b,
        range_bias_m=mu_r,
        bearing_bias_rad=mu_b,
        outlier_fraction=float(outlier.mean()),
        bins=tuple(bins),
    )
