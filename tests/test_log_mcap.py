"""MCAP run logs: round trip, killed writers, foreign files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from swarm_fg.core.errors import InputError, LogFormatError
from swarm_fg.core.events import (
    Command,
    Detection,
    GroundTruth,
    Landmark,
    Odometry,
    PoseEstimate,
    RawSerial,
    RobotInfo,
    RunConfig,
    Scan,
)
from swarm_fg.io.log import LogWriter, read_log, write_log


def _config() -> RunConfig:
    return RunConfig(
        robots=(RobotInfo(1, 1000.0, 0, 3.1, -1.9), RobotInfo(2, 1200.0, 1, 2.9, -2.0)),
        landmarks=(Landmark(10, 1.0, 2.0, 0.001),),
        source="test",
        scenario="unit",
        seed=3,
        duration_s=2.0,
        params={"k": [1, 2]},
    )


def test_round_trip_keeps_every_stream(tmp_path):
    cfg = _config()
    events = [
        Odometry.from_wheels(0.0, 1, 0.03, 0.04, 0.11),
        Odometry(0.0, 2, 0.0, 0.35),
        Scan(1.04, 1, (Detection(0.5, 0.42, -0.3, 2, 1, 0.8, None), Detection(0.7, 0.1, 0.0, 1, 0)), 0.0),
        GroundTruth(0.5, 2, 0.1, 0.2, 3.0),
        Command(0.0, 1, "drive", 100, 120),
        RawSerial(0.01, bytes(range(256)), "rx", "v2"),
        PoseEstimate(1.0, 1, 0.5, 0.6, -0.1, "batch", tuple(float(i) for i in range(9))),
    ]
    n = write_log(tmp_path / "run.mcap", cfg, events)
    assert n == len(events) + 1  # + the config message
    log = read_log(tmp_path / "run.mcap")
    assert log.config == cfg
    assert log.recovery.complete
    assert log.odometry == sorted(events[:2], key=lambda e: e.t)
    assert log.scans == [events[2]]
    assert log.ground_truth == [events[3]]
    assert log.commands == [events[4]]
    assert log.raw_serial == [events[5]]
    assert log.estimates == {"batch": [events[6]]}
    assert [type(e).__name__ for e in log.sensor_events()] == ["Odometry", "Odometry", "Scan"]


def test_mcap_reader_opens_our_files_with_json_schemas(tmp_path):
    from mcap.reader import make_reader

    write_log(tmp_path / "run.mcap", _config(), [Odometry(0.0, 1, 0.1, 0.0)])
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        encodings = {s.name: s.encoding for s in summary.schemas.values()}
        assert encodings["swarm_fg.Odometry"] == "jsonschema"
        json.loads(summary.schemas[next(iter(summary.schemas))].data)  # schemas are JSON
        topics = [c.topic for _, c, _ in reader.iter_messages()]
    assert topics == ["/config", "/odometry"]


_KILLED_WRITER = textwrap.dedent(
    """
    import sys, time
    from swarm_fg.core.events import Odometry, RobotInfo, RunConfig
    from swarm_fg.io.log import LogWriter
    w = LogWriter(sys.argv[1], RunConfig(robots=(RobotInfo(1),)), chunk_size=4096)
    i = 0
    while True:
        w.write(Odometry(i * 0.01, 1, 0.03, 0.1))
        i += 1
        if i % 500 == 0:
            print(i, flush=True)
            time.sleep(0.01)
    """
)


def _kill_writer_after(script: str, path, n: int) -> int:
    """Run a writer ``script`` (it prints how many events it has written) on ``path`` and SIGKILL
    it once it has written ``n``; returns the last count it printed."""
    proc = subprocess.Popen([sys.executable, "-c", script, str(path)], stdout=subprocess.PIPE, text=True)
    written = 0
    deadline = time.time() + 60
    while written < n and time.time() < deadline:
        written = int(proc.stdout.readline())
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return written


def test_log_of_a_killed_writer_is_recovered(tmp_path):
    written = _kill_writer_after(_KILLED_WRITER, tmp_path / "killed.mcap", 5000)
    assert written >= 5000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["killed.mcap.partial"]  # a writer renames on close only
    path = tmp_path / "killed.mcap.partial"
    log = read_log(path)
    rec = log.recovery
    assert not rec.complete
    assert "truncated" in rec.describe()
    assert 0 < rec.bytes_read <= rec.bytes_total == path.stat().st_size
    # everything up to the last complete chunk survives: a 4 KiB chunk holds ~100 messages
    assert written - 400 <= len(log.odometry) <= written + 500
    ts = [e.t for e in log.odometry]
    assert ts == sorted(ts) and ts[0] == 0.0
    assert all(abs(t - 0.01 * k) < 1e-9 for k, t in enumerate(ts))  # no gap: a prefix


_SLOW_WRITER = textwrap.dedent(
    """
    import sys, time
    from swarm_fg.core.events import PoseEstimate, RobotInfo, RunConfig
    from swarm_fg.io.log import LogWriter
    w = LogWriter(sys.argv[1], RunConfig(robots=(RobotInfo(1),)), flush_interval_s=0.2)
    for i in range(10**6):
        w.write(PoseEstimate(float(i), 1, 0.1 * i, 0.0, 0.0, "isam2"))
        print(i + 1, flush=True)
        time.sleep(0.05)
    """
)


def test_a_slow_stream_killed_before_its_first_chunk_fills_is_recovered(tmp_path):
    # a live estimates log: a few small messages a second never fill a 64 KiB chunk
    written = _kill_writer_after(_SLOW_WRITER, tmp_path / "estimates.mcap", 20)
    log = read_log(tmp_path / "estimates.mcap.partial")
    assert not log.recovery.complete and log.config.robot_ids == (1,)
    got = log.estimates["isam2"]
    assert written - 10 <= len(got) <= written and [e.t for e in got] == [float(i) for i in range(len(got))]


def test_truncation_at_every_cut_never_raises_unexpectedly(tmp_path):
    write_log(tmp_path / "full.mcap", _config(), [Odometry(0.01 * i, 1, 0.03, 0.1) for i in range(3000)])
    data = (tmp_path / "full.mcap").read_bytes()
    counts = []
    for cut in range(len(data) // 7, len(data), max(1, len(data) // 23)):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        try:
            log = read_log(p)
        except LogFormatError:
            continue  # cut inside the header: the config is gone, a one-line error
        counts.append(len(log.odometry))
        assert not log.recovery.complete
    assert counts == sorted(counts) and counts[-1] > 0


def _chunk_offsets(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of every Chunk record of an MCAP file."""
    import io
    import struct

    from mcap.opcode import Opcode

    out, pos = [], 8
    while pos + 9 <= len(data):
        op, (length,) = data[pos], struct.unpack_from("<Q", data, pos + 1)
        if op == Opcode.CHUNK:
            out.append((pos, pos + 9 + length))
        if op == Opcode.FOOTER:
            break
        pos += 9 + length
    return out


