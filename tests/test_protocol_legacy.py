"""Legacy gateway protocol: byte-exact worked examples (hardware reference §1.14), decoding,
resync, the gateway's command splitter, sweep timing and odometry derived from commands."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from swarm_fg.core.convert import speed_units_to_wheel_mps
from swarm_fg.core.errors import ProtocolError
from swarm_fg.core.events import Command, Odometry, RobotInfo, RunConfig, Scan
from swarm_fg.models.behaviour import attraction_repulsion
from swarm_fg.protocol import legacy
from swarm_fg.protocol.legacy import Cmd, EepromData, LegacyTarget
from swarm_fg.protocol.stream import StreamConverter
from swarm_fg.protocol.servo_sweep import HALF_SWEEP_S, SAMPLE_PERIOD_S, SweepTracker, sample_index, sample_time


def _config(n: int = 3) -> RunConfig:
    return RunConfig(robots=tuple(RobotInfo(id=2 + i, beacon_hz=1000 + 200 * i, bin=i) for i in range(n)))


# ---------------------------------------------------------------- worked examples (§1.14 table)
def test_worked_examples_host_to_gateway():
    assert legacy.encode_dump() == bytes.fromhex("030010")
    assert legacy.encode_auto(5) == bytes.fromhex("030518")
    drive = legacy.encode_drive(5, 100, -50)
    assert drive == bytes.fromhex("0b0516") + struct.pack("<ii", 100, -50)
    assert drive[0] == 0x0B == len(drive)
    sc = legacy.encode_set_consts(4, EepromData(node_id=4))
    assert sc[:3] == bytes.fromhex("270413") and len(sc) == 0x27 == 39


def test_worked_examples_gateway_to_host():
    dump = legacy.encode_reply(6, Cmd.DUMP, EepromData(node_id=6).pack())
    assert dump[:4] == bytes.fromhex("28060210") and len(dump) == 0x28 == 40
    p0, p1 = legacy.encode_target_list(6, [LegacyTarget(50.0, 90, 1)])
    assert p0[:6] == bytes.fromhex("410601100001") and len(p0) == 0x41 == 65
    assert p1[:6] == bytes.fromhex("1b0601100101") and len(p1) == 0x1B == 27
    assert p0[6:14] == struct.pack("<fhh", 50.0, 90, 1)


def test_eeprom_layout_is_the_36_byte_teensy_struct():
    e = EepromData(node_id=7, verbose=True, target_separation_cm=30, attraction=1.5, repulsion=2.5,
                   sensor_calib1=3160.9, sensor_calib2=-0.5175, angular_velocity_const=50,
                   linear_velocity_const=10, freq_hz=1400)
    b = e.pack()
    assert len(b) == 36
    assert b[0] == 7 and b[1] == 1 and b[2:4] == b"\x00\x00"  # u8, bool, 2 padding bytes
    assert struct.unpack_from("<I", b, 4)[0] == 30
    assert struct.unpack_from("<ffff", b, 8) == pytest.approx((1.5, 2.5, 3160.9, -0.5175), rel=1e-6)
    assert struct.unpack_from("<III", b, 24) == (50, 10, 1400)
    # the original Python controller's native-aligned "B?IffffIII" reads the same bytes
    assert struct.unpack("B?IffffIII", b)[0:3] == (7, True, 30)
    assert EepromData.unpack(b) == EepromData(*struct.unpack("<B?xxIffffIII", b))


def test_unimplemented_commands_are_encoded_with_their_codes():
    assert legacy.encode_stop(3) == bytes.fromhex("030315")
    assert legacy.encode_set_id(3, 9) == bytes.fromhex("04031109")
    assert legacy.encode_verbose(3, True) == bytes.fromhex("04031201")
    assert legacy.encode_set_channel(3, 2) == bytes.fromhex("04031702")
    assert legacy.encode_set_const(3, 32, struct.pack("<I", 1200)) == bytes.fromhex("08031420") + struct.pack("<I", 1200)


@pytest.mark.parametrize("bad", [1025, -1025, 5000, 2**31])
def test_speeds_the_firmware_would_not_execute_are_refused(bad):
    with pytest.raises(ProtocolError, match="1024"):
        legacy.encode_drive(3, bad, 0)
    assert legacy.encode_drive(3, 1024, -1024)  # the limits themselves are fine


def test_gateway_address_and_out_of_range_ids_are_refused():
    with pytest.raises(ProtocolError):
        legacy.encode_drive(1, 0, 0)
    with pytest.raises(ProtocolError):
        legacy.encode_auto(256)


# ---------------------------------------------------------------- decoder
def _stream(rng: np.random.Generator, n_lists: int = 20) -> tuple[bytes, list]:
    out = bytearray()
    expected = []
    for i in range(n_lists):
        sender = int(rng.integers(2, 6))
        if i % 5 == 0:
            out += legacy.encode_reply(sender, Cmd.DUMP, EepromData(node_id=sender).pack())
            expected.append(("dump", sender))
        tg = [LegacyTarget(float(np.float32(rng.uniform(10, 90))), int(rng.integers(0, 180)) * 2, int(rng.integers(0, 5)))
              for _ in range(int(rng.integers(0, 11)))]
        for f in legacy.encode_target_list(sender, tg):
            out += f
        expected.append(("list", sender, tuple(tg)))
    return bytes(out), expected


def _summary(frames) -> list:
    s = []
    for f in frames:
        if isinstance(f, legacy.ReplyFrame):
            s.append(("dump", f.sender))
        elif isinstance(f, legacy.TargetList):
            s.append(("list", f.sender, f.occupied))
    return s


def test_decoder_recovers_every_frame_and_any_split_gives_the_same():
    rng = np.random.default_rng(1)
    data, expected = _stream(rng)
    d = legacy.LegacyDecoder()
    assert _summary(d.feed(data)) == expected
    assert d.stats["bytes_skipped"] == 0 and d.stats["frames"] == d.stats["target_lists"] * 2 + 4
    for _ in range(30):
        cuts = sorted(rng.integers(0, len(data), size=int(rng.integers(1, 40))))
        d2 = legacy.LegacyDecoder()
        got = []
        prev = 0
        for c in list(cuts) + [len(data)]:
            got += d2.feed(data[prev:c])
            prev = c
        assert _summary(got) == expected
    d3 = legacy.LegacyDecoder()
    got = []
    for i in range(len(data)):
        got += d3.feed(data[i : i + 1])
    assert _summary(got) == expected


def test_decoder_skips_garbage_and_counts_it():
    p0, p1 = legacy.encode_target_list(3, [LegacyTarget(40.0, 10, 2)])
    garbage = bytes([0xFF, 0x00, 0x99, 0x02])  # L=0xFF too long, L=0 too short, L=0x99 too long, L=2 too short
    d = legacy.LegacyDecoder()
    frames = d.feed(garbage + p0 + p1)
    assert _summary(frames) == [("list", 3, (LegacyTarget(40.0, 10, 2),))]
    assert d.stats["bytes_skipped"] == 4 and d.stats["resyncs"] == 1


def test_interleaved_packets_of_two_robots_are_paired_by_sender():
    a0, a1 = legacy.encode_target_list(2, [LegacyTarget(30.0, 0, 1)])
    b0, b1 = legacy.encode_target_list(3, [LegacyTarget(60.0, 180, 0)])
    frames = legacy.LegacyDecoder().feed(a0 + b0 + a1 + b1)
    assert _summary(frames) == [("list", 2, (LegacyTarget(30.0, 0, 1),)), ("list", 3, (LegacyTarget(60.0, 180, 0),))]


def test_lost_packet_counts_an_incomplete_update():
    a0, a1 = legacy.encode_target_list(2, [LegacyTarget(30.0, 0, 1)])
    d = legacy.LegacyDecoder()
    assert _summary(d.feed(a1 + a0 + a0 + a1)) == [("list", 2, (LegacyTarget(30.0, 0, 1),))]
    assert d.stats["sequence_gaps"] == 2  # a packet 1 alone, then a packet 0 replaced


def test_gateway_command_splitter_matches_controller_ino():
    d = legacy.LegacyCommandDecoder()
    data = legacy.encode_dump() + legacy.encode_drive(4, 100, 100) + legacy.encode_set_consts(5, EepromData(node_id=5))
    frames = d.feed(data)
    assert [(f.target, f.cmd, len(f.args)) for f in frames] == [(0, 0x10, 0), (4, 0x16, 8), (5, 0x13, 36)]
    # a frame announcing more than 63 bytes is flushed at 63, like the gateway's buffer
    frames = legacy.LegacyCommandDecoder().feed(bytes([200, 4, 0x16]) + bytes(60))
    assert len(frames) == 1 and len(frames[0].raw) == 63


# ---------------------------------------------------------------- sweep timing
def test_sweep_sample_indices():
    # forward: pos = 2k; direction 0 is sensor 0 at pos 90 (k=45); 270 is pos 0 (k=0); 268 is sensor 1 at pos 178
    assert sample_index(0, True) == 45 and sample_index(180, True) == 45
    assert sample_index(270, True) == 0 and sample_index(268, True) == 89 and sample_index(90, True) == 0
    # backward: pos = 180 - 2k; direction 90 (row 90) is sensor 0 at pos 180 (k=0), direction 88 at pos 178 (k=1)
    assert sample_index(0, False) == 45 and sample_index(90, False) == 0 and sample_index(88, False) == 1
    assert sample_index(272, False) == 89 and sample_index(270, False) == -90  # stale row 0
    assert sample_time(270, True, 10.0) == pytest.approx(10.0 - 89 * SAMPLE_PERIOD_S)
    assert HALF_SWEEP_S == pytest.approx(1.0445, abs=1e-4)


def test_sweep_direction_toggles_per_elapsed_half_sweep():
    tr = SweepTracker(first_forward=True)
    assert tr.next(2, 1.0) is True
    assert tr.next(2, 1.0 + HALF_SWEEP_S) is False
    assert tr.next(2, 1.0 + 3 * HALF_SWEEP_S) is False  # one list lost: two half-sweeps elapsed
    assert tr.next(2, 1.0 + 4 * HALF_SWEEP_S) is True


# ---------------------------------------------------------------- conversion
def test_target_list_becomes_a_scan_in_si_units():
    cfg = _config()
    conv = StreamConverter(cfg, "legacy", legacy_latency_s=0.0)
    frames = legacy.encode_target_list(2, [LegacyTarget(50.0, 90, 1), LegacyTarget(80.0, 270, 2), LegacyTarget(0.0, 12, 4)])
    ev = conv.feed(b"".join(frames), t_host=20.0)
    # a robot the host has not commanded yet is stopped (the firmware boots so)
    assert isinstance(ev[0], Odometry) and ev[0].v_mps == 0.0 and ev[0].omega_radps == 0.0
    assert len(ev) == 2 and isinstance(ev[1], Scan)
    s = ev[1]
    assert s.robot == 2 and s.t == pytest.approx(20.0, abs=1e-8)
    by_target = {d.target: d for d in s.detections}
    assert set(by_target) == {3, 4}  # the empty slot is skipped
    assert by_target[3].range_m == pytest.approx(0.5) and by_target[3].bearing_rad == pytest.approx(-math.pi / 2)
    assert by_target[4].range_m == pytest.approx(0.8) and by_target[4].bearing_rad == pytest.approx(math.pi / 2)
    # first half-sweep assumed forward: 90 deg is k=0, 270 deg is k=0 too (rows 90 and 0)
    assert by_target[3].t == pytest.approx(20.0 - 89 * SAMPLE_PERIOD_S)


def test_drive_commands_give_executed_wheel_speeds():
    cfg = _config()
    conv = StreamConverter(cfg, "legacy")
    ev = conv.on_command(Command(1.0, 3, "drive", 110, 100))
    assert len(ev) == 1 and isinstance(ev[0], Odometry)
    o = ev[0]
    assert o.v_right_mps == pytest.approx(114 * 0.0004)  # period 9: ceil(1024 / 9) = 114 toggles per 1024 ticks
    assert o.v_left_mps == pytest.approx(103 * 0.0004)  # period 10: 103
    assert o.omega_radps == pytest.approx((o.v_right_mps - o.v_left_mps) / 0.11)
    ev = conv.on_command(Command(2.0, 0, "drive", 0, 0))  # broadcast reaches every robot
    assert sorted(e.robot for e in ev) == [2, 3, 4] and all(e.v_mps == 0 for e in ev)


def test_auto_robot_odometry_emulates_its_behaviour_with_dumped_constants():
    cfg = _config()
    conv = StreamConverter(cfg, "legacy")
    consts = EepromData(node_id=2, target_separation_cm=50, attraction=1.0, repulsion=2.0,
                        angular_velocity_const=50, linear_velocity_const=4)
    conv.feed(legacy.encode_reply(2, Cmd.DUMP, consts.pack()), 0.0)
    assert conv.on_command(Command(0.5, 2, "auto"))[0].v_mps == 0.0
    targets = [LegacyTarget(60.0, 20, 1), LegacyTarget(30.0, 300, 2)]
    ev = conv.feed(b"".join(legacy.encode_target_list(2, targets)), 1.5)
    odo = [e for e in ev if isinstance(e, Odometry)]
    assert len(odo) == 1
    from swarm_fg.protocol.stream import behaviour_constants

    right, left = attraction_repulsion([(60.0, 20), (30.0, 300)], behaviour_constants(consts))
    assert (right, left) != (0, 0)
    assert odo[0].v_right_mps == pytest.approx(speed_units_to_wheel_mps(right))
    assert odo[0].v_left_mps == pytest.approx(speed_units_to_wheel_mps(left))


def test_identity_calibration_means_raw_magnitudes_converted_with_the_registry():
    cfg = RunConfig(robots=(RobotInfo(2, 1000, 0, range_a=0.3, range_b=-2.0), RobotInfo(3, 1200, 1)))
    conv = StreamConverter(cfg, "legacy")
    conv.feed(legacy.encode_reply(2, Cmd.DUMP, EepromData(node_id=2).pack()), 0.0)  # calib 1.0/1.0
    ev = conv.feed(b"".join(legacy.encode_target_list(2, [LegacyTarget(1.2, 0, 1)])), 1.0)
    d = [e for e in ev if isinstance(e, Scan)][0].detections[0]
    assert d.range_m == pytest.approx(0.5)  # 1.2 = 0.3 * 0.5**-2
    assert d.magnitude == pytest.approx(1.2)


def test_legacy_stream_reproduces_the_simulators_odometry_in_auto_and_manual():
    """A flock run (leader driven by DRIVE commands, followers in AUTO) sent through the legacy
    protocol: the odometry the host derives equals the simulator's at every 30 Hz sample."""
    import bisect

    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.sim.virtual_gateway import encode_run

    res = simulate(SimSettings("flock", 4, 25.0, seed=3))
    conv = StreamConverter(res.config, "legacy")
    out = [e for r in encode_run(res.config, res.events, "legacy", include_tx=True) for e in conv.feed_raw(r)]
    assert conv.stats["auto_without_consts"] == 0
    mine: dict[int, list[Odometry]] = {}
    for o in out:
        if isinstance(o, Odometry):
            mine.setdefault(o.robot, []).append(o)
    n = 0
    for o in (e for e in res.events if isinstance(e, Odometry)):
        ts = [m.t for m in mine[o.robot]]
        m = mine[o.robot][bisect.bisect_right(ts, o.t + 1e-6) - 1]
        assert m.v_mps == pytest.approx(o.v_mps, abs=1e-12) and m.omega_radps == pytest.approx(o.omega_radps, abs=1e-12)
        n += 1
    assert n == 4 * 25 * 30
    assert any(m.v_mps != 0 for r in (3, 4, 5) for m in mine[r])  # the followers did move


