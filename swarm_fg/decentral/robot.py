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
odometry frame with a weak prior and are pulled into place by the messages. With ``landmarks``
(known points, e.g. MRCLAM's surveyed barcodes) the frame is theirs instead: no robot is the
anchor, a detection of a landmark is a factor on the observer's keyframe alone
(``("lm", observer, obs_key, landmark)``), and a robot places itself from its own landmark
detections (a rigid fit of where its odometry frame sees them onto where they are).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.convert import wrap_angle
from ..core.events import Odometry, Scan
from ..graph.correlation import PairCorrelation
from ..metrics.alignment import align_se2, apply_se2
from ..protocol import peer
from .factors import KERNELS, BetweenFactor, KnownPointFactor, PriorFactor, RangeBearingFactor
from .gaussian import Gaussian
from .gbp import GBPNode

__all__ = ["DecentralSettings", "RobotEstimator", "LANDMARK_MODE"]


#: what landmark mode changes in the settings: a robot that sees one landmark at a time has a
#: weakly determined rotation about it, along which undamped synchronous GBP oscillates (period
#: two, growing until the trust region holds it); damped messages and one more iteration a
#: round converge (tests/test_decentral_landmarks.py; docs/decentralized.md, "Landmark mode")
LANDMARK_MODE: dict = {"damping": 0.3, "iterations_per_round": 3}


@dataclass(frozen=True)
class DecentralSettings:
    """The per-robot estimator's constants."""

    keyframe_s: float = 1.0  #: keyframe period, s
    window_s: float = 12.0  #: keyframes kept, s
    round_s: float = 0.5  #: message round: GBP iterations, then sending, s
    iterations_per_round: int = 2  #: GBP iterations each round
    damping: float = 0.0  #: factor-to-variable message damping in [0, 1) (GBPNode.damping)
    records_per_round: int = 16  #: records sent per round (2 per packet): the bandwidth budget
    #: time slots per round (firmware/PROTOCOL.md §4.1): robot r sends in slot r mod tdma_slots;
    #: 0: at random instants of the round (pure ALOHA)
    tdma_slots: int = 32
    sigma_odo_xy_m: float = 0.01  #: odometry noise per keyframe, m (plus sigma_odo_rel of the distance)
    sigma_odo_rel: float = 0.05  #: odometry noise per metre travelled
    sigma_odo_theta_rad: float = 0.02  #: heading noise per keyframe, rad
    #: random-walk odometry noise, added in quadrature to the above: m per sqrt(m) driven,
    #: rad per sqrt(rad) turned, rad per sqrt(m) driven
    sigma_odo_per_sqrt_m: float = 0.0
    sigma_odo_rad_per_sqrt_rad: float = 0.0
    sigma_odo_rad_per_sqrt_m: float = 0.0
    sigma_range_rel: float = 0.12  #: relative range noise (the IR power law's log-normal error)
    sigma_range_m: float = 0.0  #: range noise independent of the range, m (added to sigma_range_rel * range)
    sigma_bearing_rad: float = math.radians(2.0)  #: bearing noise, rad
    target_speed_mps: float = 0.05  #: assumed target speed for the keyframe gap, m/s
    huber_k: float = 1.345  #: robust kernel threshold, Mahalanobis units
    robust: str = "huber"  #: robust kernel of the detection factors (factors.KERNELS)
    #: error correlation time (s) and share of the landmark ranges (graph.correlation; 0: white)
    landmark_range_correlation_s: float = 0.0
    landmark_range_correlated_share: float = 1.0
    covariance_scale: float = 1.0  #: factor on the covariances a view reports (the estimate does not change)
    weak_prior_sigma: tuple[float, float] = (100.0, 10.0)  #: first-keyframe prior of non-anchors, (m, rad)
    #: prior at the pose a robot places itself at (from a neighbour's message and its own bearing), (m, rad)
    placement_sigma: tuple[float, float] = (0.5, 0.5)
    #: a landmark placement is taken when its rigid fit leaves at most this RMS residual, m
    landmark_fit_rms_m: float = 0.5

    def __post_init__(self) -> None:
        if not (0.0 <= self.damping < 1.0):
            raise ValueError(f"message damping must be in [0, 1), got {self.damping}")
        if self.robust not in KERNELS:
            raise ValueError(f"unknown robust kernel {self.robust!r}; choose from {', '.join(KERNELS)}")

    @classmethod
    def from_estimator_defaults(cls, defaults: dict | None, landmarks: bool = False) -> DecentralSettings:
        """The settings for a run whose configuration carries its own sensor and odometry model
        (``config.params["estimator_defaults"]``, keyed by ``EstimatorSettings`` names, e.g.
        MRCLAM's camera): range sigma ``sigma_range_m + sigma_range_per_m * range``, bearing
        sigma, kernel, the random-walk odometry model with its floors, the landmark ranges'
        correlation and, in landmark mode (``landmarks``), ``covariance_scale_landmarks`` and
        :data:`LANDMARK_MODE`. Keys it does not name keep this class's defaults."""
        d = defaults or {}
        kw: dict = {}
        for ours, theirs in (
            ("sigma_range_m", "sigma_range_m"),
            ("sigma_range_rel", "sigma_range_per_m"),
            ("sigma_bearing_rad", "sigma_bearing_rad"),
            ("huber_k", "huber_k"),
            ("sigma_odo_per_sqrt_m", "odom_sigma_per_sqrt_m"),
            ("sigma_odo_rad_per_sqrt_rad", "odom_sigma_rad_per_sqrt_rad"),
            ("sigma_odo_rad_per_sqrt_m", "odom_sigma_rad_per_sqrt_m"),
            ("sigma_odo_xy_m", "odom_sigma_floor_m"),
            ("sigma_odo_theta_rad", "odom_sigma_floor_rad"),
            ("landmark_range_correlation_s", "range_correlation_time_s"),
            ("landmark_range_correlated_share", "range_correlated_share"),
        ):
            if d.get(theirs) is not None:
                kw[ours] = float(d[theirs])
        if d.get("robust") in KERNELS:
            kw["robust"] = d["robust"]
        if "sigma_odo_per_sqrt_m" in kw:
            kw["sigma_odo_rel"] = 0.0  # the random walk replaces the linear per-metre term
        if landmarks:
            kw.update(LANDMARK_MODE)
            if d.get("covariance_scale_landmarks") is not None:
                kw["covariance_scale"] = float(d["covariance_scale_landmarks"])
        return replace(cls(), **kw)


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    d = np.array([[c, s], [-s, c]]) @ (b[:2] - a[:2])
    return np.array([d[0], d[1], float(wrap_angle(b[2] - a[2]))])


def _compose(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], a[2] + d[2]])