@pytest.mark.parametrize("where", ["compressed data", "compression name"])
def test_a_damaged_chunk_is_skipped_and_the_later_chunks_are_read(tmp_path, where):
    events = [Odometry(0.01 * i, 1, 0.001 * i, -0.002 * i) for i in range(20000)]
    write_log(tmp_path / "full.mcap", _config(), events)
    data = bytearray((tmp_path / "full.mcap").read_bytes())
    chunks = _chunk_offsets(bytes(data))
    assert len(chunks) >= 5
    start, end = chunks[2]
    if where == "compressed data":
        data[(start + end) // 2] ^= 0x10  # one bit: decompresses to different numbers, or fails to
    else:
        # opcode 1 + length 8 + start/end time 16 + uncompressed size 8 + crc 4 + name length 4, then the name
        data[start + 41] ^= 0x80
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    log = read_log(tmp_path / "bad.mcap")
    rec = log.recovery
    assert not rec.complete and not rec.truncated and rec.damaged_chunks == 1
    assert rec.damaged_bytes == end - start
    assert "damaged log" in rec.describe() and "1 damaged chunk" in rec.describe()
    got = list(log.odometry)
    assert set(got) <= set(events)  # nothing read back changed: the chunk CRC catches a flip that decompresses
    assert 0.7 * len(events) < len(got) < len(events)
    assert got[-1] == events[-1]  # the chunks after the damaged one are read


def test_not_mcap_is_a_one_line_error(tmp_path):
    p = tmp_path / "notes.mcap"
    p.write_text("hello\n")
    with pytest.raises(LogFormatError, match="not an MCAP log"):
        read_log(p)
    with pytest.raises(InputError, match="no such log file"):
        read_log(tmp_path / "missing.mcap")


def test_unknown_schema_is_a_one_line_error(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "foreign.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("acme.Thing", "jsonschema", b"{}")
        cid = w.register_channel("/thing", "json", sid)
        w.add_message(cid, 0, b"{}", 0)
        w.finish()
    with pytest.raises(LogFormatError, match="unknown schema 'acme.Thing'"):
        read_log(p)


def test_foxglove_channels_are_skipped_and_counted(tmp_path):
    with LogWriter(tmp_path / "scene.mcap", _config()) as w:
        w.write(Odometry(0.0, 1, 0.1, 0.0))
        for k in range(3):
            w.write_raw_channel("/scene", "foxglove.SceneUpdate", "jsonschema", b"{}", "json", b"{}", 0.1 * k)
    log = read_log(tmp_path / "scene.mcap")
    assert len(log.odometry) == 1
    assert log.skipped_channels == {"/scene": 3}


def test_a_data_section_checksum_mismatch_keeps_every_message_and_says_damaged(tmp_path):
    # swarm_fg writes no data-section CRC (0); other writers do: a wrong one fails at the DataEnd record
    import struct

    from mcap.opcode import Opcode

    events = [Odometry(0.01 * i, 1, 0.03, 0.1) for i in range(3000)]
    write_log(tmp_path / "full.mcap", _config(), events)
    data = bytearray((tmp_path / "full.mcap").read_bytes())
    pos = 8
    while data[pos] != Opcode.DATA_END:
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    struct.pack_into("<I", data, pos + 9, 0xDEADBEEF)
    (tmp_path / "crc.mcap").write_bytes(bytes(data))
    log = read_log(tmp_path / "crc.mcap")
    assert list(log.odometry) == events
    assert not log.recovery.complete and not log.recovery.truncated
    assert log.recovery.describe().startswith("damaged log") and "CRC" in log.recovery.describe()
