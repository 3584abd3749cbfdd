"""Protocol v2: COBS, CRC, frames and messages, sequence accounting, clock offsets, commands,
and the simulator -> virtual gateway -> StreamConverter round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_fg.core.errors import ProtocolError
from swarm_fg.core.events import Command, Odometry, RawSerial, RobotInfo, RunConfig, Scan
from swarm_fg.protocol import cobs, v2
from swarm_fg.protocol.commands import CommandEncoder, CommandLink
from swarm_fg.protocol.legacy import Cmd, EepromData
from swarm_fg.protocol.stream import StreamConverter
from swarm_fg.sim.virtual_gateway import encode_run


def test_crc_is_crc32_iso_hdlc():
    assert v2.crc32(b"123456789") == 0xCBF43926


@pytest.mark.parametrize(
    "data, enc",
    [
        (b"", b"\x01"),
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
        (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255))),
        (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
        # exactly 254 non-zero bytes, then a zero: the full block's code 0xFF carries no zero, so an empty block does
        (bytes(range(1, 255)) + b"\x00\x01", b"\xff" + bytes(range(1, 255)) + b"\x01\x02\x01"),
    ],
)
def test_cobs_reference_vectors(data, enc):
    assert cobs.encode(data) == enc
    assert cobs.decode(enc) == data


def test_cobs_round_trips_and_rejects_invalid():
    rng = np.random.default_rng(0)
    for n in range(0, 700, 7):
        d = bytes(rng.choice([0, 0, 1, 255, int(rng.integers(256))]) for _ in range(n))
        e = cobs.encode(d)
        assert 0 not in e and len(e) <= cobs.max_encoded_length(n) and cobs.decode(e) == d
    assert cobs.decode(b"") is None and cobs.decode(b"\x05\x01") is None and cobs.decode(b"\x02\x00") is None


MESSAGES = [
    v2.Heartbeat(0x0200, True, False, 4700),
    v2.Config(EepromData(node_id=9, verbose=True, freq_hz=1600)),
    v2.ScanReport(65535, 4_294_967_000, True, (v2.V2Detection(1000, 612, 9000, 1, 240, 1.25),
                                               v2.V2Detection(1_044_000, 0, 35999, 255, 0, 0.0))),
    v2.ScanReport(1, 0, False, ()),
    v2.OdometryReport(-5, 2**31 - 1, -(2**31), 166_666_667),
    v2.CommandMsg(int(Cmd.DRIVE), b"\x64\x00\x00\x00\x9c\xff\xff\xff"),
    v2.Ack(513, int(Cmd.AUTO), int(v2.AckStatus.UNSUPPORTED)),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_message_round_trip(msg):
    wire = v2.encode_message(msg, 7, 0, 42, 123_456_789)
    assert wire[0] == 0 and wire[-1] == 0 and 0 not in wire[1:-1]
    frames = v2.V2Decoder().feed(wire)
    assert len(frames) == 1
    f = frames[0]
    assert (f.version, f.src, f.dst, f.seq, f.t_us) == (2, 7, 0, 42, 123_456_789)
    assert v2.parse_message(f) == msg


def test_encoder_refuses_what_does_not_fit():
    with pytest.raises(ProtocolError):
        v2.build_frame(0x10, 2, 0, 70000, 0)
    with pytest.raises(ProtocolError):
        v2.build_frame(0x10, 2, 0, 0, 0, bytes(v2.MAX_PAYLOAD + 1))
    with pytest.raises(ProtocolError):
        v2.pack_message(v2.ScanReport(0, 0, True, tuple(v2.V2Detection(0, 1, 0, 0, 0, 0.0) for _ in range(17))))


def test_sequence_gaps_duplicates_and_resets_are_counted():
    d = v2.V2Decoder()
    seqs = [10, 11, 14, 14, 15, 65535, 0, 3, 1]
    frames = d.feed(b"".join(v2.encode_message(v2.Heartbeat(), 3, 0, s, 0) for s in seqs))
    assert [f.duplicate for f in frames] == [False, False, False, True, False, False, False, False, False]
    s = d.stats
    # 11->14: 2 lost; 15->65535: 65519 is a jump forward of < 0x8000? no: 65520 steps forward -> a reset
    assert s["duplicates"] == 1 and s["sequence_resets"] == 2 and s["sequence_gaps"] == 2 + 2
    assert s["frames"] == len(seqs)


def test_version_field_is_checked():
    raw = bytearray(v2.build_frame(1, 3, 0, 0, 0, b"\x00" * 6))
    raw[0] = 3
    body = bytes(raw[:-4])
    raw[-4:] = v2.crc32(body).to_bytes(4, "little")
    d = v2.V2Decoder()
    assert d.feed(b"\x00" + cobs.encode(bytes(raw)) + b"\x00") == []
    assert d.stats["version_errors"] == 1 and d.stats["crc_errors"] == 0


def test_clock_sync_takes_the_minimum_delay_and_unwraps():
    c = v2.ClockSync(window=8)
    boot = 4294.0  # robot booted 4294 s before host time 0: its u32 clock wraps at host 0.967 s
    rng = np.random.default_rng(3)
    for t_host in np.arange(0.0, 3.0, 0.1):
        t_robot_us = int(round((t_host + boot) * 1e6)) & 0xFFFFFFFF
        delay = 0.002 + (0.0 if int(t_host * 10) % 4 == 0 else float(rng.uniform(0, 0.02)))
        c.observe(t_host + delay, t_robot_us)
    assert c.offset_s == pytest.approx(-boot + 0.002, abs=2e-6)
    t_us = int(round((2.5 + boot) * 1e6)) & 0xFFFFFFFF
    assert c.to_host(c.source_seconds(t_us)) == pytest.approx(2.502, abs=2e-6)


def test_command_encoder_and_link_retry_then_fail():
    enc = CommandEncoder("v2")
    data, seq = enc.encode(Command(0.0, 5, "drive", 100, -100), t_host_s=0.0)
    f = v2.V2Decoder().feed(data)[0]
    assert (f.dst, f.seq, v2.parse_message(f)) == (5, 0, v2.CommandMsg(0x16, b"\x64\x00\x00\x00\x9c\xff\xff\xff"))
    link = CommandLink(timeout_s=0.25, max_retries=3)
    link.sent(seq, 5, data, 0.0)
    assert link.poll(0.1) == []
    assert link.poll(0.3) == [data] and link.poll(0.6) == [data] and link.poll(0.9) == [data]
    assert link.poll(1.2) == [] and link.counts["commands_failed"] == 1 and link.pending == 0
    d2, s2 = enc.encode(Command(2.0, 6, "stop"), t_host_s=2.0)
    link.sent(s2, 6, d2, 2.0)
    assert not link.on_ack(5, v2.Ack(s2, 0x15))  # from the wrong robot
    assert link.on_ack(6, v2.Ack(s2, 0x15)) and link.pending == 0
    with pytest.raises(ProtocolError):
        enc.encode(Command(0.0, 5, "drive", 2000, 0))
    with pytest.raises(ProtocolError):
        enc.encode(Command(0.0, 5, "set_consts"))  # needs the EEPROM data
    with pytest.raises(ProtocolError):
        enc.encode(Command(0.0, 5, "fly"))


def test_legacy_stop_is_sent_as_drive_zero():
    data, _ = CommandEncoder("legacy").encode(Command(0.0, 3, "stop"))
    assert data == bytes.fromhex("0b0316") + bytes(8)


def _config() -> RunConfig:
    return RunConfig(robots=tuple(RobotInfo(id=2 + i, beacon_hz=1000 + 200 * i, bin=i) for i in range(3)))


def test_odometry_reports_become_wheel_speeds_at_robot_time():
    cfg = _config()
    det = [Odometry.from_wheels(0.0, 2, 0.04096, 0.02048, 0.11), Odometry.from_wheels(0.05, 2, 0.04096, 0.02048, 0.11),
           Odometry.from_wheels(1.0, 2, -0.01, 0.01, 0.11)]
    raws = encode_run(cfg, det, "v2", latency_s=0.004)
    conv = StreamConverter(cfg, "v2")
    out = [e for r in raws for e in conv.feed_raw(r)]
    odo = [e for e in out if isinstance(e, Odometry)]
    # unchanged speeds within 0.1 s are not re-sent; a fixed link delay is indistinguishable
    # from the clock offset, so robot times map to "robot time + fixed delay"
    assert [o.t for o in odo] == pytest.approx([0.004, 1.004], abs=1e-6)  # the u32 us clock's resolution
    assert odo[0].v_left_mps == pytest.approx(0.04096, abs=1e-9) and odo[0].v_right_mps == pytest.approx(0.02048, abs=1e-9)
    assert odo[1].omega_radps == pytest.approx(0.02 / 0.11, abs=1e-7)
    assert conv.stats["odometry_count_mismatches"] == 0 and conv.stats["crc_errors"] == 0


def test_simulated_run_round_trips_through_v2():
    from swarm_fg.sim import SimSettings, simulate

    res = simulate(SimSettings("circle", 3, 12.0, seed=4, noise=True))
    raws = encode_run(res.config, res.events, "v2", include_tx=True)
    conv = StreamConverter(res.config, "v2")
    out = [e for r in raws for e in conv.feed_raw(r)]
    st = conv.stats
    assert st["crc_errors"] == 0 and st["bytes_skipped"] == 0 and st["sequence_gaps"] == 0
    scans_in = [e for e in res.events if isinstance(e, Scan)]
    scans_out = [e for e in out if isinstance(e, Scan)]
    assert len(scans_in) == len(scans_out)
    for a, b in zip(scans_in, scans_out):
        assert (a.robot, len(a.detections)) == (b.robot, len(b.detections))
        assert b.t == pytest.approx(a.t, abs=2e-6) and b.t_start == pytest.approx(a.t_start, abs=2e-6)
        for x, y in zip(a.detections, b.detections):
            assert y.t == pytest.approx(x.t, abs=3e-6)
            assert y.range_m == pytest.approx(x.range_m, abs=5e-4)
            assert abs(math.remainder(y.bearing_rad - x.bearing_rad, 2 * math.pi)) < 1e-4
            assert (y.target, y.bin) == (x.target, x.bin)
            assert y.magnitude == pytest.approx(x.magnitude, rel=1e-6)
    # the odometry the robots report reproduces the simulator's at every sample
    odo_out: dict[int, list[Odometry]] = {}
    for o in out:
        if isinstance(o, Odometry):
            odo_out.setdefault(o.robot, []).append(o)
    for o in (e for e in res.events if isinstance(e, Odometry)):
        cur = [p for p in odo_out[o.robot] if p.t <= o.t + 1e-6][-1]
        assert cur.v_mps == pytest.approx(o.v_mps, abs=1e-8) and cur.omega_radps == pytest.approx(o.omega_radps, abs=1e-7)
    cmds = [e for e in out if isinstance(e, Command)]
    assert [(c.robot, c.name) for c in cmds] == [(c.robot, c.name) for c in res.events if isinstance(c, Command)]


def test_unknown_robots_are_counted_and_dropped():
    cfg = _config()
    conv = StreamConverter(cfg, "v2")
    ev = conv.feed(v2.encode_message(v2.OdometryReport(0, 0, 0, 0), 77, 0, 0, 0), 1.0)
    assert ev == [] and conv.stats["unknown_robots"] == 1


def test_raw_tx_records_are_applied_as_commands_in_legacy():
    cfg = _config()
    conv = StreamConverter(cfg, "legacy")
    data, _ = CommandEncoder("legacy").encode(Command(3.0, 2, "drive", 100, 100))
    ev = conv.feed_raw(RawSerial(3.0, data, "tx", "legacy"))
    assert isinstance(ev[0], Command) and ev[0].right_speed == 100
    assert isinstance(ev[1], Odometry) and ev[1].v_mps == pytest.approx(103 * 0.0004)


def test_scan_fragments_of_one_sweep_are_joined():
    cfg = _config()
    conv = StreamConverter(cfg, "v2")
    det = [v2.V2Detection(1000 * i, 500 + i, 100 * i, 1, 255, 1.0) for i in range(7)]
    frames = [v2.ScanReport(4, 0, True, tuple(det[0:3]), more=True), v2.ScanReport(4, 0, True, tuple(det[3:6]), more=True),
              v2.ScanReport(4, 0, True, tuple(det[6:]), more=False)]
    out = []
    for i, m in enumerate(frames):
        out += conv.feed(v2.encode_message(m, 2, 0, i, 2_000_000 + i), 2.0 + i * 1e-3)
    scans = [e for e in out if isinstance(e, Scan)]
    assert len(scans) == 1 and [d.range_m for d in scans[0].detections] == pytest.approx([0.5 + i * 1e-3 for i in range(7)])
    # a sweep whose last fragment is lost is dropped when the next sweep starts
    conv.feed(v2.encode_message(v2.ScanReport(5, 0, False, tuple(det[:3]), more=True), 2, 0, 3, 3_000_000), 3.0)
    out = conv.feed(v2.encode_message(v2.ScanReport(6, 0, True, tuple(det[:1])), 2, 0, 5, 4_000_000), 4.0)
    assert len([e for e in out if isinstance(e, Scan)]) == 1
    assert conv.stats["incomplete_scans"] == 1 and conv.stats["sequence_gaps"] == 1


def test_large_scans_are_sent_as_fragments_and_joined():
    from swarm_fg.core.events import Detection

    cfg = RunConfig(robots=tuple(RobotInfo(id=2 + i, beacon_hz=1000 + 200 * i, bin=i) for i in range(3)))
    dets = tuple(Detection(1.0 + 0.01 * i, 0.3 + 0.01 * i, 0.0, 3, 1) for i in range(40))
    scan = Scan(2.0, 2, dets, 0.95)
    raws = encode_run(cfg, [scan], "v2")
    conv = StreamConverter(cfg, "v2")
    out = [e for r in raws for e in conv.feed_raw(r)]
    scans = [e for e in out if isinstance(e, Scan)]
    assert conv.stats["frames"] == 3 * 2 + 3  # heartbeat + config per robot, 3 SCAN fragments
    assert len(scans) == 1 and len(scans[0].detections) == 40
    assert [d.range_m for d in scans[0].detections] == pytest.approx([d.range_m for d in dets], abs=5e-4)


def test_a_detection_time_outside_its_sweep_is_dropped_and_counted():
    # older firmware wrapped the 270-degree row's time in backward sweeps: dt = 2**32 - small
    cfg = _config()
    conv = StreamConverter(cfg, "v2")
    good = v2.V2Detection(500_000, 600, 9000, 1, 255, 1.0)
    wrapped = v2.V2Detection(4_293_922_846, 600, 27000, 1, 255, 1.0)
    out = conv.feed(v2.encode_message(v2.ScanReport(7, 1_000_000, False, (good, wrapped)), 2, 0, 0, 2_100_000), 2.1)
    scans = [e for e in out if isinstance(e, Scan)]
    assert len(scans) == 1 and len(scans[0].detections) == 1
    assert scans[0].detections[0].t <= scans[0].t
    assert conv.stats["detections_bad_time"] == 1 and conv.stats["detections"] == 1
