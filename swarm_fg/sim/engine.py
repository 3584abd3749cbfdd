"""The simulation loop: stepper robots, IR sweeps, scans, odometry and ground truth.

Time is stepped at the odometry rate (30 Hz). Within a step every robot's true twist is
constant, so any robot's pose at any instant of the step is an exact arc from the step's start.
That lets each sweep sample use its own time: for all samples falling in a step, the
observers' and all targets' poses at those instants are computed at once (numpy, (M, N)).

The sweep model (hardware reference §1.3): each sample the two back-to-back sensors face
two directions 180 degrees apart; a target's peak is the sample whose sensor direction is
nearest the target's (jittered) direction at that sample's time. The detection gets that
sample's time, the sensor's 2-degree direction as bearing, and a range from the receiver's
power-law magnitude model (:mod:`swarm_fg.sim.hardware`). Without noise the bearing and
range are the true ones at the detection's time.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from ..core.convert import (
    firmware_direction_to_bearing,
    m_to_cm,
    magnitude_to_range_m,
    speed_units_to_wheel_mps,
    wrap_angle,
)
from ..core.events import Command, Detection, Event, GroundTruth, Odometry, RobotInfo, RunConfig, Scan
from ..models.behaviour import attraction_repulsion
from ..core.progress import progress
from .hardware import (
    HALF_SWEEP_S,
    MIN_PEAK_SEPARATION_DEG,
    RADIO_LATENCY_S,
    SAMPLE_PERIOD_S,
    SAMPLES_PER_HALF_SWEEP,
    WHEEL_BASE_M,
    RobotHardware,
    detectable,
    draw_hardware,
    in_blind_spot,
    noisy_magnitude,
    sensor_directions_deg,
    wrap_deg,
)
from .scenarios import make_scenario
from .settings import SimResult, SimSettings

__all__ = ["simulate", "FIRST_ROBOT_ID"]

log = logging.getLogger(__name__)

#: Robot ids start at 2, like the original node ids (0 = broadcast, 1 = gateway).
FIRST_ROBOT_ID = 2
_MAX_PEAK_DELTA_DEG = 2.0  # a target further than this from every sample's sensor direction was missed
_SMALL = 1e-9


def _arc(pose: np.ndarray, v: np.ndarray, w: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses (x, y, theta) after driving twist (v, w) for dt from ``pose`` (arrays (K, 3), (K,)); exact arcs.

    Uses ``sin(a)/a = sinc`` and ``(1 - cos a)/a = sin(a/2) sinc(a/2)``, exact at a = 0.
    """
    dth = w * dt
    half = 0.5 * dth
    sinc_half = np.sinc(half / math.pi)
    vdt = v * dt
    dxb = vdt * sinc_half * np.cos(half)  # sin(a)/a = sinc(a/2) cos(a/2)
    dyb = vdt * sinc_half * np.sin(half)
    th = pose[..., 2]
    ct, st = np.cos(th), np.sin(th)
    return pose[..., 0] + ct * dxb - st * dyb, pose[..., 1] + st * dxb + ct * dyb, th + dth


class _Sweeps:
    """Per-observer bookkeeping of the current half-sweep: the best sample per target so far."""

    def __init__(self, n: int) -> None:
        self.delta = np.full((n, n), np.inf)  # |angle to nearest sensor direction| at best sample, deg
        self.t = np.zeros((n, n))
        self.dist = np.zeros((n, n))
        self.bearing = np.zeros((n, n))  # true bearing at the best sample, rad CCW
        self.row_deg = np.zeros((n, n))  # sensor direction of the best sample, deg CW
        self.los_deg = np.zeros((n, n))  # direction target -> observer in the target's frame, deg CCW
        self.jitter = np.zeros((n, n))  # per-sweep bearing jitter, deg
        self.t_start = np.full(n, np.nan)

    def reset(self, i: int, t_start: float, jitter: np.ndarray) -> None:
        self.delta[i] = np.inf
        self.t_start[i] = t_start
        self.jitter[i] = jitter


def _bins(settings: SimSettings) -> np.ndarray:
    n = settings.robots
    return np.arange(n) % (settings.n_bins or n)


