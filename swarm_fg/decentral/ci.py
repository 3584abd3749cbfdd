"""The covariance-intersection baseline (CoLo's GS-CI style): each robot filters its own pose
on its own odometry and keeps an estimate of every robot it has heard of; every fusion of two
pieces of information whose cross-correlation is unknown is a covariance intersection, so no
estimate becomes over-confident however often information has gone round the swarm.

Fusions (all :func:`ci_update`, information form, so partial observations work):

* an own detection of robot j updates the own pose (given the estimate of j) and the estimate
  of j (given the own pose), each with the other's covariance added to the measurement noise;
* a neighbour's CI_ESTIMATE record (``protocol.peer``) of robot j updates the estimate of j
  (the own pose when j is oneself).

Poses (x_m, y_m, theta_rad) in the swarm's shared frame (x forward, y left, CCW), fixed by the
``anchor`` robot's start pose at the origin. A non-anchor starts with a flat prior and is placed
by its neighbours' estimates of it (position) and its own detections of them (heading).
Estimates of other robots keep the time of their last update; their covariance grows with the
time since at the assumed target speed before every fusion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from ..core.convert import wrap_angle
from ..core.events import Odometry, Scan
from ..protocol import peer

__all__ = ["CISettings", "ci_fuse", "ci_omega", "ci_update", "CIRobot", "TICK_S"]

TICK_S = 0.1  #: time unit of a CI_ESTIMATE record's key fields, s
_FLAT = np.diag([100.0**2, 100.0**2, 10.0**2])  # non-anchors' first prior, (m^2, m^2, rad^2)


@dataclass(frozen=True)
class CISettings:
    """The CI robots' constants (noise as the GBP robots' :class:`~.robot.DecentralSettings`)."""

    round_s: float = 0.5  #: message round, s
    records_per_round: int = 16  #: records sent per round (2 per packet): the bandwidth budget
    sigma_odo_xy_m: float = 0.01  #: odometry position noise per second, m
    sigma_odo_rel: float = 0.05  #: odometry noise per metre travelled
    sigma_odo_theta_rad: float = 0.02  #: heading noise per second, rad
    sigma_range_rel: float = 0.12  #: relative range noise
    sigma_bearing_rad: float = math.radians(2.0)  #: bearing noise, rad
    target_speed_mps: float = 0.05  #: assumed speed of other robots between updates, m/s
    target_turn_radps: float = 0.2  #: assumed turn rate of other robots between updates, rad/s
    gate_chi2: float = 13.8  #: detections with a larger innovation NEES (2 dof) are dropped
    max_send_sigma_m: float = 1.0  #: estimates with a larger position sigma are not sent, m


def ci_omega(a_info: np.ndarray, b_info: np.ndarray) -> float:
    """The weight in [0, 1] minimising the trace of ``(w A + (1 - w) B)^-1`` for information
    matrices ``a_info``, ``b_info`` (n, n; PSD, ``a_info`` positive definite)."""

    def cost(w: float) -> float:
        m = w * a_info + (1.0 - w) * b_info
        try:
            return float(np.trace(np.linalg.inv(m)))
        except np.linalg.LinAlgError:
            return math.inf

    res = minimize_scalar(cost, bounds=(1e-6, 1.0), method="bounded", options={"xatol": 1e-4})
    w = float(res.x)
    return 1.0 if cost(1.0) <= cost(w) else w


def ci_update(
    x: np.ndarray, p: np.ndarray, h: np.ndarray, s: np.ndarray, nu: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Covariance intersection of the estimate ``x`` (n,), ``p`` (n, n) with an observation of
    it, ``nu = z - h(x)`` (m,) with Jacobian ``h`` (m, n) and noise ``s`` (m, m) that may be
    correlated with ``x`` in an unknown way. Returns (x', P', omega)."""
    a = np.linalg.inv(p)
    si = np.linalg.inv(s)
    b = h.T @ si @ h
    w = ci_omega(a, b)
    pf = np.linalg.inv(w * a + (1.0 - w) * b)
    pf = 0.5 * (pf + pf.T)
    return x + pf @ ((1.0 - w) * (h.T @ si @ nu)), pf, w


