"""The paper's baseline: one unscented Kalman filter per robot, other robots as exact landmarks.

Reproduces Miller & Wallace (shared/reference/paper-miller-wallace.tex, "Kalman Filtering") and
the original controller (shared/reference/swarm-thesis-hardware-and-software.md §2.7):

* one filterpy ``UnscentedKalmanFilter`` per robot, state (x_m, y_m, theta_rad) in one shared
  world frame; Merwe scaled sigma points n=3, alpha=1e-5, beta=2, kappa=0;
* predict in fixed steps of 1/30 s (the controller's 30 Hz tick) with process noise
  Q = diag(sigma_x^2, sigma_y^2, sigma_theta^2) per step, sigma_x = sigma_y = 0.1 cm,
  sigma_theta = 0.03 rad (the paper's numbers);
* on each scan, one update of the observer's filter with all its detections of other robots,
  z = [r_1, b_1, r_2, b_2, ...], R = diag(sigma_dist^2, sigma_angle^2, ...), sigma_dist = 0.15 m,
  sigma_angle = 0.15 rad (optionally a range sigma growing with range, ``sigma_range_per_m``,
  the factor graph's sensor model; 0 by default); each target sits at its own filter's **current mean**, treated as an
  exact landmark (its uncertainty and any cross-covariance are ignored, as in the paper);
* angle-aware means and residuals (wrapped bearings and headings, circular means);
* initial state from direct estimation (``swarm_fg.init.initialize_from_scans``);
* P0 = diag(5 px^2, 5 px^2, 0.1 rad^2) of the original code (5 px = 1 cm): sigma 4.5 mm, 0.32 rad.

Deviations from the paper / original code, and why:

1. **Motion model**: the exact arc integration of the body twist shared with the factor graph
   (``models.diffdrive``), fed by the odometry events (zero-order hold). The original ``move()``
   used an ICC radius with ``l/4`` instead of ``l/2`` (half the forward speed whenever the
   wheels differ), bent the arc the wrong way, copied the firmware's integer speed rounding and
   crashed for |s| < 1 or > 1024; here the speed quantisation is done once, in ``convert``.
2. **Units and frames**: SI and REP-103 (x forward, y left, CCW) instead of 5 px/cm, y-down and
   theta = -heading; this changes no numbers, only signs and scale.
3. **Detection times**: each detection is modelled at its own sample time t_d: the observer's
   pose at t_d is its state composed with its odometry from now to t_d, and the target's
   position likewise from its own filter and odometry (still one update per scan, causal). The
   original treated the whole ~1 s sweep as instantaneous at arrival
   (``UKFSettings.use_detection_times=False`` restores that).
4. **Stale sigma points**: filterpy's ``update`` reuses the sigma points of the last predict;
   they are redrawn from the current (x, P) before every update (see ``angle_ukf``).
5. **Dropped detections**: self-detections (a robot seeing its own beacon), ambiguous targets
   (shared beacon channel, ``target=None``), unknown ids and non-finite ranges are dropped and
   counted. The original dropped self-detections too but mapped an ambiguous channel to the
   first robot using it.
6. **Robots that direct estimation leaves unconstrained** are not held back (the original
   waited for every robot): they join when an initialised robot sees them (position from that
   detection) and they see an initialised robot (heading), with P0 from
   ``late_join_sigma_*``.
7. **Landmarks** (anchors with known positions, e.g. MRCLAM), when ``use_landmarks`` and the
   run has some: they are exact landmarks like the other robots, and the filters live in the
   anchors' frame from the start. Direct estimation (which works in an arbitrary frame) is then
   not used: a robot starts when it has seen two distinct landmarks within
   ``landmark_fix_window_s`` (its pose is the best-fit SE(2) of those sightings, brought to one
   time by its odometry), or joins from robot sightings as in 6.
8. **Fault handling**: the original crashed or reset ("covariance broken") when P lost
   positive definiteness. Here P is symmetrised before each factorisation (as the original
   did), a failed update is skipped and a failed predict resets P to P0 at the current mean;
   all are counted and reported in ``SwarmEstimate.info``, never raised. A filter whose
   position sigma exceeds ``divergence_sigma_m`` is reported as diverged.

9. **Process noise timing**: Q is added once per fixed 1/30 s step of the filter's own clock
   (the original added it once per GUI tick whatever the tick's length; identical at 30 Hz).

Implementation notes: filterpy's ``UnscentedKalmanFilter`` and ``MerweScaledSigmaPoints`` do
the work; the unscented transform passed to them is a vectorised equivalent of filterpy's with
the angle handling (same numbers, no per-sigma-point Python loop). With alpha = 1e-5 the sigma
points sit ~1.7e-5 sigma from the mean with weights of about +-1e10: the mean still carries the
second-order terms (e.g. the curved mean under heading uncertainty) but loses ~1e-6 relative
precision to cancellation; kept for fidelity, with P symmetrised before every factorisation.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.convert import wrap_angle
from ..core.errors import EstimationError, InputError, SwarmFGError
from ..core.estimate import RobotTrajectory, SwarmEstimate
from ..core.events import Odometry, RunConfig, Scan
from ..core.progress import progress as progress_bar
from ..core.run import RunLog
from ..core.validate import MIN_SIGMA, check_numeric_fields
from ..init import initialize_from_scans
from ..metrics.alignment import align_se2
from ..models.sensor import predict_range_bearing
from .angle_ukf import AngleAwareUKF, FilterFault
from .twist_history import TwistHistory, compose_fast

__all__ = ["UKFSettings", "estimate_ukf", "DROP_REASONS"]

log = logging.getLogger(__name__)

_STATE_ANGLES = np.array([False, False, True])

#: Reasons a detection is not used by the UKF (keys of ``info["dropped"]``).
DROP_REASONS = (
    "self",
    "ambiguous",
    "unknown_target",
    "invalid",
    "before_init",
    "observer_uninitialised",
    "target_uninitialised",
    "landmark_unused",
    "landmark_before_fix",
)


@dataclass(frozen=True)
class UKFSettings:
    """Settings of the paper's UKF baseline (defaults are the paper's / original code's)."""

    sigma_range_m: float = 0.15
    """1-sigma range noise, m (paper: sigma_dist = 15 cm)."""
    sigma_bearing_rad: float = 0.15
    """1-sigma bearing noise, rad (paper: sigma_angle = 0.15 rad)."""
    sigma_range_per_m: float = 0.0
    """Extra range sigma per metre of measured range (m/m), as the factor graph's; 0 = the paper's
    fixed R (a camera, e.g. MRCLAM, has noise growing with range)."""
    process_sigma_xy_m: float = 0.001
    """Process noise per predict step on x and y, world frame, m (paper: 0.1 cm)."""
    process_sigma_theta_rad: float = 0.03
    """Process noise per predict step on heading, rad (paper: 0.03 rad)."""
    step_s: float = 1.0 / 30.0
    """Predict step, s (the controller's 30 Hz tick; Q is added once per step)."""
    alpha: float = 1e-5
    """Merwe sigma-point spread (paper: 1e-5)."""
    beta: float = 2.0
    """Merwe prior-knowledge parameter (paper: 2)."""
    kappa: float = 0.0
    """Merwe secondary scaling (paper: 3 - n = 0)."""
    initial_sigma_xy_m: float = math.sqrt(5.0) / 500.0
    """1-sigma of the initial position, m (original P0 = 5 px^2 at 5 px/cm: 4.5 mm)."""
    initial_sigma_theta_rad: float = math.sqrt(0.1)
    """1-sigma of the initial heading, rad (original P0 = 0.1 rad^2)."""
    late_join_sigma_xy_m: float = 0.15
    """1-sigma position of a robot that joins after initialisation, m (one range sigma)."""
    late_join_sigma_theta_rad: float = 0.3
    """1-sigma heading of a robot that joins after initialisation, rad."""
    late_join_max_age_s: float = 3.0
    """Oldest sighting of a joining robot that may be combined with its own scan, s."""
    landmark_fix_window_s: float = 3.0
    """Landmark mode: sightings of two landmarks within this span start a robot, s."""
    use_landmarks: bool = True
    """Use detections of RunConfig.landmarks as exact known points (anchor frame)."""
    use_detection_times: bool = True
    """Model each detection at its own sample time (False: at the step the scan arrives)."""
    output_interval_s: float = 0.1
    """Interval of the emitted causal pose estimates, s."""
    init_max_window_s: float = 10.0
    """Longest window of scans the direct-estimation initialiser may use, s."""
    divergence_sigma_m: float = 10.0
    """Position 1-sigma above which a robot's filter is reported as diverged, m."""
    max_extrapolation_s: float = 1.5
    """A robot's estimates are emitted only up to this long after its last odometry sample, s (as
    the factor graph's EstimatorSettings.max_extrapolation_s): after that its filter only replays
    the last twist. Its filter keeps running and is emitted again when odometry resumes."""

    def __post_init__(self) -> None:
        check_numeric_fields(self, "UKFSettings.")
        for name in ("sigma_range_m", "sigma_bearing_rad"):
            if not getattr(self, name) >= MIN_SIGMA:
                raise InputError(f"UKFSettings.{name} must be >= {MIN_SIGMA:g}, got {getattr(self, name)}")
        if self.sigma_range_per_m < 0:
            raise InputError(f"UKFSettings.sigma_range_per_m must be >= 0, got {self.sigma_range_per_m}")
        for name in (
            "sigma_range_m",
            "sigma_bearing_rad",
            "process_sigma_xy_m",
            "process_sigma_theta_rad",
            "step_s",
            "initial_sigma_xy_m",
            "initial_sigma_theta_rad",
            "output_interval_s",
            "max_extrapolation_s",
        ):
            if not getattr(self, name) > 0.0:
                raise InputError(f"UKFSettings.{name} must be positive, got {getattr(self, name)}")


