"""One robot's decentralized estimator: keyframes from its odometry, factors from its own
detections, Gaussian belief propagation (:class:`~swarm_fg.decentral.gbp.GBPNode`) with the
neighbours it hears over the radio, and its view of the neighbourhood.

Keyframe ``k`` is the robot's pose at ``t = k * keyframe_s`` (s since the run's start; robots'
clocks are taken as synchronised). Variables are keyed ``(robot id, k)``, detection factors
``("det", observer, obs_key, target, tgt_key)``. A detection at ``t`` ties the observer's keyframe
``floor(t / keyframe_s)`` (composed with the odometry since it) to the target's keyframe
``round(t / keyframe_s)``; the target's unknown motion over the gap is added to the noise.
Only the last ``window_s`` of keyframes are kept: a dropped odometry link leaves its last
message to the oldest kept keyframe behind as a prior.

Poses (x_m, y_m, theta_rad) in the swarm's shared world frame (x forward, y left, CCW), fixed by
the ``anchor`` robot's first keyframe at the origin; the other robots start from their own
odometry frame with a weak prior and are pulled into place by the messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core.convert import wrap_angle
from ..core.events import Odometry, Scan
from ..protocol import peer
from .factors import BetweenFactor, PriorFactor, RangeBearingFactor
from .gaussian import Gaussian
from .gbp import GBPNode

__all__ = ["DecentralSettings", "RobotEstimator"]


@dataclass(frozen=True)
class DecentralSettings:
    """The per-robot estimator's constants."""

    keyframe_s: float = 1.0  #: keyframe period, s
    window_s: float = 12.0  #: keyframes kept, s
    round_s: float = 0.5  #: message round: GBP iterations, then sending, s
    iterations_per_round: int = 2  #: GBP iterations each round
    records_per_round: int = 8  #: records sent per round (2 per packet): the bandwidth budget
    sigma_odo_xy_m: float = 0.01  #: odometry noise per keyframe, m (plus sigma_odo_rel of the distance)
    sigma_odo_rel: float = 0.05  #: odometry noise per metre travelled
    sigma_odo_theta_rad: float = 0.02  #: heading noise per keyframe, rad
    sigma_range_rel: float = 0.12  #: relative range noise (the IR power law's log-normal error)
    sigma_bearing_rad: float = math.radians(2.0)  #: bearing noise, rad
    target_speed_mps: float = 0.05  #: assumed target speed for the keyframe gap, m/s
    huber_k: float = 1.345  #: robust kernel threshold, Mahalanobis units
    weak_prior_sigma: tuple[float, float] = (100.0, 10.0)  #: first-keyframe prior of non-anchors, (m, rad)
    #: prior at the pose a robot places itself at (from a neighbour's message and its own bearing), (m, rad)
    placement_sigma: tuple[float, float] = (0.5, 0.5)


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    d = np.array([[c, s], [-s, c]]) @ (b[:2] - a[:2])
    return np.array([d[0], d[1], float(wrap_angle(b[2] - a[2]))])


def _compose(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], a[2] + d[2]])


_MAX_INFO = 4.0e9  # float16 square roots of the layout (sigma >= 16 um)


def _sendable(r: peer.GaussRecord) -> bool:
    x, y, th = (float(v) for v in r.mean)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
        return False
    if not (abs(x) < peer.MAX_POSITION_M and abs(y) < peer.MAX_POSITION_M):
        return False
    # a sum of finite entries below the information limit is finite; any inf or nan makes it not
    return math.isfinite(float(r.matrix.sum())) and float(r.matrix.diagonal().max()) < _MAX_INFO


def _heading_carried(m: Gaussian) -> bool:
    """Whether the peer layout can carry ``m``: it wraps headings, so a message whose mean heading
    lies a turn or more from where it was computed would reach the receiver a turn off."""
    return abs(float(m.mean[2]) - m.at_heading) < math.pi


