"""Small exact synthetic runs for the estimation-core tests (independent of swarm_fg.sim).

Robots drive piecewise-constant twists; odometry is emitted at ``odom_hz`` (zero-order hold, so
integrating it reproduces the truth exactly); each robot sweeps once per ``scan_period_s`` with
its own phase, and sees every other robot within ``max_range_m`` at a sample time inside the
sweep that depends on the bearing (like the rotating sensor). Measurements are exact unless
``sigma_range_m``/``sigma_bearing_rad`` are given.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_fg.core.events import Detection, GroundTruth, Landmark, Odometry, RobotInfo, RunConfig, Scan, merge_events
from swarm_fg.core.run import RunLog
from swarm_fg.models.diffdrive import integrate_twist
from swarm_fg.models.sensor import predict_range_bearing


def make_run(
    n_robots: int = 4,
    duration_s: float = 20.0,
    seed: int = 0,
    odom_hz: float = 10.0,
    scan_period_s: float = 1.0,
    sweep_s: float = 0.8,
    max_range_m: float = 10.0,
    sigma_range_m: float = 0.0,
    sigma_bearing_rad: float = 0.0,
    landmarks: tuple[tuple[int, float, float], ...] = (),
    start_times: dict[int, float] | None = None,
    end_times: dict[int, float] | None = None,
    blind: tuple[int, ...] = (),
    no_scans: tuple[int, ...] = (),
    self_only: tuple[int, ...] = (),
    stationary: tuple[int, ...] = (),
    spacing_m: float = 0.8,
) -> tuple[RunLog, dict[int, np.ndarray]]:
    """A RunLog and the true poses (K, 4: t, x, y, theta) per robot at the odometry instants.

    ``blind``: robots nobody can see; ``no_scans``: robots that never report a scan;
    ``self_only``: robots whose scans only ever contain themselves.
    """
    rng = np.random.default_rng(seed)
    ids = list(range(1, n_robots + 1))
    start_times = start_times or {}
    end_times = end_times or {}
    dt = 1.0 / odom_hz
    poses = {}
    for i, rid in enumerate(ids):
        ang = 2 * math.pi * i / n_robots
        poses[rid] = np.array([spacing_m * math.cos(ang), spacing_m * math.sin(ang), rng.uniform(-math.pi, math.pi)])
    odo: list[Odometry] = []
    truth: dict[int, list] = {rid: [] for rid in ids}
    gts: list[GroundTruth] = []
    n_steps = int(round(duration_s * odom_hz))
    twist = {rid: (0.0, 0.0) for rid in ids}
    twists: dict[int, list] = {rid: [] for rid in ids}
    for k in range(n_steps + 1):
        t = k * dt
        for rid in ids:
            if k % int(2 * odom_hz) == 0:
                if rid in stationary:
                    twist[rid] = (0.0, 0.0)
                else:
                    twist[rid] = (rng.uniform(0.0, 0.08), rng.uniform(-0.4, 0.4))
            t0 = start_times.get(rid, 0.0)
            t1 = end_times.get(rid, math.inf)
            v, w = twist[rid]
            truth[rid].append((t, *poses[rid]))
            twists[rid].append((v, w))
            if t0 - 1e-9 <= t <= t1 + 1e-9:
                # the robot is physically there all the time; it only reports odometry in [t0, t1]
                odo.append(Odometry(t, rid, v, w))
                gts.append(GroundTruth(t, rid, *poses[rid]))
            # truth keeps moving with the held twist (the robot is just silent before/after)
            poses[rid] = integrate_twist(poses[rid], *twist[rid], dt)
    truth_arr = {rid: np.array(v) for rid, v in truth.items() if v}

    def pose_at(rid: int, t: float) -> np.ndarray | None:
        arr = truth_arr.get(rid)
        if arr is None or t < arr[0, 0] - 1e-9 or t > arr[-1, 0] + 1e-9:
            return None
        i = min(int(np.searchsorted(arr[:, 0], t, side="right")) - 1, len(arr) - 1)
        i = max(i, 0)
        # odometry at arr[i] holds until the next sample
        base = arr[i, 1:]
        v, w = _twist_lookup[rid][i]
        return integrate_twist(base, v, w, t - arr[i, 0])

    _twist_lookup = twists
    scans: list[Scan] = []
    lm_pos = {lid: np.array([x, y]) for lid, x, y in landmarks}
    for rid in ids:
        if rid in no_scans:
            continue
        phase = rng.uniform(0.0, scan_period_s)
        t_start = phase
        while t_start + sweep_s <= duration_s:
            t_end = t_start + sweep_s
            dets = []
            if rid in self_only:
                po = pose_at(rid, t_start + 0.5 * sweep_s)
                if po is not None:
                    dets.append(Detection(t_start + 0.5 * sweep_s, 0.05, 0.0, rid))
            else:
                targets = [(o, None) for o in ids if o != rid and o not in blind] + [(lid, p) for lid, p in lm_pos.items()]
                for tid, lp in targets:
                    po = pose_at(rid, t_start)
                    if po is None:
                        continue
                    q = lp if lp is not None else (pose_at(tid, t_start)[:2] if pose_at(tid, t_start) is not None else None)
                    if q is None:
                        continue
                    _, b0 = predict_range_bearing(po, q)
                    frac = (b0 + math.pi) / (2 * math.pi)
                    td = t_start + frac * sweep_s
                    po = pose_at(rid, td)
                    q = lp if lp is not None else (pose_at(tid, td)[:2] if pose_at(tid, td) is not None else None)
                    if po is None or q is None:
                        continue
                    r, b = predict_range_bearing(po, q)
                    if r > max_range_m:
                        continue
                    if sigma_range_m > 0:
                        r = abs(r + rng.normal(0.0, sigma_range_m))
                    if sigma_bearing_rad > 0:
                        b = math.remainder(b + rng.normal(0.0, sigma_bearing_rad), 2 * math.pi)
                    dets.append(Detection(td, r, b, tid))
            if pose_at(rid, t_end) is not None:
                dets.sort(key=lambda d: d.t)
                scans.append(Scan(t_end, rid, tuple(dets), t_start))
            t_start += scan_period_s
    scans.sort(key=lambda s: s.t)
    config = RunConfig(
        robots=tuple(RobotInfo(rid, bin=i) for i, rid in enumerate(ids)),
        landmarks=tuple(Landmark(lid, x, y) for lid, x, y in landmarks),
        source="test-synth",
    )
    gts.sort(key=lambda g: g.t)
    run = RunLog(config=config, odometry=odo, scans=scans, ground_truth=gts)
    return run, truth_arr


def truth_at(truth: dict[int, np.ndarray], rid: int, t: float) -> np.ndarray:
    """True pose (3,) of ``rid`` at the odometry instant nearest ``t``."""
    arr = truth[rid]
    i = int(np.argmin(np.abs(arr[:, 0] - t)))
    assert abs(arr[i, 0] - t) < 1e-6, (rid, t, arr[i, 0])
    return arr[i, 1:]


def aligned_errors(est, truth: dict[int, np.ndarray]):
    """Max aligned position and heading errors over all keyframe times shared by >= 2 robots."""
    from swarm_fg.metrics.alignment import aligned_position_errors

    times = sorted({round(float(t), 9) for tr in est.trajectories.values() for t in tr.t})
    worst_p = worst_h = 0.0
    n = 0
    for t in times:
        rows_e, rows_t = [], []
        for rid, tr in est.trajectories.items():
            i = np.flatnonzero(np.abs(tr.t - t) < 1e-9)
            if len(i) == 0:
                continue
            arr = truth[rid]
            j = np.flatnonzero(np.abs(arr[:, 0] - t) < 1e-6)
            if len(j) == 0:
                continue
            rows_e.append(tr.poses[i[0]])
            rows_t.append(arr[j[0], 1:])
        if len(rows_e) < 2:
            continue
        pos, head = aligned_position_errors(np.array(rows_e), np.array(rows_t))
        worst_p = max(worst_p, float(pos.max()))
        worst_h = max(worst_h, float(head.max()))
        n += 1
    return worst_p, worst_h, n
