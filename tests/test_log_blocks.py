"""Block-encoded high-rate streams in run logs: same events as per-event logs, recoverable when cut."""

from __future__ import annotations

import json

import numpy as np
import pytest

from swarm_fg.core.events import Detection, GroundTruth, Odometry, PoseEstimate, RobotInfo, RunConfig, Scan
from swarm_fg.io.log import LogWriter, read_log, write_log


def _config() -> RunConfig:
    return RunConfig(robots=(RobotInfo(1), RobotInfo(2), RobotInfo(3)), source="test")


def _events(n: int = 3000, seed: int = 4) -> list:
    rng = np.random.default_rng(seed)
    out: list = []
    for i in range(n):
        t = round(0.01 * (i // 3), 2)  # three robots share every time stamp: ties must keep write order
        r = 3 - i % 3  # written 3, 2, 1 at each time
        if i % 2:
            out.append(Odometry.from_wheels(t, r, float(rng.normal()), float(rng.normal()), 0.11))
        else:
            out.append(Odometry(t, r, float(rng.normal()), float(rng.normal())))
        out.append(GroundTruth(t, r, float(rng.normal()), float(rng.normal()), float(rng.uniform(-3, 3))))
        if i % 50 == 0:
            out.append(Scan(t + 0.005, r, (Detection(t, 1.5, 0.25, 1 + (r % 3)),)))
    out.append(PoseEstimate(1.0, 1, 0.5, 0.6, -0.1, "batch", tuple(float(k) for k in range(9))))
    return out


def test_blocks_read_back_exactly_what_per_event_logs_give(tmp_path):
    events = _events()
    n_plain = write_log(tmp_path / "plain.mcap", _config(), events)
    n_block = write_log(tmp_path / "block.mcap", _config(), events, blocks=True)
    plain, block = read_log(tmp_path / "plain.mcap"), read_log(tmp_path / "block.mcap")
    assert n_block < n_plain / 20
    assert block.config == plain.config
    assert block.odometry == plain.odometry  # float-exact, wheel speeds kept or None, tie order kept
    assert block.ground_truth == plain.ground_truth
    assert block.scans == plain.scans and block.estimates == plain.estimates
    assert [e.robot for e in block.odometry[:6]] == [3, 2, 1, 3, 2, 1]
    assert block.odometry == sorted((e for e in events if isinstance(e, Odometry)), key=lambda e: e.t)
    assert block.recovery.complete
    # the estimators' odometry columns come straight from the blocks; the events wait until read
    fresh = read_log(tmp_path / "block.mcap")
    assert "not built yet" in repr(fresh.odometry) and "not built yet" in repr(fresh.ground_truth)
    cols, ref = fresh.odometry_by_robot(), plain.odometry_by_robot()
    assert cols.keys() == ref.keys() == {1, 2, 3}
    for rid in ref:
        for a, b in zip(cols[rid], ref[rid]):
            np.testing.assert_array_equal(a, b)
    assert "not built yet" in repr(fresh.odometry)


def test_block_channels_are_json_schema_documented(tmp_path):
    from mcap.reader import make_reader

    write_log(tmp_path / "b.mcap", _config(), _events(300), blocks=True)
    with open(tmp_path / "b.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_name = {s.name: s for s in summary.schemas.values()}
        topics = {c.topic for c in summary.channels.values()}
        first = next(m for _, c, m in reader.iter_messages() if c.topic == "/odometry_blocks")
    assert {"/odometry_blocks", "/ground_truth_blocks", "/scans"} <= topics
    schema = json.loads(by_name["swarm_fg.OdometryBlock"].data)
    assert by_name["swarm_fg.OdometryBlock"].encoding == "jsonschema"
    assert {"robot", "n", "t", "v_mps", "omega_radps", "seq"} <= set(schema["required"])
    payload = json.loads(first.data)
    t = np.frombuffer(__import__("base64").b64decode(payload["t"]), "<f8")
    assert len(t) == payload["n"] and np.all(np.diff(t) >= 0)


def test_blocks_close_after_their_time_span(tmp_path):
    with LogWriter(tmp_path / "s.mcap", _config(), blocks=True, block_span_s=0.5) as w:
        for k in range(100):  # 1 s of one robot at 100 Hz
            w.write(Odometry(0.01 * k, 1, 0.1, 0.0))
        assert w.messages_written == 1 + 1  # config + the block closed at 0.5 s
    assert w.messages_written == 3 and w.events_written == 100
    assert [e.t for e in read_log(tmp_path / "s.mcap").odometry] == [0.01 * k for k in range(100)]


def test_cut_block_log_recovers_a_prefix(tmp_path):
    events = [Odometry(0.01 * i, 1, 0.03, 0.1) for i in range(6000)]
    with LogWriter(tmp_path / "full.mcap", _config(), chunk_size=4096, blocks=True, block_span_s=0.5) as w:
        w.write_all(events)
    data = (tmp_path / "full.mcap").read_bytes()
    counts = []
    for cut in range(len(data) // 5, len(data), max(1, len(data) // 17)):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        log = read_log(p)
        assert not log.recovery.complete
        assert log.odometry == events[: len(log.odometry)]
        counts.append(len(log.odometry))
    assert counts == sorted(counts) and counts[-1] > 0


def _uniform_events(n: int = 3000, seed: int = 6) -> list:
    """Odometry without wheel speeds (one block shape), truth and scans sharing time stamps."""
    return [Odometry(e.t, e.robot, e.v_mps, e.omega_radps) if isinstance(e, Odometry) else e
            for e in _events(n, seed) if not isinstance(e, PoseEstimate)]


def test_write_run_from_columns_equals_the_event_writer(tmp_path):
    from swarm_fg.io.log import write_run

    events = _uniform_events()
    for span in (1.0, 0.05):
        ref_path, path = tmp_path / f"ref{span}.mcap", tmp_path / f"cols{span}.mcap"
        with LogWriter(ref_path, _config(), blocks=True, block_span_s=span, block_max=7) as w:
            w.write_all(events)
        n_ref = w.messages_written
        src = read_log(ref_path)
        assert src.odometry.columns is not None and src.ground_truth.columns is not None
        carried = []
        n = write_run(path, src, progress=carried.append, block_span_s=span, block_max=7)
        assert "not built yet" in repr(src.odometry) and "not built yet" in repr(src.ground_truth)
        assert n == n_ref and sum(carried) == len(events)  # the same blocks, every event counted
        back, ref = read_log(path), read_log(ref_path)
        assert back.config == ref.config
        assert list(back.all_events()) == list(ref.all_events())
        assert back.odometry == sorted((e for e in events if isinstance(e, Odometry)), key=lambda e: e.t)
        assert [e.robot for e in back.odometry[:6]] == [3, 2, 1, 3, 2, 1]  # ties in write order


def test_write_run_without_columns_writes_the_events(tmp_path):
    from swarm_fg.io.log import write_run

    events = _events()  # odometry with and without wheel speeds: two block shapes, no columns
    write_log(tmp_path / "src.mcap", _config(), events, blocks=True)
    src = read_log(tmp_path / "src.mcap")
    assert src.odometry.columns is None
    n = write_run(tmp_path / "out.mcap", src)
    back = read_log(tmp_path / "out.mcap")
    assert n == write_log(tmp_path / "ref.mcap", _config(), [e for e in events if not isinstance(e, PoseEstimate)],
                          blocks=True)
    assert list(back.all_events()) == list(src.all_events()) and back.estimates == {}


def test_odometry_with_one_wheel_speed_keeps_it_in_a_block_log(tmp_path):
    events = [Odometry(0.1 * i, 1, 0.1, 0.2, 0.3 if i % 2 else None, None) for i in range(6)]
    events.append(Odometry(0.7, 1, 0.1, 0.2, 0.05, 0.15))
    write_log(tmp_path / "b.mcap", RunConfig(robots=(RobotInfo(1),)), events, blocks=True)
    assert list(read_log(tmp_path / "b.mcap").odometry) == events


def test_event_times_must_be_finite_and_huge_ones_round_trip(tmp_path):
    from swarm_fg.core.errors import InputError

    for blocks in (False, True):
        p = tmp_path / f"t{blocks}.mcap"
        events = [Odometry(2e10, 1, 0.1, 0.2), Odometry(3e10, 1, 0.1, 0.2)]
        write_log(p, RunConfig(robots=(RobotInfo(1),)), events, blocks=blocks)
        assert list(read_log(p).odometry) == events
        with pytest.raises(InputError, match="finite"):
            write_log(p, RunConfig(robots=(RobotInfo(1),)), [Odometry(float("nan"), 1, 0.1, 0.2)], blocks=False)