@dataclass
class RobotEstimator:
    """One robot: feed :meth:`on_odometry`, :meth:`on_scan`, :meth:`on_payload`; call
    :meth:`step_round` every ``round_s``; read :meth:`view`."""

    robot: int
    anchor: bool = False
    settings: DecentralSettings = field(default_factory=DecentralSettings)
    node: GBPNode = field(default_factory=GBPNode)

    def __post_init__(self) -> None:
        self._odo: list[tuple[float, np.ndarray, float, float]] = []  # (t, pose, v, w) own odometry frame
        self._keys: list[int] = []
        self._key_odo: dict[int, np.ndarray] = {}
        self._sent: dict[tuple, int] = {}
        self._round = 0
        self.heard: dict[int, tuple[int, Gaussian]] = {}  #: robot -> (its keyframe, its belief)
        self.records_sent = 0
        self.placed = self.anchor  #: whether the own poses are in the shared frame yet

    # -- inputs -----------------------------------------------------------------------------
    def _odo_at(self, t: float) -> np.ndarray | None:
        """Dead-reckoned pose (own odometry frame) at ``t``, or None outside the history."""
        if not self._odo or t < self._odo[0][0]:
            return None
        i = len(self._odo) - 1
        while i > 0 and self._odo[i][0] > t:
            i -= 1
        t0, p, v, w = self._odo[i]
        dt = t - t0
        th = p[2] + 0.5 * w * dt
        return np.array([p[0] + v * dt * math.cos(th), p[1] + v * dt * math.sin(th), p[2] + w * dt])

    def on_odometry(self, e: Odometry) -> None:
        """A new twist, held from ``e.t``."""
        if not e.is_finite():
            return
        if not self._odo:
            self._odo.append((e.t, np.zeros(3), e.v_mps, e.omega_radps))
            return
        p = self._odo_at(e.t)
        if p is not None and e.t >= self._odo[-1][0]:
            self._odo.append((e.t, p, e.v_mps, e.omega_radps))

    def advance(self, t: float) -> None:
        """Create the keyframes up to ``t`` (s) and drop those older than the window."""
        s = self.settings
        if not self._odo:
            return
        k = self._keys[-1] + 1 if self._keys else math.ceil(self._odo[0][0] / s.keyframe_s - 1e-9)
        while k * s.keyframe_s <= t:
            self._add_keyframe(k)
            k += 1
        self._slide(t)

    def _add_keyframe(self, k: int) -> None:
        s = self.settings
        p = self._odo_at(k * s.keyframe_s)
        if p is None:
            return
        self._key_odo[k] = p
        key = (self.robot, k)
        if not self._keys:
            self.node.add_variable(key, p)
            if self.anchor:
                info = np.diag([1e8, 1e8, 1e8])
            else:
                sp, sa = s.weak_prior_sigma
                info = np.diag([sp**-2, sp**-2, sa**-2])
            self.node.add_factor(("prior", self.robot, k), PriorFactor((key,), p.copy(), info))
        else:
            prev = self._keys[-1]
            z = _between(self._key_odo[prev], p)
            x0 = _compose(self.node.x0[(self.robot, prev)], z)
            self.node.add_variable(key, x0)
            sxy = s.sigma_odo_xy_m + s.sigma_odo_rel * math.hypot(z[0], z[1])
            info = np.diag([sxy**-2, sxy**-2, s.sigma_odo_theta_rad**-2])
            self.node.add_factor(("odo", self.robot, prev), BetweenFactor(((self.robot, prev), key), z, info))
        self._keys.append(k)

    def _slide(self, t: float) -> None:
        s = self.settings
        while len(self._keys) > 1 and self._keys[0] * s.keyframe_s < t - s.window_s:
            old, nxt = self._keys[0], self._keys[1]
            msg = self.node.f2v.get((("odo", self.robot, old), (self.robot, nxt)))
            self.node.remove_variables([(self.robot, old)])
            if msg is not None:
                self.node.add_factor(("prior", self.robot, nxt), PriorFactor(((self.robot, nxt),), msg.mean, msg.lam))
            self._keys.pop(0)
            self._key_odo.pop(old, None)
        horizon = self._odo[-1][0] - s.window_s - 2 * s.keyframe_s
        while len(self._odo) > 2 and self._odo[1][0] < horizon:
            self._odo.pop(0)

    def on_scan(self, scan: Scan) -> int:
        """Add a factor per usable detection of another robot (one per keyframe pair);
        returns how many were added."""
        s = self.settings
        added = 0
        for d in scan.detections:
            j = d.target
            if j is None or j == self.robot or not d.is_usable():
                continue
            a = math.floor(d.t / s.keyframe_s + 1e-9)
            b = round(d.t / s.keyframe_s)
            fid = ("det", self.robot, a, j, b)
            if (self.robot, a) not in self.node.x0 or fid in self.node.factors:
                continue
            po, pt = self._key_odo[a], self._odo_at(d.t)
            if pt is None:
                continue
            off = _between(po, pt)
            gap = abs(d.t - b * s.keyframe_s) * s.target_speed_mps
            sr2 = (s.sigma_range_rel * d.range_m) ** 2 + gap**2
            sb2 = s.sigma_bearing_rad**2 + (gap / d.range_m) ** 2
            f = RangeBearingFactor(
                ((self.robot, a), (j, b)),
                np.array([d.range_m, d.bearing_rad]),
                np.diag([1.0 / sr2, 1.0 / sb2]),
                off,
                s.huber_k,
            )
            sensor = _compose(self.node.x0[(self.robot, a)], off)
            ang = sensor[2] + d.bearing_rad
            guess = np.array([sensor[0] + d.range_m * math.cos(ang), sensor[1] + d.range_m * math.sin(ang), 0.0])
            if (j, b) in self.node.remote_x0:
                guess = self.node.remote_x0[(j, b)]
            self.node.add_factor(fid, f, {(j, b): guess})
            added += 1
        return added

    def on_payload(self, payload: bytes) -> bool:
        """One received radio payload; False if it was not a peer message."""
        return self.on_message(peer.decode(payload))

    def on_message(self, msg: peer.PeerMessage | None) -> bool:
        """One received payload already decoded (``peer.decode``; its arrays are only read, so
        receivers of one packet may share it); False for None or an own message."""
        if msg is None or msg.sender == self.robot:
            return False
        for r in msg.records:
            g = Gaussian(r.mean, r.matrix)
            if msg.kind == peer.F2V and r.peer == self.robot:
                self.node.receive_f2v(("det", msg.sender, r.obs_key, self.robot, r.tgt_key), (self.robot, r.tgt_key), g)
            elif msg.kind == peer.V2F and r.peer == self.robot:
                self.node.receive_v2f(("det", self.robot, r.obs_key, msg.sender, r.tgt_key), (msg.sender, r.tgt_key), g)
            elif msg.kind == peer.BELIEF:
                self.node.receive_belief((msg.sender, r.tgt_key), g)
                last = self.heard.get(msg.sender)
                if last is None or r.tgt_key >= last[0]:
                    self.heard[msg.sender] = (r.tgt_key, g)
        return True

    # -- placement --------------------------------------------------------------------------
    def try_place(self) -> bool:
        """Move the own poses into the shared frame once a neighbour's factor has said where
        one of them is (its F2V message's position) and an own detection of a neighbour with a
        known belief gives the heading there: theta = direction to it - measured bearing."""
        if self.placed:
            return True
        for (_, key), m in self.node.remote_f2v.items():
            w = np.linalg.eigvalsh(m.lam[:2, :2])
            if w.min() < 1.0 / 0.3**2:
                continue
            b = key[1]
            for fid, f in self.node.factors.items():
                if fid[0] != "det" or abs(fid[2] - b) > 1 or f.keys[1] not in self.node.heard_beliefs:
                    continue
                a = fid[2]
                pj = self.node.remote_x0[f.keys[1]][:2]
                pi = m.mean[:2]
                rb = f
                assert isinstance(rb, RangeBearingFactor)
                th_sensor = math.atan2(pj[1] - pi[1], pj[0] - pi[0]) - float(rb.z[1])
                th_a = th_sensor - float(rb.offset[2])
                th_b = th_a + float(wrap_angle(self._key_odo[b][2] - self._key_odo[a][2]))
                world_b = np.array([pi[0], pi[1], th_b])
                self._rebase(world_b, b)
                return True
        return False

    def _rebase(self, world_b: np.ndarray, b: int) -> None:
        ob = self._key_odo[b]
        dth = world_b[2] - ob[2]
        c, s_ = math.cos(dth), math.sin(dth)
        for k in self._keys:
            o = self._key_odo[k] - ob
            x = np.array(
                [world_b[0] + c * o[0] - s_ * o[1], world_b[1] + s_ * o[0] + c * o[1], self._key_odo[k][2] + dth]
            )
            key = (self.robot, k)
            self.node.x0[key] = x
            self.node.beliefs[key] = Gaussian(x.copy(), 1e-6 * np.eye(3))
        self.node.f2v.clear()
        sp, sa = self.settings.placement_sigma
        self.node.add_factor(
            ("placed", self.robot, b),
            PriorFactor(((self.robot, b),), world_b.copy(), np.diag([sp**-2, sp**-2, sa**-2])),
        )
        for f in self.node.factors.values():
            if isinstance(f, PriorFactor):
                f.z = self.node.x0[f.keys[0]].copy()
            elif isinstance(f, RangeBearingFactor) and f.keys[1] not in self.node.heard_beliefs:
                sensor = _compose(self.node.x0[f.keys[0]], f.offset)
                ang = sensor[2] + float(f.z[1])
                r = float(f.z[0])
                self.node.remote_x0[f.keys[1]] = np.array(
                    [sensor[0] + r * math.cos(ang), sensor[1] + r * math.sin(ang), 0.0]
                )
        self.placed = True

    # -- rounds -----------------------------------------------------------------------------
    def step_round(self) -> list[bytes]:
        """GBP iterations, then this round's payloads (at most ``records_per_round`` records,
        the longest unsent first, newest keyframes first among equals); nothing but waiting
        for placement before the own poses are in the shared frame."""
        if not self.begin_round():
            return []
        self.node.iterate(self.settings.iterations_per_round)
        return self.end_round()

    def begin_round(self) -> bool:
        """The first part of :meth:`step_round`: count the round and try the placement;
        whether the GBP iterations and :meth:`end_round` follow (a caller iterating many
        robots' nodes together runs ``settings.iterations_per_round`` of them in between)."""
        self._round += 1
        return self.try_place()

    def end_round(self) -> list[bytes]:
        """The last part of :meth:`step_round`: this round's payloads."""
        s = self.settings
        cand: list[tuple[tuple, int, peer.GaussRecord]] = []
        for fid, _key, m in self.node.outgoing_f2v():
            _, _, a, j, b = fid
            if _heading_carried(m):
                cand.append((("f", fid), peer.F2V, peer.GaussRecord(j, a, b, m.mean, m.lam)))
        for fid, _key, m in self.node.outgoing_v2f():
            _, i, a, _, b = fid
            if _heading_carried(m):
                cand.append((("v", fid), peer.V2F, peer.GaussRecord(i, a, b, m.mean, m.lam)))
        beliefs = dict(self.node.outgoing_beliefs())
        if self._keys:
            latest = (self.robot, self._keys[-1])
            beliefs.setdefault(latest, self.node.beliefs[latest])
        for key, m in beliefs.items():
            cand.append((("b", key), peer.BELIEF, peer.GaussRecord(0, key[1], key[1], m.mean, m.lam)))
        cand.sort(key=lambda c: (self._sent.get(c[0], -1), -c[2].tgt_key))
        chosen: list[tuple[tuple, int, peer.GaussRecord]] = []
        for c in cand:  # the first sendable ones in that order
            if len(chosen) == s.records_per_round:
                break
            if _sendable(c[2]):
                chosen.append(c)
        out: list[bytes] = []
        for kind in peer.KINDS:
            recs = [c[2] for c in chosen if c[1] == kind]
            if recs:
                out += peer.pack(self.robot, kind, recs)
        for c in chosen:
            self._sent[c[0]] = self._round
        self.records_sent += len(chosen)
        return out

    def view(self) -> dict[int, tuple[int, np.ndarray, np.ndarray]]:
        """The neighbourhood as known now: robot -> (keyframe, mean (3,), covariance (3, 3));
        itself at its latest keyframe, the others at their latest belief heard."""
        out: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        if self._keys:
            k = self._keys[-1]
            out[self.robot] = (k, self.node.x0[(self.robot, k)].copy(), self.node.covariance((self.robot, k)))
        for j, (k, g) in self.heard.items():
            cov = np.linalg.pinv(g.lam, rcond=1e-9, hermitian=True)
            out[j] = (k, g.mean.copy(), cov)
        return out