def _sighted(keyframe_pose: np.ndarray, offset: np.ndarray, range_m: float, bearing_rad: float) -> np.ndarray:
    """Where a detection (range m, bearing rad CCW from forward) puts its target, as a pose
    (x_m, y_m, 0) in the frame of ``keyframe_pose`` (3,): seen from that pose composed with the
    sensor ``offset`` (3,)."""
    sensor = _compose(keyframe_pose, offset)
    ang = sensor[2] + bearing_rad
    return np.array([sensor[0] + range_m * math.cos(ang), sensor[1] + range_m * math.sin(ang), 0.0])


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
    #: known points: id -> (x_m, y_m, sigma_m) in the world frame (landmark mode; empty: none)
    landmarks: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    #: ids of the swarm's robots (detections of other ids are dropped); None: any id
    robots: frozenset[int] | None = None

    def __post_init__(self) -> None:
        self._odo: list[tuple[float, np.ndarray, float, float]] = []  # (t, pose, v, w) own odometry frame
        self._keys: list[int] = []
        self._key_odo: dict[int, np.ndarray] = {}
        self._sent: dict[tuple, int] = {}
        self._round = 0
        self.heard: dict[int, tuple[int, Gaussian]] = {}  #: robot -> (its keyframe, its belief)
        self.records_sent = 0
        self.placed = self.anchor  #: whether the own poses are in the shared frame yet
        s = self.settings
        self.node.damping = s.damping
        self._landmark_corr = PairCorrelation(
            s.landmark_range_correlation_s, s.landmark_range_correlated_share, 0.0, 0.0
        )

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
            dist = math.hypot(z[0], z[1])
            sxy = math.sqrt((s.sigma_odo_xy_m + s.sigma_odo_rel * dist) ** 2 + s.sigma_odo_per_sqrt_m**2 * dist)
            sth = math.sqrt(
                s.sigma_odo_theta_rad**2
                + s.sigma_odo_rad_per_sqrt_rad**2 * abs(z[2])
                + s.sigma_odo_rad_per_sqrt_m**2 * dist
            )
            info = np.diag([sxy**-2, sxy**-2, sth**-2])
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
        """Add a factor per usable detection of another robot (one per keyframe pair) or of a
        landmark (one per keyframe and landmark); returns how many were added."""
        s = self.settings
        added = 0
        for d in scan.detections:
            j = d.target
            if j is None or j == self.robot or not d.is_usable():
                continue
            if j in self.landmarks:
                added += self._add_landmark_detection(d.t, j, d.range_m, d.bearing_rad)
                continue
            if self.robots is not None and j not in self.robots:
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
            sr2 = (s.sigma_range_m + s.sigma_range_rel * d.range_m) ** 2 + gap**2
            sb2 = s.sigma_bearing_rad**2 + (gap / d.range_m) ** 2
            f = RangeBearingFactor(
                ((self.robot, a), (j, b)),
                np.array([d.range_m, d.bearing_rad]),
                np.diag([1.0 / sr2, 1.0 / sb2]),
                off,
                s.huber_k,
                s.robust,
            )
            guess = _sighted(self.node.x0[(self.robot, a)], off, d.range_m, d.bearing_rad)
            if (j, b) in self.node.remote_x0:
                guess = self.node.remote_x0[(j, b)]
            self.node.add_factor(fid, f, {(j, b): guess})
            added += 1
        return added

    def _add_landmark_detection(self, t: float, j: int, range_m: float, bearing_rad: float) -> int:
        """A factor on the keyframe ``floor(t / keyframe_s)`` from a detection of landmark
        ``j`` at ``t`` (s; range m, bearing rad); 1 if added, 0 if that keyframe is not held
        or already has one of ``j``. The range sigma grows with the pair's error correlation
        (graph.correlation) since its previous factor."""
        s = self.settings
        a = math.floor(t / s.keyframe_s + 1e-9)
        fid = ("lm", self.robot, a, j)
        if (self.robot, a) not in self.node.x0 or fid in self.node.factors:
            return 0
        pt = self._odo_at(t)
        if pt is None:
            return 0
        x, y, sl = self.landmarks[j]
        fr, _ = self._landmark_corr.sigma_factors(self.robot, j, t)
        sr2 = ((s.sigma_range_m + s.sigma_range_rel * range_m) * fr) ** 2 + sl**2
        sb2 = s.sigma_bearing_rad**2 + (sl / range_m) ** 2
        f = KnownPointFactor(
            ((self.robot, a),),
            np.array([range_m, bearing_rad]),
            np.diag([1.0 / sr2, 1.0 / sb2]),
            _between(self._key_odo[a], pt),
            np.array([x, y]),
            s.huber_k,
            s.robust,
        )
        self.node.add_factor(fid, f)
        return 1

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
        if self.landmarks and self._place_by_landmarks():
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

    def _place_by_landmarks(self) -> bool:
        """Place the own poses by a rigid fit (rotation and translation, least squares) of where
        the landmark factors in the window put their landmarks in the own odometry frame onto
        their known positions; needs landmarks at least 0.5 m apart and a fit within
        ``landmark_fit_rms_m``."""
        seen, known = [], []
        for fid, f in self.node.factors.items():
            if fid[0] != "lm" or fid[2] not in self._key_odo:
                continue
            assert isinstance(f, KnownPointFactor)
            seen.append(_sighted(self._key_odo[fid[2]], f.offset, float(f.z[0]), float(f.z[1]))[:2])
            known.append(f.point)
        if len(seen) < 2:
            return False
        q, p = np.array(seen), np.array(known)
        if float(np.max(np.linalg.norm(p - p[0], axis=1))) < 0.5:
            return False
        rot, shift = align_se2(q, p)
        if (
            float(np.sqrt(np.mean(np.sum((apply_se2(rot, shift, q) - p) ** 2, axis=1))))
            > self.settings.landmark_fit_rms_m
        ):
            return False
        b = self._keys[-1]
        ob = self._key_odo[b]
        xy = apply_se2(rot, shift, ob[None, :2])[0]
        self._rebase(np.array([xy[0], xy[1], ob[2] + rot]), b)
        return True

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
                self.node.remote_x0[f.keys[1]] = _sighted(
                    self.node.x0[f.keys[0]], f.offset, float(f.z[0]), float(f.z[1])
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
        itself at its latest keyframe once placed in the shared frame, the others at their
        latest belief heard."""
        out: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        scale = self.settings.covariance_scale
        if self._keys and self.placed:
            k = self._keys[-1]
            out[self.robot] = (k, self.node.x0[(self.robot, k)].copy(), scale * self.node.covariance((self.robot, k)))
        for j, (k, g) in self.heard.items():
            cov = np.linalg.pinv(g.lam, rcond=1e-9, hermitian=True)
            out[j] = (k, g.mean.copy(), scale * cov)
        return out
