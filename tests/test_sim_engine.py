"""The simulator: determinism, timing, the sensor model against the paper, exact mode."""

from __future__ import annotations

import bisect
from functools import lru_cache

import numpy as np
import pytest

from swarm_fg.core.convert import (
    bearing_to_firmware_direction,
    m_to_cm,
    magnitude_to_range_m,
    speed_units_to_wheel_mps,
    wrap_angle,
)
from swarm_fg.core.errors import InputError
from swarm_fg.core.events import Command, GroundTruth, Odometry, Scan
from swarm_fg.io.log import read_log, write_log
from swarm_fg.models.behaviour import attraction_repulsion
from swarm_fg.models.diffdrive import integrate_twist
from swarm_fg.models.sensor import predict_range_bearing
from swarm_fg.sim import SCENARIOS, SimSettings, simulate
from swarm_fg.sim.hardware import HALF_SWEEP_S, RADIO_LATENCY_S, SAMPLE_PERIOD_S, SAMPLES_PER_HALF_SWEEP


@lru_cache(maxsize=None)
def run(scenario: str, robots: int, duration: float, seed: int = 0, **kw):
    return simulate(SimSettings(scenario, robots, duration, seed, **kw))


def of_type(result, cls):
    return [e for e in result.events if isinstance(e, cls)]


def test_sweep_constants_match_the_hardware():
    assert SAMPLE_PERIOD_S == pytest.approx(0.011605, abs=1e-6)
    assert HALF_SWEEP_S == pytest.approx(1.0445, abs=1e-4)


def test_same_settings_give_identical_events_and_seed_matters():
    a = simulate(SimSettings("flock", 4, 6.0, seed=7))
    b = simulate(SimSettings("flock", 4, 6.0, seed=7))
    c = simulate(SimSettings("flock", 4, 6.0, seed=8))
    assert a.events == b.events
    assert a.config == b.config
    assert a.events != c.events


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_every_scenario_runs_time_ordered_with_all_streams(scenario):
    n = 2 if scenario == "noise_test" else 4
    r = run(scenario, n, 5.0)
    times = [e.t for e in r.events]
    assert times == sorted(times)
    ids = set(r.config.robot_ids)
    assert len(ids) == n
    for cls in (Odometry, GroundTruth, Scan):
        assert {e.robot for e in of_type(r, cls)} == ids, cls.__name__
    assert of_type(r, Command)
    # 30 Hz odometry and ground truth
    odo = [e.t for e in of_type(r, Odometry) if e.robot == min(ids)]
    assert np.allclose(np.diff(odo), 1 / 30)


def test_log_reads_back_with_detections_inside_their_sweeps(tmp_path):
    r = run("flock", 5, 12.0, 1)
    path = tmp_path / "run.mcap"
    write_log(path, r.config, r.events)
    log = read_log(path)
    assert log.recovery.complete
    assert log.config == r.config
    assert len(log.odometry) == len(of_type(r, Odometry))
    assert len(log.ground_truth) == len(of_type(r, GroundTruth))
    assert log.scans == of_type(r, Scan)
    ids = set(r.config.robot_ids)
    assert {s.robot for s in log.scans} == ids
    assert {o.robot for o in log.odometry} == ids
    assert {g.robot for g in log.ground_truth} == ids
    n_det = 0
    for s in log.scans:
        assert s.t - s.t_start == pytest.approx((SAMPLES_PER_HALF_SWEEP - 1) * SAMPLE_PERIOD_S + RADIO_LATENCY_S)
        for d in s.detections:
            assert s.t_start <= d.t <= s.t
            n_det += 1
    assert n_det > 100
    # detections within one scan have different sample times: the sweep takes a second
    spans = [max(d.t for d in s.detections) - min(d.t for d in s.detections) for s in log.scans if len(s.detections) > 2]
    assert np.median(spans) > 0.2


