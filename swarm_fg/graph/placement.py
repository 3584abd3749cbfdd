"""Placing a robot that joins the estimate: its pose from detections against known entities.

A robot B that is not yet in the graph is placed when the detections that involve it and a
robot or landmark already estimated (known world poses/points) determine all three of its
degrees of freedom. The unknown is B's pose ``X`` at a reference time; each detection at
``t_det`` sees B at ``X * D`` with ``D = T_ref_det`` from B's own odometry. Two kinds:

* *seen by*: a known observer pose ``P`` (3,) saw B: range/bearing from ``P`` to ``(X * D).t``;
* *sees*: B at ``X * D`` saw a known point ``q`` (2,).

Robust (Huber) Gauss-Newton from several starting headings; the answer is accepted only if it is
well determined (position and heading sigmas from the information matrix below limits) and no
distinct solution explains the data about as well (ambiguity). Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .odometry import wrap as wrap_angle
from .odometry import compose_delta, invert_delta

__all__ = ["PlacementObservation", "PlacementResult", "place_robot"]

_N_REFINED = 4  # starting guesses refined by Gauss-Newton


@dataclass(frozen=True)
class PlacementObservation:
    """One detection involving the robot being placed.

    ``kind``: "seen_by" (``known`` is the observer's world pose (3,)) or "sees" (``known`` is the
    target's world position (2,)); ``offset``: ``T_ref_det`` of the placed robot (3,);
    ``range_m``, ``bearing_rad``: the measurement; ``sigma_range_m``, ``sigma_bearing_rad``: its noise.
    """

    kind: str
    known: np.ndarray
    offset: np.ndarray
    range_m: float
    bearing_rad: float
    sigma_range_m: float
    sigma_bearing_rad: float


@dataclass(frozen=True)
class PlacementResult:
    """``pose`` (3,) at the reference time, world frame; ``cov`` (3, 3) tangent-frame covariance;
    ``ok`` when well determined and unambiguous; ``reason`` otherwise."""

    ok: bool
    pose: np.ndarray
    cov: np.ndarray
    reason: str = ""


class _Batch:
    """Observations as arrays for vectorised residuals (K = number of observations)."""

    def __init__(self, obs: list[PlacementObservation]) -> None:
        self.n = len(obs)
        self.seen = np.array([o.kind == "seen_by" for o in obs])
        known = np.zeros((self.n, 3))
        for i, o in enumerate(obs):
            known[i, : len(o.known)] = o.known
        self.known = known
        self.off = np.array([o.offset for o in obs], dtype=float).reshape(self.n, 3)
        self.meas = np.array([[o.range_m, o.bearing_rad] for o in obs], dtype=float).reshape(self.n, 2)
        self.sig = np.array([[o.sigma_range_m, o.sigma_bearing_rad] for o in obs], dtype=float).reshape(self.n, 2)


def _residuals(x: np.ndarray, b: _Batch, jac: bool):
    """Whitened residuals (2K,) and Jacobian (2K, 3) w.r.t. the right perturbation of x."""
    c, s = math.cos(x[2]), math.sin(x[2])
    dx, dy, dth = b.off[:, 0], b.off[:, 1], b.off[:, 2]
    # placed robot at the detection time: X * D
    px = x[0] + c * dx - s * dy
    py = x[1] + s * dx + c * dy
    pth = x[2] + dth
    seen = b.seen
    # observer pose and target point per row
    ox = np.where(seen, b.known[:, 0], px)
    oy = np.where(seen, b.known[:, 1], py)
    oth = np.where(seen, b.known[:, 2], pth)
    qx = np.where(seen, px, b.known[:, 0])
    qy = np.where(seen, py, b.known[:, 1])
    co, so = np.cos(oth), np.sin(oth)
    gx, gy = qx - ox, qy - oy
    lx, ly = co * gx + so * gy, -so * gx + co * gy
    r2 = np.maximum(lx * lx + ly * ly, 1e-18)
    r = np.sqrt(r2)
    e_r = r - b.meas[:, 0]
    e_b = np.remainder(np.arctan2(ly, lx) - b.meas[:, 1] + math.pi, 2 * math.pi) - math.pi
    res = np.empty(2 * b.n)
    res[0::2] = e_r / b.sig[:, 0]
    res[1::2] = e_b / b.sig[:, 1]
    if not jac:
        return res, None
    # d(range, bearing)/dl
    a00, a01 = lx / r, ly / r
    a10, a11 = -ly / r2, lx / r2
    # seen_by: dq/dxi = [R, R [-dy, dx]]; dl/dq = R_o^T
    t0 = -dy * c - dx * s  # R [-dy, dx]: x component
    t1 = -dy * s + dx * c
    m = np.empty((b.n, 2, 3))  # dl/dxi
    # R_o^T R = rotation by (theta - oth)
    cr, sr = np.cos(x[2] - oth), np.sin(x[2] - oth)
    m_seen = np.stack([np.stack([cr, -sr, co * t0 + so * t1], -1), np.stack([sr, cr, -so * t0 + co * t1], -1)], 1)
    # sees: dl/dzeta = [[-1, 0, ly], [0, -1, -lx]] Ad(D^-1)
    ci, si = np.cos(-dth), np.sin(-dth)
    ix = -ci * dx + si * dy
    iy = -si * dx - ci * dy
    ad = np.zeros((b.n, 3, 3))
    ad[:, 0, 0], ad[:, 0, 1], ad[:, 0, 2] = ci, -si, iy
    ad[:, 1, 0], ad[:, 1, 1], ad[:, 1, 2] = si, ci, -ix
    ad[:, 2, 2] = 1.0
    dz = np.zeros((b.n, 2, 3))
    dz[:, 0, 0] = -1.0
    dz[:, 0, 2] = ly
    dz[:, 1, 1] = -1.0
    dz[:, 1, 2] = -lx
    m_sees = np.einsum("kij,kjl->kil", dz, ad)
    m[:] = np.where(seen[:, None, None], m_seen, m_sees)
    j = np.empty((2 * b.n, 3))
    j[0::2] = (a00[:, None] * m[:, 0] + a01[:, None] * m[:, 1]) / b.sig[:, 0:1]
    j[1::2] = (a10[:, None] * m[:, 0] + a11[:, None] * m[:, 1]) / b.sig[:, 1:2]
    return res, j


def _huber_weights(r: np.ndarray, k: float) -> np.ndarray:
    # per measurement (range and bearing rows share one weight from their joint norm)
    norms = np.hypot(r[0::2], r[1::2])
    w = np.where(norms <= k, 1.0, k / np.maximum(norms, 1e-12))
    return np.repeat(w, 2)


def _robust_cost(r: np.ndarray, k: float) -> float:
    norms = np.hypot(r[0::2], r[1::2])
    return float(np.sum(np.where(norms <= k, 0.5 * norms**2, k * norms - 0.5 * k * k)))


def _gauss_newton(x0: np.ndarray, obs: _Batch, k: float, iters: int = 15) -> tuple[np.ndarray, float]:
    x = x0.copy()
    for _ in range(iters):
        r, j = _residuals(x, obs, True)
        w = _huber_weights(r, k)
        a = j.T @ (w[:, None] * j)
        g = j.T @ (w * r)
        try:
            step = -np.linalg.solve(a + 1e-9 * np.eye(3), g)
        except np.linalg.LinAlgError:
            break
        # right perturbation: x * Exp(step) ~ first-order compose
        c, s = math.cos(x[2]), math.sin(x[2])
        x = np.array([x[0] + c * step[0] - s * step[1], x[1] + s * step[0] + c * step[1], wrap_angle(x[2] + step[2])])
        if np.max(np.abs(step)) < 1e-8:
            break
    r, _ = _residuals(x, obs, False)
    return x, _robust_cost(r, k)


def _starts(obs: list[PlacementObservation], n_headings: int = 8, max_anchors: int = 2) -> list[np.ndarray]:
    starts = []
    for o in obs[:max_anchors]:
        for h in np.linspace(-math.pi, math.pi, n_headings, endpoint=False):
            if o.kind == "seen_by":
                c, s = math.cos(o.known[2] + o.bearing_rad), math.sin(o.known[2] + o.bearing_rad)
                pos = (o.known[0] + o.range_m * c, o.known[1] + o.range_m * s)
                x_det = (pos[0], pos[1], h)
            else:
                c, s = math.cos(h + o.bearing_rad), math.sin(h + o.bearing_rad)
                x_det = (o.known[0] - o.range_m * c, o.known[1] - o.range_m * s, h)
            x_ref = compose_delta(x_det, invert_delta(o.offset))
            starts.append(np.array([x_ref[0], x_ref[1], wrap_angle(x_ref[2])]))
    return starts


def place_robot(
    observations: list[PlacementObservation],
    huber_k: float = 1.345,
    max_sigma_m: float = 0.5,
    max_sigma_rad: float = 0.5,
    min_observations: int = 2,
) -> PlacementResult:
    """Best pose of the joining robot at its reference time from ``observations``; see module doc."""
    nan = np.full(3, np.nan)
    if len(observations) < max(1, min_observations):
        return PlacementResult(False, nan, np.full((3, 3), np.nan), f"{len(observations)} detections, need {min_observations}")
    sols: list[tuple[float, np.ndarray]] = []
    batch = _Batch(observations)
    starts = _starts(observations)
    # rank the starts by their cost and refine only the most promising few
    start_cost = [_robust_cost(_residuals(x0, batch, False)[0], huber_k) for x0 in starts]
    for i in np.argsort(start_cost)[:_N_REFINED]:
        x, cost = _gauss_newton(starts[i], batch, huber_k)
        sols.append((cost, x))
    sols.sort(key=lambda s: s[0])
    best_cost, best = sols[0]
    r, j = _residuals(best, batch, True)
    w = _huber_weights(r, huber_k)
    info = j.T @ (w[:, None] * j)
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return PlacementResult(False, best, np.full((3, 3), np.inf), "singular information")
    ev = np.linalg.eigvalsh(info)
    if ev[0] <= 1e-9 * max(ev[-1], 1e-12):
        return PlacementResult(False, best, cov, "not determined (rank < 3)")
    sig_m = math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0))
    sig_th = math.sqrt(max(cov[2, 2], 0.0))
    if sig_m > max_sigma_m or sig_th > max_sigma_rad:
        return PlacementResult(False, best, cov, f"poorly determined (sigma {sig_m:.2f} m, {sig_th:.2f} rad)")
    # a distinct minimum nearly as good means the data do not pick one answer
    for cost, x in sols[1:]:
        if cost > best_cost + 2.0:
            break
        d = np.array([x[0] - best[0], x[1] - best[1], wrap_angle(x[2] - best[2])])
        if d @ info @ d > 25.0:
            return PlacementResult(False, best, cov, "ambiguous (two solutions fit)")
    return PlacementResult(True, best, cov)