def _config(settings: SimSettings, ids: np.ndarray, bins: np.ndarray, hw: RobotHardware) -> RunConfig:
    robots = tuple(
        RobotInfo(id=int(ids[i]), beacon_hz=1000.0 + 200.0 * float(bins[i]), bin=int(bins[i]),
                  range_a=float(hw.host_range_a[i]), range_b=float(hw.range_b[i]), wheel_base_m=WHEEL_BASE_M)
        for i in range(len(ids))
    )
    params: dict[str, Any] = settings.to_params()
    params.update({"sample_period_s": SAMPLE_PERIOD_S, "half_sweep_s": HALF_SWEEP_S,
                   "samples_per_half_sweep": SAMPLES_PER_HALF_SWEEP, "simulator": "swarm_fg.sim",
                   # when each robot's sweep sample 0 was (its boot), for the virtual gateway's v2 direction flags;
                   # the estimators do not read it (a real host does not know it)
                   "sweep_phase_s": {str(int(ids[i])): float(hw.sweep_phase_s[i]) for i in range(len(ids))}})
    return RunConfig(robots=robots, source="sim", scenario=settings.scenario, seed=settings.seed,
                     duration_s=float(settings.duration_s), params=params)


def simulate(settings: SimSettings, progress_bar: bool = False) -> SimResult:
    """Simulate one run. Same settings -> identical events (all randomness from ``settings.seed``).

    Returns a :class:`SimResult` whose ``events`` are time-ordered Odometry (30 Hz, the
    executed commanded wheel speeds: what the host knows), Scan (one per robot per half-sweep,
    at its arrival time; each detection at its own sample time), GroundTruth (30 Hz) and
    Command events. ``progress_bar`` shows a bar on stderr (CLI use).
    """
    settings.validate()
    n = int(settings.robots)
    noise = settings.noise
    seeds = np.random.SeedSequence(settings.seed).spawn(6)
    rng_hw, rng_scn, rng_meas, rng_slip, rng_self, rng_jit = (np.random.default_rng(s) for s in seeds)

    ids = np.arange(n) + FIRST_ROBOT_ID
    bins = _bins(settings)
    bin_count = np.bincount(bins)
    unique_bin = bin_count[bins] == 1
    hw = draw_hardware(n, noise, settings.outlier_rate, settings.range_scale_error,
                       settings.wheel_scale_error, rng_hw, settings.servo_lag_error_deg, settings.range_scale_bias)
    scenario = make_scenario(settings.scenario, n, settings.duration_s, noise, settings.spacing_m, rng_scn,
                             flock_leader=settings.flock_leader)
    config = _config(settings, ids, bins, hw)

    dt = 1.0 / settings.odometry_hz
    n_ticks = max(1, int(round(settings.duration_s * settings.odometry_hz)))
    t_end = n_ticks * dt
    pose = scenario.initial_poses.astype(float).copy()
    events: list[Event] = []
    cmd = np.zeros((n, 2), dtype=int)  # (right, left) firmware units
    cmd_known = np.zeros(n, dtype=bool)
    pending: dict[int, tuple[float, tuple[int, int]]] = {}
    slip_until = np.full(n, -np.inf)
    slip_factor = np.ones((n, 2))  # (left, right)
    sweeps = _Sweeps(n)
    next_sample = np.ceil(-hw.sweep_phase_s / SAMPLE_PERIOD_S - _SMALL).astype(np.int64)
    sweep_ok = (next_sample % SAMPLES_PER_HALF_SWEEP) == 0  # a sweep started before t=0 is not reported
    for i in np.nonzero(sweep_ok)[0]:
        sweeps.reset(i, hw.sweep_phase_s[i] + next_sample[i] * SAMPLE_PERIOD_S, np.zeros(n))
    jitter_deg = math.degrees(settings.sigma_bearing_jitter_rad)

    def sweep_offsets(i: int, first_sample: int) -> np.ndarray:
        """Bearing offsets (deg, CW) of observer i's half-sweep starting at ``first_sample``: jitter
        per target, minus the servo-lag residual whose sign follows the sweep direction."""
        if not noise:
            return np.zeros(n)
        forward = (first_sample // SAMPLES_PER_HALF_SWEEP) % 2 == 0
        return rng_jit.normal(0.0, jitter_deg, n) - hw.servo_lag_deg[i] * (1.0 if forward else -1.0)

    if noise:
        sweeps.jitter = np.stack([sweep_offsets(i, int(next_sample[i])) for i in range(n)])

    stats = {"scans": 0, "detections": 0, "outliers": 0, "saturated": 0, "self_detections": 0,
             "occluded_dropped": 0, "merged": 0, "truncated": 0, "slip_episodes": 0, "commands": 0}
    truth_blocks: list[tuple[float, list[tuple]]] = []  # per scan (arrival, rows), in creation order

    for i in np.nonzero(scenario.auto)[0]:
        events.append(Command(0.0, int(ids[i]), "auto"))
        cmd_known[i] = True

    def wheel_speeds(c: np.ndarray) -> tuple[float, float]:
        return speed_units_to_wheel_mps(int(c[1])), speed_units_to_wheel_mps(int(c[0]))

    exec_lr = np.zeros((n, 2))  # executed (left, right) wheel speeds, m/s
    odo_args: list[Odometry] = [Odometry(0.0, 0, 0.0, 0.0, 0.0, 0.0)] * n  # twist per robot, reused each tick
    id_list = [int(i) for i in ids]
    bin_list = [int(b) for b in bins]
    # fastest wheel: |s| <= 1024 units -> 0.41 m/s (times the wheel scale error); pairs further
    # apart than this at a step's start cannot come within range during the step
    v_max = speed_units_to_wheel_mps(1024) * (1.0 + settings.wheel_scale_error)
    reach = settings.max_range_m + 2.0 * v_max / settings.odometry_hz + 1e-3

    def finish_sweep(o: int, last_sample: int) -> None:
        """Turn observer o's half-sweep ending with sample ``last_sample`` into a Scan (and a behaviour decision)."""
        t_last = float(hw.sweep_phase_s[o] + last_sample * SAMPLE_PERIOD_S)
        arrival = t_last + RADIO_LATENCY_S
        row = sweeps.delta[o]
        cand = np.nonzero(row <= _MAX_PEAK_DELTA_DEG)[0]
        cand = cand[cand != o]
        dist = sweeps.dist[o, cand]
        t_det = sweeps.t[o, cand]
        if noise:
            if settings.outlier_rate is None:  # the standoffs' geometry decides
                occluded = in_blind_spot(hw, cand, sweeps.los_deg[o, cand])
            else:  # a set share of the detections, independently
                occluded = rng_meas.random(len(cand)) < settings.outlier_rate
            mag, saturated = noisy_magnitude(hw, o, cand, dist, occluded, settings.sigma_range_rel, rng_meas,
                                             keep_outliers=settings.outlier_rate is not None)
            keep = detectable(mag)
            stats["occluded_dropped"] += int(np.count_nonzero(~keep & occluded))
            rng_m = magnitude_to_range_m(mag, hw.host_range_a[o], hw.range_b[o])
            rng_m = np.atleast_1d(rng_m)
            bearing = np.asarray(firmware_direction_to_bearing(sweeps.row_deg[o, cand]), dtype=float).reshape(-1)
        else:
            occluded = np.zeros(len(cand), dtype=bool)
            saturated = np.zeros(len(cand), dtype=bool)
            keep = np.ones(len(cand), dtype=bool)
            rng_m = dist * hw.range_scale[o]
            mag = hw.host_range_a[o] * rng_m ** hw.range_b[o]
            bearing = sweeps.bearing[o, cand]
        rows: list[tuple[int, float, float, float, float, int, bool, bool, bool, float]] = []
        # (bin, angle_raw, t, range, bearing, true_index, outlier, saturated, self, magnitude)
        kk = np.nonzero(keep)[0]
        bearing = np.atleast_1d(wrap_angle(bearing[kk])) if len(kk) else np.zeros(0)
        if noise:
            row_deg = sweeps.row_deg[o, cand[kk]]
        else:
            row_deg = np.rint(np.degrees(-bearing)) % 360.0
        raw = ((row_deg + 90.0) % 360.0) - 90.0
        for j, a, tt, r, brg, outl, sat, m in zip(cand[kk].tolist(), raw.tolist(), t_det[kk].tolist(),
                                                    np.asarray(rng_m)[kk].tolist(), bearing.tolist(),
                                                    occluded[kk].tolist(), saturated[kk].tolist(),
                                                    np.asarray(mag)[kk].tolist()):
            rows.append((bin_list[j], a, tt, r, brg, j, outl, sat, False, m))
        if noise and rng_self.random() < settings.self_detection_rate:
            rows.append(_self_detection(o, hw, sweeps, last_sample, rng_self, bins))
        rows = _merge_same_bin(rows, stats)
        rows.sort(key=lambda r: (r[0], r[1]))
        if settings.max_targets is not None and len(rows) > settings.max_targets:
            # firmware: slots 0..8 keep the first peaks found, slot 9 is overwritten by each later one
            stats["truncated"] += len(rows) - settings.max_targets
            rows = rows[: settings.max_targets - 1] + rows[-1:]
        if arrival > t_end + _SMALL:
            return
        dets = []
        truth_rows: list[tuple] = []
        for b, _, t, r, brg, j, outl, sat, is_self, m in rows:
            target = int(ids[j]) if unique_bin[j] else None
            dets.append(Detection(t=t, range_m=r, bearing_rad=brg, target=target, bin=b, magnitude=m))
            truth_rows.append((t, int(ids[o]), int(ids[j]), float(sweeps.dist[o, j]) if not is_self else 0.0,
                               float(sweeps.bearing[o, j]) if not is_self else 0.0, outl, sat, is_self))
            stats["outliers"] += int(outl)
            stats["saturated"] += int(sat and not is_self)
            stats["self_detections"] += int(is_self)
        stats["scans"] += 1
        stats["detections"] += len(dets)
        events.append(Scan(t=arrival, robot=int(ids[o]), detections=tuple(dets), t_start=float(sweeps.t_start[o])))
        truth_blocks.append((arrival, truth_rows))
        if scenario.auto[o]:
            targets = [(m_to_cm(r[3]), _firmware_dir(r[1])) for r in rows]
            pending[o] = (arrival, attraction_repulsion(targets, settings.behaviour))

    ticks = range(n_ticks)
    if progress_bar:
        ticks = progress(ticks, total=n_ticks, desc=f"simulate {settings.scenario}", unit="tick")
    host_cmd = np.zeros((n, 2), dtype=int)
    for k in ticks:
        t = k * dt
        # 1. commands: host-driven robots at the scenario's rate, auto robots when decided
        if k % scenario.update_every_ticks == 0:
            host_cmd = scenario.commands(t, pose)
        new = cmd.copy()
        new[~scenario.auto] = host_cmd[~scenario.auto]
        for o in [o for o, (ta, _) in pending.items() if ta <= t + _SMALL]:
            new[o] = pending.pop(o)[1]
        changed = np.nonzero(np.any(new != cmd, axis=1) | ~cmd_known)[0]
        for i in changed:
            if not scenario.auto[i]:
                events.append(Command(t, int(ids[i]), "drive", right_speed=int(new[i, 0]), left_speed=int(new[i, 1])))
                stats["commands"] += 1
            exec_lr[i] = wheel_speeds(new[i])
        cmd = new
        cmd_known[:] = True
        # 2. wheel slip: truth moves less/differently than the commands say, ~1 s episodes
        if noise and settings.slip_rate_per_s > 0:
            starting = (slip_until < t) & (rng_slip.random(n) < settings.slip_rate_per_s * dt)
            for i in np.nonzero(starting)[0]:
                slip_until[i] = t + settings.slip_duration_s * rng_slip.uniform(0.5, 1.5)
                slip_factor[i] = rng_slip.uniform(0.2, 0.9, 2)
                stats["slip_episodes"] += 1
        slipping = slip_until > t
        true_lr = exec_lr * hw.wheel_scale * np.where(slipping[:, None], slip_factor, 1.0)
        v = 0.5 * (true_lr[:, 0] + true_lr[:, 1])
        w = (true_lr[:, 1] - true_lr[:, 0]) / WHEEL_BASE_M
        # 3. what the host knows, and the truth, at the tick
        for i in changed:
            vl, vr = float(exec_lr[i, 0]), float(exec_lr[i, 1])
            odo_args[i] = Odometry.from_wheels(0.0, 0, vl, vr, WHEEL_BASE_M)
        th_wrapped = wrap_angle(pose[:, 2])
        for i, (px, py, pth) in enumerate(zip(pose[:, 0].tolist(), pose[:, 1].tolist(), th_wrapped.tolist())):
            o_ = odo_args[i]
            events.append(Odometry(t, id_list[i], o_.v_mps, o_.omega_radps, o_.v_left_mps, o_.v_right_mps))
            events.append(GroundTruth(t, id_list[i], px, py, pth))
        # 4. sweep samples inside [t, t + dt), on the pairs that can be within range during the step
        near = np.hypot(pose[:, None, 0] - pose[None, :, 0], pose[:, None, 1] - pose[None, :, 1]) <= reach
        np.fill_diagonal(near, False)
        pairs = _Pairs(near)
        t_next = t + dt
        first = next_sample
        last = _last_sample_before(hw.sweep_phase_s, t_next - _SMALL)
        boundary = (first // SAMPLES_PER_HALF_SWEEP + 1) * SAMPLES_PER_HALF_SWEEP  # first sample of the next sweep
        end_a = np.minimum(last, boundary - 1)
        ok = sweep_ok.copy()
        _sample_range(pairs, np.where(ok, first, end_a + 1), end_a, hw.sweep_phase_s, t, pose, v, w, sweeps,
                      settings.max_range_m)
        done = np.nonzero(last >= boundary - 1)[0]
        t_done = hw.sweep_phase_s[done] + (boundary[done] - 1) * SAMPLE_PERIOD_S
        for o in done[np.argsort(t_done, kind="stable")]:
            if sweep_ok[o]:
                finish_sweep(int(o), int(boundary[o] - 1))
            sweep_ok[o] = True
            sweeps.reset(int(o), float(hw.sweep_phase_s[o] + boundary[o] * SAMPLE_PERIOD_S),
                         sweep_offsets(int(o), int(boundary[o])))
        if len(done):
            _sample_range(pairs, np.where(last >= boundary, boundary, last + 1), last, hw.sweep_phase_s, t, pose, v, w,
                          sweeps, settings.max_range_m)
        next_sample = last + 1
        # 5. move
        x, y, th = _arc(pose, v, w, np.full(n, dt))
        pose = np.column_stack([x, y, th])
    for i in range(n):
        events.append(GroundTruth(t_end, int(ids[i]), float(pose[i, 0]), float(pose[i, 1]), float(wrap_angle(pose[i, 2]))))

    events.sort(key=lambda e: e.t)
    truth_blocks.sort(key=lambda b: b[0])  # stable, like the events: same order as the Scans
    truth_rows = [row for _, rows in truth_blocks for row in rows]
    stats["robots"] = n
    stats["events"] = len(events)
    neighbour_dets = stats["detections"] - stats["self_detections"]
    stats["outlier_share"] = stats["outliers"] / neighbour_dets if neighbour_dets else 0.0  # of non-self detections
    log.info("simulated %s: %d robots, %.1f s, %d events, %d detections (%.1f %% outliers)", settings.scenario, n,
             t_end, len(events), stats["detections"], 100.0 * stats["outlier_share"])
    truth = {
        "hardware": hw,
        "detections": np.array(truth_rows, dtype=[("t", float), ("observer", int), ("target", int), ("range_m", float),
                                                  ("bearing_rad", float), ("outlier", bool), ("saturated", bool),
                                                  ("self", bool)]),
    }
    return SimResult(config=config, events=events, stats=stats, truth=truth)


class _Pairs:
    """Observer -> target pairs that can be within range during a step, grouped by observer (CSR)."""

    def __init__(self, near: np.ndarray) -> None:
        self.obs, self.tgt = np.nonzero(near)  # row-major: sorted by observer
        self.degree = np.count_nonzero(near, axis=1)
        self.start = np.cumsum(self.degree) - self.degree
        self.n = len(near)


def _last_sample_before(phase: np.ndarray, t_limit: float) -> np.ndarray:
    """Per robot, the index of its last sweep sample with time ``phase + k * T < t_limit``."""
    k = np.floor((t_limit - phase) / SAMPLE_PERIOD_S).astype(np.int64)
    k = np.where(phase + (k + 1) * SAMPLE_PERIOD_S < t_limit, k + 1, k)
    return np.where(phase + k * SAMPLE_PERIOD_S >= t_limit, k - 1, k)


def _sample_range(pairs: _Pairs, first: np.ndarray, last: np.ndarray, phase: np.ndarray, t_tick: float,
                  pose: np.ndarray, v: np.ndarray, w: np.ndarray, sweeps: _Sweeps, max_range_m: float) -> None:
    """Sweep samples ``first[i]..last[i]`` of every robot i (all in the current half-sweep of i).

    The samples fall in the odometry step starting at ``t_tick``, with poses ``pose`` (N, 3) and
    true twists ``v``, ``w`` (N,): every robot's pose at a sample's time is an exact arc. For
    each observer-target pair the sample whose sensor direction is nearest the target's
    (jittered) direction is kept in ``sweeps`` if it beats the sweep's best so far.
    """
    count = np.maximum(last - first + 1, 0)
    per_obs = count * pairs.degree
    total = int(per_obs.sum())
    if total == 0:
        return
    # expand (observer, sample k, target) triples
    obs_of = np.repeat(np.arange(pairs.n), per_obs)
    local = np.arange(total) - np.repeat(np.cumsum(per_obs) - per_obs, per_obs)
    deg = pairs.degree[obs_of]
    k = local // deg
    po = obs_of
    pt = pairs.tgt[pairs.start[obs_of] + local % deg]
    sample = first[po] + k
    t_obs = phase[po] + sample * SAMPLE_PERIOD_S
    dt = t_obs - t_tick
    both = np.concatenate([po, pt])
    x, y, th = _arc(pose[both], v[both], w[both], np.concatenate([dt, dt]))
    p = len(po)
    dx, dy = x[p:] - x[:p], y[p:] - y[:p]
    dist = np.hypot(dx, dy)
    world = np.arctan2(dy, dx)
    bearing = world - th[:p]
    dir_cw = -np.degrees(bearing) + sweeps.jitter[po, pt]
    s0, s1 = sensor_directions_deg(sample)
    d0 = np.abs(wrap_deg(dir_cw - s0))
    d1 = np.abs(wrap_deg(dir_cw - s1))
    use1 = d1 < d0
    delta = np.where(use1, d1, d0)
    cand = np.nonzero(dist <= max_range_m)[0]
    if len(cand) == 0:
        return
    # best sample per pair among this call's samples, then against the sweep so far
    key = po[cand] * pairs.n + pt[cand]
    order = np.lexsort((delta[cand], key))
    ks = key[order]
    best = cand[order[np.concatenate([[True], ks[1:] != ks[:-1]])]]
    best = best[delta[best] < sweeps.delta[po[best], pt[best]]]
    if len(best) == 0:
        return
    o, j = po[best], pt[best]
    sweeps.delta[o, j] = delta[best]
    sweeps.t[o, j] = t_obs[best]
    sweeps.dist[o, j] = dist[best]
    sweeps.bearing[o, j] = wrap_angle(bearing[best])
    sweeps.row_deg[o, j] = np.where(use1, s1, s0)[best] % 360.0
    sweeps.los_deg[o, j] = np.degrees(world[best] + math.pi - th[p:][best])


def _angle_raw(row_deg: float) -> float:
    """Firmware parse order key: directions 270..358 come first (as -90..-2), then 0..268."""
    return ((row_deg + 90.0) % 360.0) - 90.0


def _firmware_dir(angle_raw: float) -> float:
    return angle_raw % 360.0


def _self_detection(o: int, hw: RobotHardware, sweeps: _Sweeps, last_sample: int, rng: np.random.Generator,
                    bins: np.ndarray) -> tuple:
    """A robot seeing its own beacon (light leaking/reflected into its sensor): a saturated peak."""
    first = last_sample - (SAMPLES_PER_HALF_SWEEP - 1)
    samples = np.arange(first, last_sample + 1)
    s0, s1 = sensor_directions_deg(samples)
    target_dir = hw.self_direction_deg[o] + rng.normal(0.0, 2.0)
    d0 = np.abs(wrap_deg(target_dir - s0))
    d1 = np.abs(wrap_deg(target_dir - s1))
    k = int(np.argmin(np.minimum(d0, d1)))
    row_deg = float((s1[k] if d1[k] < d0[k] else s0[k]) % 360.0)
    t = float(sweeps.t_start[o] + k * SAMPLE_PERIOD_S)
    mag = float(hw.saturation[o] * rng.uniform(0.97, 1.0))
    r = float(magnitude_to_range_m(mag, hw.host_range_a[o], hw.range_b[o]))
    return (int(bins[o]), _angle_raw(row_deg), t, r, float(wrap_angle(firmware_direction_to_bearing(row_deg))), o,
            False, True, True, mag)


def _merge_same_bin(rows: list[tuple], stats: dict[str, Any]) -> list[tuple]:
    """Peaks of one bin closer than 20 degrees are one peak to the firmware; the stronger wins."""
    out: list[tuple] = []
    for r in sorted(rows, key=lambda r: -r[9]):
        if any(q[0] == r[0] and abs(float(wrap_deg(q[1] - r[1]))) < MIN_PEAK_SEPARATION_DEG for q in out):
            stats["merged"] += 1
            continue
        out.append(r)
    return out