def test_speed_quantisation_drives_odometry_and_truth():
    r = run("line", 3, 2.0, noise=False)
    # the line drives forward at 75 units: period 1024 // 75 = 13 ticks, ceil(1024 / 13) = 79 toggles
    # per 1024 ticks, 79 effective units = 3.16 cm/s
    v_exec = 79 * 0.0004
    assert speed_units_to_wheel_mps(75) == pytest.approx(v_exec)
    cmds = [c for c in of_type(r, Command) if c.name == "drive"]
    assert cmds and all((c.right_speed, c.left_speed) == (75, 75) for c in cmds)
    odo = of_type(r, Odometry)
    assert all(o.v_left_mps == o.v_right_mps == pytest.approx(v_exec) for o in odo)
    g = {(e.robot, round(e.t, 6)): e for e in of_type(r, GroundTruth)}
    rid = r.config.robot_ids[1]
    start, end = g[(rid, 0.0)], g[(rid, 2.0)]
    assert end.x_m - start.x_m == pytest.approx(2.0 * v_exec, abs=1e-12)  # heading 0 when noise-free
    assert end.y_m == pytest.approx(start.y_m, abs=1e-12)


def _pose_at(gt, odo, robot, t):
    """Exact pose at t from the last ground truth before t and the odometry twist held since."""
    g, o = gt[robot], odo[robot]
    k = bisect.bisect_right([e.t for e in g], t) - 1
    assert o[k].t == g[k].t
    return integrate_twist(np.array([g[k].x_m, g[k].y_m, g[k].theta_rad]), o[k].v_mps, o[k].omega_radps, t - g[k].t)


def test_noise_free_detections_are_exact_at_their_own_times():
    r = run("waypoints", 5, 15.0, 3, noise=False)
    gt, odo = {}, {}
    for e in r.events:
        if isinstance(e, GroundTruth):
            gt.setdefault(e.robot, []).append(e)
        elif isinstance(e, Odometry):
            odo.setdefault(e.robot, []).append(e)
    n = 0
    moved = False
    for s in of_type(r, Scan):
        for d in s.detections:
            assert d.target is not None and d.target != s.robot  # no self-detections, unique bins
            po = _pose_at(gt, odo, s.robot, d.t)
            pt = _pose_at(gt, odo, d.target, d.t)
            rng, brg = predict_range_bearing(po, pt[:2])
            assert d.range_m == pytest.approx(rng, abs=1e-9)
            assert abs(wrap_angle(d.bearing_rad - brg)) < 1e-9
            # the geometry at the arrival time would be different: robots moved during the sweep
            moved |= abs(predict_range_bearing(_pose_at(gt, odo, s.robot, s.t), _pose_at(gt, odo, d.target, s.t)[:2])[1] - brg) > 1e-3
            n += 1
    assert n > 150
    assert moved


def test_noise_free_detection_time_is_the_sample_facing_the_target():
    # noise_test: robot 2 at the origin facing +x, robot 3 straight ahead at 0.61 m: sensor 0 faces
    # forward at servo position 90, sample 45 of either half-sweep
    r = run("noise_test", 2, 6.0, noise=False)
    scans = [s for s in of_type(r, Scan) if s.robot == 2]
    assert scans
    for s in scans:
        (d,) = s.detections
        assert d.t == pytest.approx(s.t_start + 45 * SAMPLE_PERIOD_S, abs=1e-9)
        assert d.range_m == pytest.approx(0.61, abs=1e-12)
        assert d.bearing_rad == pytest.approx(0.0, abs=1e-12)


def _range_errors_noise_test(seeds, duration):
    ranges = []
    for seed in seeds:
        r = run("noise_test", 2, duration, seed)
        ranges += [d.range_m for s in of_type(r, Scan) if s.robot == 2 for d in s.detections if d.target == 3]
    return np.array(ranges)