def test_a_manual_robot_keeps_its_drive_command_fresh_with_each_sweep():
    """One DRIVE, then target lists for 8 s: each sweep restates the held twist, so the live
    tracker still uses the robot's detections after max_extrapolation_s (1.5 s)."""
    from swarm_fg.solvers.tracker import LiveTracker

    cfg = _config()
    conv = StreamConverter(cfg, "legacy", legacy_latency_s=0.0)
    events = list(conv.on_command(Command(0.5, 2, "drive", 60, 60)))
    events += conv.on_command(Command(0.5, 3, "drive", 0, 0))
    events += conv.on_command(Command(0.5, 4, "drive", 0, 0))
    for k in range(1, 9):
        for sender, tg in ((2, [LegacyTarget(60.0, 0, 1)]), (3, [LegacyTarget(60.0, 180, 0)])):
            events += conv.feed(b"".join(legacy.encode_target_list(sender, tg)), float(k) + 0.01 * sender)
    odo2 = [e for e in events if isinstance(e, Odometry) and e.robot == 2]
    assert len(odo2) == 9 and len({(e.v_mps, e.omega_radps) for e in odo2}) == 1 and odo2[0].v_mps > 0
    tracker = LiveTracker(cfg)
    for e in events:
        tracker.feed(e)
    tracker.close()
    counts = tracker.smoother.builder.counts
    assert counts["dropped_after_odometry"] == 0 and counts["used_robot"] > 10