def _hx(state: np.ndarray, obs_deltas: np.ndarray, targets_xy: np.ndarray) -> np.ndarray:
    """Predicted [r_1, b_1, r_2, b_2, ...] of the observer sigma point ``state`` (3,)."""
    z = np.empty(2 * len(targets_xy))
    for j in range(len(targets_xy)):
        pose = compose_fast(state, obs_deltas[j])
        z[2 * j], z[2 * j + 1] = predict_range_bearing(pose, targets_xy[j])
    return z


def _fx(state: np.ndarray, dt: float, delta: np.ndarray) -> np.ndarray:
    """Motion model: the state composed with the body-frame odometry delta of this step (diffdrive arc)."""
    return compose_fast(state, delta)


@dataclass
class _Join:
    """A robot waiting to join: where it was last seen, s and m (world)."""

    t: float
    xy: np.ndarray


@dataclass
class _Run:
    """Mutable state of one UKF run (internal)."""

    settings: UKFSettings
    config: RunConfig
    histories: dict[int, TwistHistory]
    filters: dict[int, AngleAwareUKF] = field(default_factory=dict)
    joins: dict[int, _Join] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=lambda: {k: 0 for k in DROP_REASONS})
    updates: int = 0
    odometry_invalid: int = 0
    detections_used: int = 0
    rejected_updates: int = 0
    covariance_resets: int = 0
    nis_sum: float = 0.0
    nis_dim: int = 0
    diverged: dict[int, float] = field(default_factory=dict)
    faults: list[str] = field(default_factory=list)
    joined: dict[int, float] = field(default_factory=dict)
    landmark_fixes: dict[int, list[tuple[float, int, np.ndarray]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        s = self.settings
        self.Q = np.diag([s.process_sigma_xy_m**2, s.process_sigma_xy_m**2, s.process_sigma_theta_rad**2])
        self.P0 = np.diag([s.initial_sigma_xy_m**2, s.initial_sigma_xy_m**2, s.initial_sigma_theta_rad**2])
        self.P_join = np.diag([s.late_join_sigma_xy_m**2, s.late_join_sigma_xy_m**2, s.late_join_sigma_theta_rad**2])
        self.landmarks = {lm.id: np.array([lm.x_m, lm.y_m]) for lm in self.config.landmarks}
        self.use_landmarks = bool(s.use_landmarks and self.landmarks)

    def new_filter(self, x0: np.ndarray, P0: np.ndarray) -> AngleAwareUKF:
        s = self.settings
        x = np.array([x0[0], x0[1], wrap_angle(float(x0[2]))])
        return AngleAwareUKF(x, P0, self.Q, _fx, _STATE_ANGLES, s.alpha, s.beta, s.kappa)

    def fault(self, t: float, robot: int, what: str) -> None:
        if len(self.faults) < 50:
            self.faults.append(f"t={t:.2f}s robot {robot}: {what}")
        log.debug("UKF fault at %.2f s, robot %d: %s", t, robot, what)


def _initial_poses(
    config: RunConfig, scans: Sequence[Scan], settings: UKFSettings, initial: Any
) -> tuple[float, dict[int, np.ndarray], str, str]:
    """(t_ref, poses, status, message) from direct estimation (or the ``initial`` given)."""
    if initial is None:
        try:
            initial = initialize_from_scans(config, scans, max_window_s=settings.init_max_window_s)
        except SwarmFGError as exc:
            raise EstimationError(f"direct estimation could not initialise the UKF: {exc}") from None
    t_ref, result = initial
    free = set(getattr(result, "unconstrained", ()) or ())
    poses = {int(r): np.asarray(p, dtype=float) for r, p in result.poses.items() if r not in free}
    status = str(getattr(result, "status", "ok"))
    message = str(getattr(result, "message", ""))
    if status == "failed" or not poses:
        raise EstimationError(f"direct estimation could not initialise the UKF ({status}): {message}")
    return float(t_ref), poses, status, message


def estimate_ukf(
    run: RunLog, settings: UKFSettings | None = None, *, initial: Any = None, progress: bool = False
) -> SwarmEstimate:
    """Run the paper's per-robot UKFs causally over a run; returns method ``"ukf"``.

    ``run`` is a :class:`swarm_fg.core.run.RunLog` (config, odometry, scans). ``initial`` is an
    optional ``(t_ref_s, DirectResult)`` as returned by ``swarm_fg.init.initialize_from_scans``
    (computed here when omitted; not used in landmark mode, where each robot starts from two
    landmark sightings in the anchors' frame). The returned trajectories hold, every
    ``settings.output_interval_s`` from t_ref on, each robot's filter mean (x_m, y_m, theta_rad)
    and world-frame covariance (3, 3) as known at that time (causal). ``info`` reports the
    initialisation, dropped detections per reason, update counts, mean NIS per measurement
    dimension, faults and divergence. Raises EstimationError only when the filters cannot be
    started at all.
    """
    settings = settings or UKFSettings()
    config: RunConfig = run.config
    if not run.scans:
        raise InputError("the run has no scans: the UKF has nothing to localise from")
    t_start = time.perf_counter()
    known_robots = set(config.robot_ids)
    st = _Run(settings, config, {rid: TwistHistory() for rid in config.robot_ids})
    if st.use_landmarks:
        # anchors' frame from the start: robots fix themselves on landmarks (deviation 7)
        t_ref = min(s.t for s in run.scans) - 1e-6
        poses: dict[int, np.ndarray] = {}
        init_status, init_message = "landmarks", "each robot starts from its first sightings of two landmarks"
    else:
        t_ref, poses, init_status, init_message = _initial_poses(config, run.scans, settings, initial)
    for rid, p in poses.items():
        if rid in known_robots:
            st.filters[rid] = st.new_filter(p, st.P0)
    out: dict[int, list[tuple[float, np.ndarray, np.ndarray]]] = {}

    events = list(run.sensor_events())
    dt = settings.step_s
    t_now = t_ref
    next_out = t_ref

    def emit() -> None:
        for rid, f in st.filters.items():
            t_last = st.histories[rid].t_last
            if t_last is not None and t_now > t_last + settings.max_extrapolation_s + 1e-9:
                continue  # its odometry has stopped: no estimates made of the last twist alone
            out.setdefault(rid, []).append((t_now, f.x.copy(), f.P.copy()))

    def advance(t_event: float) -> None:
        nonlocal t_now, next_out
        while t_now + dt <= t_event + 1e-12:
            for rid, f in st.filters.items():
                delta = st.histories[rid].delta(t_now, t_now + dt)
                try:
                    f.predict(dt, delta=delta)
                except FilterFault as exc:
                    st.covariance_resets += 1
                    st.fault(t_now, rid, f"{exc}; covariance reset to P0")
                    f.set_state(compose_fast(f.x, delta), st.P0)
                sig = math.sqrt(max(f.P[0, 0] + f.P[1, 1], 0.0))
                if sig > settings.divergence_sigma_m and rid not in st.diverged:
                    st.diverged[rid] = t_now
            t_now += dt
            if t_now >= next_out - 1e-9:
                emit()
                next_out += settings.output_interval_s

    emit()
    next_out = t_ref + settings.output_interval_s
    iterator = events
    if progress:
        iterator = progress_bar(events, total=len(events), desc="ukf", unit="ev")
    for ev in iterator:
        if isinstance(ev, Odometry):
            if not ev.is_finite():
                st.odometry_invalid += 1  # dropped: the previous twist holds on
                continue
            if ev.robot in st.histories:
                st.histories[ev.robot].add(ev.t, ev.v_mps, ev.omega_radps)
            if ev.t > t_ref:
                advance(ev.t)
            continue
        if not isinstance(ev, Scan):
            continue
        if ev.t <= t_ref:
            st.dropped["before_init"] += len(ev.detections)
            continue
        advance(ev.t)
        _process_scan(st, ev, t_now)

    emit()
    trajectories = {}
    for rid, rows in out.items():
        t = np.array([r[0] for r in rows])
        # keep the last of duplicated times (the final emit after an update)
        keep = np.append(np.diff(t) > 1e-12, True)
        trajectories[rid] = RobotTrajectory(
            rid, t[keep], np.array([r[1] for r in rows])[keep], np.array([r[2] for r in rows])[keep]
        )
    info = {
        "t_init_s": t_ref,
        "init_status": init_status,
        "init_message": init_message,
        "initialised_robots": sorted(poses),
        "joined_late": {str(k): v for k, v in sorted(st.joined.items())},
        "never_initialised": sorted(known_robots - set(st.filters)),
        "updates": st.updates,
        "detections_used": st.detections_used,
        "dropped": dict(st.dropped),
        "odometry_invalid": st.odometry_invalid,
        "rejected_updates": st.rejected_updates,
        "covariance_resets": st.covariance_resets,
        "nis_per_dim_mean": (st.nis_sum / st.nis_dim) if st.nis_dim else float("nan"),
        "diverged": bool(st.diverged) or st.covariance_resets > 0,
        "diverged_robots": {str(k): v for k, v in sorted(st.diverged.items())},
        "faults": st.faults,
        "landmark_frame": st.use_landmarks,
    }
    if info["diverged"]:
        log.warning("UKF diverged or reset: %s", info["diverged_robots"] or f"{st.covariance_resets} covariance resets")
    return SwarmEstimate("ukf", trajectories, time.perf_counter() - t_start, info)


def _at(st: _Run, rid: int, t_now: float, t_d: float) -> np.ndarray:
    """Body-frame odometry delta of robot ``rid`` from ``t_now`` to the detection time ``t_d``."""
    if not st.settings.use_detection_times:
        return np.zeros(3)
    return st.histories[rid].delta(t_now, t_d)


def _process_scan(st: _Run, scan: Scan, t_now: float) -> None:
    """Classify the scan's detections and update the observer's filter once with the usable ones."""
    observer = scan.robot
    f_obs = st.filters.get(observer)
    if observer not in st.histories:
        st.dropped["unknown_target"] += len(scan.detections)
        return
    obs_deltas: list[np.ndarray] = []
    targets_xy: list[np.ndarray] = []
    z: list[float] = []
    heading_votes: list[float] = []
    for d in scan.detections:
        target = d.target
        if target is None:
            st.dropped["ambiguous"] += 1
            continue
        if target == observer:
            st.dropped["self"] += 1
            continue
        if not d.is_usable():
            st.dropped["invalid"] += 1
            continue
        if target in st.landmarks:
            if not st.use_landmarks:
                st.dropped["landmark_unused"] += 1
                continue
            if f_obs is None:
                st.dropped["landmark_before_fix"] += 1
                local = np.array([d.range_m * math.cos(d.bearing_rad), d.range_m * math.sin(d.bearing_rad), 0.0])
                st.landmark_fixes.setdefault(observer, []).append((d.t, target, local))
                continue
            obs_deltas.append(_at(st, observer, t_now, d.t))
            targets_xy.append(st.landmarks[target])
            z += [d.range_m, d.bearing_rad]
            continue
        if target not in st.histories:
            st.dropped["unknown_target"] += 1
            continue
        f_tgt = st.filters.get(target)
        if f_tgt is None:
            st.dropped["target_uninitialised"] += 1
            if f_obs is not None:
                pose = compose_fast(f_obs.x, _at(st, observer, t_now, d.t))
                seen = compose_fast(
                    pose, np.array([d.range_m * math.cos(d.bearing_rad), d.range_m * math.sin(d.bearing_rad), 0.0])
                )
                st.joins[target] = _Join(d.t, seen[:2])
            continue
        if f_obs is None:
            st.dropped["observer_uninitialised"] += 1
            join = st.joins.get(observer)
            if join is not None and d.t - join.t <= st.settings.late_join_max_age_s:
                txy = compose_fast(f_tgt.x, _at(st, target, t_now, d.t))[:2]
                heading_votes.append(math.atan2(txy[1] - join.xy[1], txy[0] - join.xy[0]) - d.bearing_rad)
            continue
        obs_deltas.append(_at(st, observer, t_now, d.t))
        targets_xy.append(compose_fast(f_tgt.x, _at(st, target, t_now, d.t))[:2])
        z += [d.range_m, d.bearing_rad]

    if f_obs is None:
        if heading_votes:
            heading = math.atan2(sum(math.sin(a) for a in heading_votes), sum(math.cos(a) for a in heading_votes))
            join = st.joins.pop(observer)
            st.filters[observer] = st.new_filter(np.array([join.xy[0], join.xy[1], heading]), st.P_join)
            st.joined[observer] = t_now
        elif st.use_landmarks:
            _try_landmark_fix(st, observer, t_now)
        return
    if z:
        k = len(z) // 2
        cfg = st.settings
        sig_r = cfg.sigma_range_m + cfg.sigma_range_per_m * np.asarray(z[0::2])
        R = np.diag(np.column_stack([sig_r**2, np.full(k, cfg.sigma_bearing_rad**2)]).ravel())
        mask = np.tile([False, True], k)
        try:
            nis = f_obs.update(
                np.array(z), R, _hx, mask, obs_deltas=np.array(obs_deltas), targets_xy=np.array(targets_xy)
            )
            st.updates += 1
            st.detections_used += k
            st.nis_sum += nis
            st.nis_dim += 2 * k
        except FilterFault as exc:
            st.rejected_updates += 1
            st.fault(t_now, observer, str(exc))


def _try_landmark_fix(st: _Run, robot: int, t_now: float) -> None:
    """Start ``robot``'s filter from its recent landmark sightings (landmark mode).

    Each sighting (body-frame point at its time t_d) is brought into the body frame at
    ``t_now`` with the robot's odometry; the best-fit SE(2) of those points onto the landmarks'
    known positions is the robot's pose. Needs two distinct landmarks >= 0.3 m apart.
    """
    window = st.settings.landmark_fix_window_s
    sightings = [x for x in st.landmark_fixes.get(robot, []) if t_now - x[0] <= window]
    st.landmark_fixes[robot] = sightings
    if len({lid for _, lid, _ in sightings}) < 2:
        return
    world = np.array([st.landmarks[lid] for _, lid, _ in sightings])
    if np.max(np.linalg.norm(world - world.mean(axis=0), axis=1)) < 0.15:
        return  # too close together to fix the heading
    local = np.array([compose_fast(_at(st, robot, t_now, t_d), q)[:2] for t_d, _, q in sightings])
    angle, trans = align_se2(local, world)
    st.filters[robot] = st.new_filter(np.array([trans[0], trans[1], angle]), st.P_join)
    st.joined[robot] = t_now
    del st.landmark_fixes[robot]