def test_range_noise_matches_the_paper_with_and_without_standoff_outliers():
    # the paper: 61 cm apart, one robot rotating in place; sigma 18.6 cm over all readings,
    # 7.2 cm without the outliers (readings > 90 cm) caused by the LED-board standoffs
    # seeds 0-7 in pairs give outlier shares 0.042-0.084, sigma without outliers 0.066-0.072 m, with them
    # 0.157-0.193 m, median offsets -0.017..0.017 m (seeds 0, 1: 0.084, 0.072, 0.193, 0.017)
    x = _range_errors_noise_test((0, 1), 150.0)
    good = x[x <= 0.9]
    assert len(x) > 250
    assert 0.03 < 1 - len(good) / len(x) < 0.12
    assert 0.062 < good.std() < 0.080
    assert 0.15 < x.std() < 0.22
    assert abs(np.median(x) - 0.61) < 0.03


def test_outlier_rate_setting_controls_the_blind_spots():
    r0 = run("rotating", 5, 20.0, 2, outlier_rate=0.0)
    r3 = run("rotating", 5, 20.0, 2, outlier_rate=0.3)
    assert r0.stats["outliers"] == 0
    assert 0.25 < r3.stats["outlier_share"] < 0.35  # a set rate is a share of the detections
    # outliers read far too long; the rest are unbiased (seeds 2-4: median ratios 1.75-1.88 and 0.994-1.001)
    t = r3.truth["detections"]
    meas = np.array([d.range_m for s in of_type(r3, Scan) for d in s.detections])
    out = t["outlier"]
    assert np.median(meas[out] / t["range_m"][out]) > 1.6
    assert np.median(meas[~out & ~t["self"] & ~t["saturated"]] / t["range_m"][~out & ~t["self"] & ~t["saturated"]]) == pytest.approx(1.0, abs=0.02)


def test_one_metre_detection_limit():
    r = run("waypoints", 8, 15.0, 4)
    t = r.truth["detections"]
    real = ~t["self"]
    assert np.all(t["range_m"][real] <= 1.0)
    # pairs beyond 1 m exist but are never seen
    gt = [e for e in of_type(r, GroundTruth) if e.t == 0.0]
    xy = np.array([[g.x_m, g.y_m] for g in gt])
    assert np.max(np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))) > 1.0
    short = run("waypoints", 8, 15.0, 4, max_range_m=0.5)
    ts = short.truth["detections"]
    assert np.all(ts["range_m"][~ts["self"]] <= 0.5) and np.any(~ts["self"])


def test_saturation_below_35_cm_reads_too_long():
    r = run("rotating", 4, 10.0, 5, spacing_m=(0.2, 0.26))
    hw = r.truth["hardware"]
    t = r.truth["detections"]
    dets = [(s.robot, d) for s in of_type(r, Scan) for d in s.detections]
    assert len(dets) == len(t)
    sat = t["saturated"] & ~t["self"]
    assert sat.sum() > 20
    for (obs, d), row in zip(dets, t):
        if row["saturated"] and not row["self"]:
            i = obs - 2
            clipped = magnitude_to_range_m(hw.saturation[i], hw.host_range_a[i], hw.range_b[i])
            assert d.range_m == pytest.approx(clipped, rel=0.01)  # clipped at the saturation range
            if row["range_m"] < 0.9 * hw.saturation_range_m[i]:
                assert d.range_m > row["range_m"]  # ... so a close target reads too far
    assert np.all((0.28 < hw.saturation_range_m) & (hw.saturation_range_m < 0.42))


def test_self_detections_are_present_with_own_id():
    r = run("static", 4, 20.0, 6)
    selfs = [(s.robot, d) for s in of_type(r, Scan) for d in s.detections if d.target == s.robot]
    n_scans = len(of_type(r, Scan))
    assert 0.15 * n_scans < len(selfs) < 0.45 * n_scans
    assert len(selfs) == r.stats["self_detections"]
    assert all(d.bin == r.config.robot(rid).bin for rid, d in selfs)