def test_alternating_half_sweeps_time_each_detection_at_its_sample():
    """A simulated 5-robot flock through the legacy protocol: with each robot's first half-sweep
    direction given (robots 3, 5 and 6 start backward), every later one alternates, and every
    decoded detection time equals the simulator's sample time to within half a sample period (the
    list's 2-degree direction row names one sample; a wrong sweep direction is off by up to 89
    samples, a wrong latency by 2). Direction 270 on a backward half-sweep is left out: the original
    firmware reads it from row 0, which that half-sweep does not refresh, while the simulator samples
    it fresh (as the v2 firmware does)."""
    from swarm_fg.core.convert import bearing_to_firmware_direction, wrap_angle
    from swarm_fg.protocol.servo_sweep import SAMPLES_PER_HALF_SWEEP
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.sim.virtual_gateway import encode_run

    res = simulate(SimSettings("flock", 5, 20.0, seed=1))
    phase = res.config.params["sweep_phase_s"]
    sim_scans = [e for e in res.events if isinstance(e, Scan)]

    def forward(s: Scan) -> bool:
        return (round((s.t_start - phase[str(s.robot)]) / SAMPLE_PERIOD_S) // SAMPLES_PER_HALF_SWEEP) % 2 == 0

    first = {}
    for s in sim_scans:
        first.setdefault(s.robot, forward(s))
    assert sorted(r for r, f in first.items() if not f) == [3, 5, 6]
    raws = encode_run(res.config, res.events, "legacy")
    decoded = {}
    for first_forward in (True, False):
        conv = StreamConverter(res.config, "legacy", legacy_first_sweep_forward=first_forward)
        decoded[first_forward] = [e for r in raws for e in conv.feed_raw(r) if isinstance(e, Scan)]
    errors, off_centre, directions = [], [], set()
    for robot, f in first.items():
        mine = [s for s in decoded[f] if s.robot == robot]
        theirs = [s for s in sim_scans if s.robot == robot]
        assert len(mine) == len(theirs)
        directions |= {forward(s) for s in theirs}
        for a, b in zip(theirs, mine):
            assert len(b.detections) == len(a.detections)
            for d in a.detections:
                fw = bearing_to_firmware_direction(d.bearing_rad)
                if fw == 270 and not forward(a):
                    continue
                gap, got = min((abs(wrap_angle(x.bearing_rad - d.bearing_rad)), x) for x in b.detections if x.bin == d.bin)
                assert gap < math.radians(0.6)
                errors.append(abs(got.t - d.t))
                off_centre.append(abs(sample_index(fw, True) - 44.5))  # samples from the sweep's middle
    errors = np.array(errors)
    assert directions == {True, False} and len(errors) > 250
    assert np.mean(np.array(off_centre) > 20) > 0.3  # most detections are far from where either direction agrees
    assert errors.max() < SAMPLE_PERIOD_S / 2  # measured: 1.4e-9 s (float rounding)