def ci_fuse(xa: np.ndarray, pa: np.ndarray, xb: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Covariance intersection of two estimates of the same quantity (each (n,), (n, n));
    consistent for any cross-correlation between them. Returns (x, P, omega of ``a``)."""
    return ci_update(xa, pa, np.eye(len(xa)), pb, xb - xa)


def _rb_jacobians(xi: np.ndarray, pj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted (range_m, bearing_rad) of position ``pj`` from pose ``xi`` and its Jacobians
    wrt ``xi`` (2, 3) and wrt the target pose (2, 3; no heading column)."""
    dx, dy = pj[0] - xi[0], pj[1] - xi[1]
    q = max(dx * dx + dy * dy, 1e-6)
    r = math.sqrt(q)
    zhat = np.array([r, float(wrap_angle(math.atan2(dy, dx) - xi[2]))])
    hi = np.array([[-dx / r, -dy / r, 0.0], [dy / q, -dx / q, -1.0]])
    hj = np.array([[dx / r, dy / r, 0.0], [-dy / q, dx / q, 0.0]])
    return zhat, hi, hj


@dataclass
class CIRobot:
    """One robot of the CI baseline: feed :meth:`on_odometry`, :meth:`on_scan`,
    :meth:`on_payload`; call :meth:`step_round` every ``round_s``; read :meth:`view`."""

    robot: int
    anchor: bool = False
    settings: CISettings = field(default_factory=CISettings)

    def __post_init__(self) -> None:
        self.t = 0.0
        self.x = np.zeros(3)
        self.p = np.diag([1e-8, 1e-8, 1e-8]) if self.anchor else _FLAT.copy()
        self._twist = (0.0, 0.0)
        self.known: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}  #: robot -> (t_s, pose, cov)
        self._sent: dict[int, int] = {}
        self._round = 0
        self.records_sent = 0

    # -- own filter -------------------------------------------------------------------------
    def advance(self, t: float) -> None:
        """Dead-reckon the own pose and covariance to ``t`` (s) with the current twist."""
        dt = t - self.t
        if dt <= 0:
            return
        s = self.settings
        v, w = self._twist
        th = self.x[2] + 0.5 * w * dt
        c, sn = math.cos(th), math.sin(th)
        ds = abs(v) * dt
        self.x = self.x + np.array([v * dt * c, v * dt * sn, w * dt])
        f = np.eye(3)
        f[0, 2], f[1, 2] = -v * dt * sn, v * dt * c
        sxy2 = s.sigma_odo_xy_m**2 * dt + (s.sigma_odo_rel * ds) ** 2
        q = np.diag([sxy2, sxy2, s.sigma_odo_theta_rad**2 * dt])
        self.p = f @ self.p @ f.T + q
        self.t = t

    def on_odometry(self, e: Odometry) -> None:
        """A new twist, held from ``e.t``."""
        if not e.is_finite():
            return
        self.advance(e.t)
        self._twist = (e.v_mps, e.omega_radps)

    @property
    def placed(self) -> bool:
        """Whether the own position is known to within 0.5 m (1 sigma) in the shared frame."""
        return float(np.max(np.linalg.eigvalsh(self.p[:2, :2]))) < 0.25

    def _known_at(self, j: int, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        got = self.known.get(j)
        if got is None:
            return None
        t0, m, c = got
        dt = max(t - t0, 0.0)
        s = self.settings
        return m, c + np.diag([(s.target_speed_mps * dt) ** 2] * 2 + [(s.target_turn_radps * dt) ** 2])

    # -- inputs -----------------------------------------------------------------------------
    def on_scan(self, scan: Scan) -> int:
        """Fuse every usable detection of another robot; returns how many were fused."""
        s = self.settings
        used = 0
        for d in scan.detections:
            j = d.target
            if j is None or j == self.robot or not d.is_usable():
                continue
            self.advance(d.t)
            r = np.diag([(s.sigma_range_rel * d.range_m) ** 2, s.sigma_bearing_rad**2])
            z = np.array([d.range_m, d.bearing_rad])
            kj = self._known_at(j, d.t)
            if kj is None:
                if self.placed:
                    self._init_from_detection(j, d.t, z, r)
                    used += 1
                continue
            xj, pj = kj
            zhat, hi, hj = _rb_jacobians(self.x, xj)
            nu = z - zhat
            nu[1] = float(wrap_angle(nu[1]))
            if self.placed:
                si = r + hi @ self.p @ hi.T + hj @ pj @ hj.T
                if float(nu @ np.linalg.solve(si, nu)) > s.gate_chi2:
                    continue
            pi0 = self.p.copy()
            if self.placed and float(np.max(np.linalg.eigvalsh(pj[:2, :2]))) < 0.25:
                self.x, self.p, _ = ci_update(self.x, self.p, hi, r + hj @ pj @ hj.T, nu)
                self.x[2] = float(wrap_angle(self.x[2]))
            if float(np.max(np.linalg.eigvalsh(pi0[:2, :2]))) < 0.25:
                xn, pn, _ = ci_update(xj, pj, hj, r + hi @ pi0 @ hi.T, nu)
                xn[2] = float(wrap_angle(xn[2]))
                self.known[j] = (d.t, xn, pn)
            used += 1
        return used

    def _init_from_detection(self, j: int, t: float, z: np.ndarray, r: np.ndarray) -> None:
        ang = self.x[2] + z[1]
        c, sn = math.cos(ang), math.sin(ang)
        m = np.array([self.x[0] + z[0] * c, self.x[1] + z[0] * sn, 0.0])
        g = np.array([[1.0, 0.0, -z[0] * sn], [0.0, 1.0, z[0] * c]])  # wrt own pose
        gz = np.array([[c, -z[0] * sn], [sn, z[0] * c]])  # wrt (range, bearing)
        cov = np.zeros((3, 3))
        cov[:2, :2] = g @ self.p @ g.T + gz @ r @ gz.T
        cov[2, 2] = math.pi**2
        self.known[j] = (t, m, cov)

    def on_payload(self, payload: bytes) -> bool:
        """One received radio payload; False if it was not a peer message. CI_ESTIMATE records
        are fused (the key fields carry the estimate's time in ``TICK_S``); others ignored."""
        msg = peer.decode(payload)
        if msg is None or msg.sender == self.robot:
            return False
        if msg.kind != peer.CI_ESTIMATE:
            return True
        for rec in msg.records:
            cb = np.asarray(rec.matrix, dtype=float)
            if np.linalg.eigvalsh(cb).min() <= 0:
                continue
            tb = rec.tgt_key * TICK_S
            if rec.peer == self.robot:
                self._fuse_own(rec.mean, cb, tb)
            else:
                self._fuse_other(rec.peer, rec.mean, cb, tb)
        return True

    def _fuse_own(self, xb: np.ndarray, cb: np.ndarray, tb: float) -> None:
        if self.anchor:
            return
        dt = max(self.t - tb, 0.0)  # the own motion since the estimate was made: at most that of a target
        s = self.settings
        cb = cb + np.diag([(s.target_speed_mps * dt) ** 2] * 2 + [(s.target_turn_radps * dt) ** 2])
        nu = xb - self.x
        nu[2] = float(wrap_angle(nu[2]))
        self.x, self.p, _ = ci_update(self.x, self.p, np.eye(3), cb, nu)
        self.x[2] = float(wrap_angle(self.x[2]))

    def _fuse_other(self, j: int, xb: np.ndarray, cb: np.ndarray, tb: float) -> None:
        mine = self._known_at(j, tb)
        if mine is None:
            self.known[j] = (tb, np.asarray(xb, dtype=float).copy(), cb)
            return
        xa, pa = mine
        t0 = self.known[j][0]
        if tb < t0:  # an older estimate: bring it forward instead
            s = self.settings
            dt = t0 - tb
            cb = cb + np.diag([(s.target_speed_mps * dt) ** 2] * 2 + [(s.target_turn_radps * dt) ** 2])
            xa, pa = self.known[j][1], self.known[j][2]
        nu = xb - xa
        nu[2] = float(wrap_angle(nu[2]))
        xn, pn, _ = ci_update(xa, pa, np.eye(3), cb, nu)
        xn[2] = float(wrap_angle(xn[2]))
        self.known[j] = (max(tb, t0), xn, pn)

    # -- rounds -----------------------------------------------------------------------------
    def _record(self, j: int, t: float, m: np.ndarray, c: np.ndarray) -> peer.GaussRecord | None:
        tick = round(t / TICK_S)
        if not (0 <= tick <= 0xFFFF) or not np.all(np.abs(m[:2]) < peer.MAX_POSITION_M):
            return None
        if float(np.max(np.linalg.eigvalsh(c[:2, :2]))) > self.settings.max_send_sigma_m**2:
            return None
        return peer.GaussRecord(j, tick, tick, m.copy(), c.copy())

    def step_round(self) -> list[bytes]:
        """This round's CI_ESTIMATE payloads: the own pose first, then the estimates of others,
        the longest unsent first, up to ``records_per_round`` records."""
        self._round += 1
        recs = []
        own = self._record(self.robot, self.t, self.x, self.p)
        if own is not None:
            recs.append(own)
        others = sorted(self.known, key=lambda j: (self._sent.get(j, -1), j))
        for j in others:
            if len(recs) >= self.settings.records_per_round:
                break
            t, m, c = self.known[j]
            r = self._record(j, t, m, c)
            if r is not None:
                recs.append(r)
                self._sent[j] = self._round
        self.records_sent += len(recs)
        return peer.pack(self.robot, peer.CI_ESTIMATE, recs) if recs else []

    def view(self) -> dict[int, tuple[float, np.ndarray, np.ndarray]]:
        """The neighbourhood as known now: robot -> (time s, mean (3,), covariance (3, 3));
        itself now, the others at their last update."""
        out = {self.robot: (self.t, self.x.copy(), self.p.copy())}
        for j, (t, m, c) in self.known.items():
            out[j] = (t, m.copy(), c.copy())
        return out