def test_frequency_reuse_hides_identity():
    r = run("static", 5, 8.0, 1, n_bins=4)  # bins 0,1,2,3,0: robots 2 and 6 share bin 0
    assert r.config.robots_on_bin(0) == (2, 6)
    seen = 0
    for s in of_type(r, Scan):
        for d in s.detections:
            if d.bin == 0:
                assert d.target is None
            else:
                assert d.target is not None and r.config.robot(d.target).bin == d.bin
            seen += 1
    assert seen
    assert any(d.target is None for s in of_type(r, Scan) for d in s.detections)


def test_one_shared_bin_merges_peaks_closer_than_20_degrees():
    r = run("static", 8, 8.0, 3, n_bins=1, spacing_m=(0.3, 0.5))
    assert r.stats["merged"] > 0
    for s in of_type(r, Scan):
        assert all(d.target is None and d.bin == 0 for d in s.detections)
        b = [d.bearing_rad for d in s.detections]
        for i in range(len(b)):
            for j in range(i):
                assert abs(wrap_angle(b[i] - b[j])) >= np.radians(20.0) - 1e-9


def test_range_scale_error_reaches_the_host_calibration_only():
    r = run("static", 4, 6.0, 2, noise=False, range_scale_error=0.1)
    hw = r.truth["hardware"]
    assert np.all(np.abs(hw.range_scale - 1) <= 0.1) and np.any(np.abs(hw.range_scale - 1) > 0.01)
    t = r.truth["detections"]
    obs = [s.robot for s in of_type(r, Scan) for _ in s.detections]
    meas = np.array([d.range_m for s in of_type(r, Scan) for d in s.detections])
    assert np.allclose(meas / t["range_m"], hw.range_scale[np.array(obs) - 2])
    # the registry carries what the host believes
    assert [ri.range_a for ri in r.config.robots] == pytest.approx(list(hw.host_range_a))


def test_range_scale_bias_makes_every_robot_read_too_far():
    r = run("line", 4, 4.0, 1, noise=False, range_scale_bias=0.05)
    meas = np.array([d.range_m for s in of_type(r, Scan) for d in s.detections])
    assert len(meas) > 10
    assert np.allclose(meas / r.truth["detections"]["range_m"], 1.05)


def test_flock_robots_act_on_their_own_scans_like_the_firmware():
    r = run("flock", 4, 20.0, 3)
    cfg = r.config
    auto = {c.robot for c in of_type(r, Command) if c.name == "auto"}
    assert auto == set(cfg.robot_ids[1:])  # the first robot leads
    odo = {}
    for o in of_type(r, Odometry):
        odo.setdefault(o.robot, []).append(o)
    consts = SimSettings("flock", 4, 1.0).behaviour
    checked = 0
    for s in of_type(r, Scan):
        if s.robot not in auto or s.t > 19.0:
            continue
        targets = [(m_to_cm(d.range_m), bearing_to_firmware_direction(d.bearing_rad)) for d in s.detections]
        right, left = attraction_repulsion(targets, consts)
        nxt = next(o for o in odo[s.robot] if o.t >= s.t - 1e-9)
        assert nxt.t - s.t < 1 / 30 + 1e-9
        assert nxt.v_left_mps == pytest.approx(speed_units_to_wheel_mps(left))
        assert nxt.v_right_mps == pytest.approx(speed_units_to_wheel_mps(right))
        checked += 1
    assert checked > 30
    moving = [o for o in of_type(r, Odometry) if o.robot in auto and (o.v_mps != 0 or o.omega_radps != 0)]
    assert moving


def test_max_targets_truncates_like_the_firmware():
    r = run("static", 14, 4.0, 2, spacing_m=(0.3, 0.4), max_targets=4)
    assert all(len(s.detections) <= 4 for s in of_type(r, Scan))
    assert r.stats["truncated"] > 0


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(scenario="nope"), "valid scenarios: static"),
        (dict(robots=0), "robots must be"),
        (dict(duration_s=0.0), r"duration \(s\) must be positive"),
        (dict(outlier_rate=1.5), "outlier rate"),
        (dict(n_bins=0), "bins"),
        (dict(scenario="noise_test", robots=3), "exactly 2 robots"),
    ],
)
def test_bad_settings_give_one_line_errors(kw, message):
    base = dict(scenario="static", robots=3, duration_s=1.0)
    base.update(kw)
    with pytest.raises(InputError, match=message):
        simulate(SimSettings(**base))


def test_each_bearing_is_where_a_sensor_faced_at_the_detection_time():
    # quantised bearings: the sample's 2-degree servo direction (sensor 0 at pos-90, sensor 1 at pos+90)
    from swarm_fg.sim.hardware import sensor_directions_deg

    r = run("rotating", 4, 10.0, 9)
    phase = r.truth["hardware"].sweep_phase_s
    n = 0
    for s in of_type(r, Scan):
        for d in s.detections:
            k = (d.t - phase[s.robot - 2]) / SAMPLE_PERIOD_S
            assert k == pytest.approx(round(k), abs=1e-6)
            s0, s1 = sensor_directions_deg(np.array([round(k)]))
            assert bearing_to_firmware_direction(d.bearing_rad) in (int(s0[0]) % 360, int(s1[0]) % 360)
            n += 1
    assert n > 50


def test_servo_lag_error_biases_bearings_with_the_sweep_direction():
    r = run("static", 4, 40.0, 2, servo_lag_error_deg=4.0)
    hw, t = r.truth["hardware"], r.truth["detections"]
    assert np.all(np.abs(hw.servo_lag_deg) <= 4.0) and np.any(np.abs(hw.servo_lag_deg) > 1.0)
    err: dict[tuple[int, bool], list[float]] = {}
    k = 0
    for s in of_type(r, Scan):
        i = s.robot - 2
        forward = (round((s.t_start - hw.sweep_phase_s[i]) / SAMPLE_PERIOD_S) // SAMPLES_PER_HALF_SWEEP) % 2 == 0
        for d in s.detections:
            if not t[k]["self"]:
                err.setdefault((i, forward), []).append(np.degrees(wrap_angle(d.bearing_rad - t[k]["bearing_rad"])))
            k += 1
    for (i, forward), e in err.items():
        # CCW bearings read +lag on forward half-sweeps and -lag on backward ones (+ jitter, 2-degree steps)
        assert np.mean(e) == pytest.approx(hw.servo_lag_deg[i] * (1 if forward else -1), abs=0.5)
    assert len(err) == 8


def test_virtual_gateway_v2_sweep_direction_flags_follow_each_robots_sweep():
    # robots boot at random sweep phases: about half report a backward half-sweep first
    from swarm_fg.protocol import v2
    from swarm_fg.sim import SimSettings, simulate, virtual_gateway
    from swarm_fg.sim.hardware import SAMPLE_PERIOD_S, SAMPLES_PER_HALF_SWEEP

    r = simulate(SimSettings("static", 5, 12.0, seed=4))
    phase = r.truth["hardware"].sweep_phase_s
    dec, flags = v2.V2Decoder(), {}
    for raw in virtual_gateway.encode_run(r.config, r.events, "v2"):
        for f in dec.feed(raw.data):
            m = v2.parse_message(f)
            if isinstance(m, v2.ScanReport) and not m.more:
                flags.setdefault(f.src, []).append(m.forward)
    truth = {}
    for e in r.events:
        if isinstance(e, Scan):
            k0 = round((e.t_start - phase[r.config.robot_ids.index(e.robot)]) / SAMPLE_PERIOD_S)
            truth.setdefault(e.robot, []).append((k0 // SAMPLES_PER_HALF_SWEEP) % 2 == 0)
    assert flags == truth
    assert {v[0] for v in truth.values()} == {True, False}  # both first directions occur
