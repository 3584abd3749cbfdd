"""Virtual hardware on a pseudo-terminal: PtyGateway <-> SerialSource, and the decode/send CLIs."""

from __future__ import annotations

import json
import threading
import time

import pytest

from swarm_fg.cli.main import main
from swarm_fg.core.events import Command, Odometry, Scan
from swarm_fg.io.serial_transport import SerialSource, load_registry
from swarm_fg.protocol import cobs, v2
from swarm_fg.sim.virtual_gateway import PtyGateway, encode_run, write_raw


@pytest.fixture(scope="module")
def run():
    from swarm_fg.sim import SimSettings, simulate

    return simulate(SimSettings("circle", 3, 5.0, seed=2))


def _read_all(gw: PtyGateway, src: SerialSource, send_at: float | None = None, command: Command | None = None):
    def closer():
        gw.join(30)
        time.sleep(0.3)
        gw.close()

    threading.Thread(target=closer, daemon=True).start()
    raws, events = [], []
    for raw, ev in src:
        raws.append(raw)
        events += ev
        if command is not None and send_at is not None and raw.t >= send_at:
            src.send(command)
            send_at = None
    src.close()
    return raws, events


@pytest.mark.parametrize("protocol", ["v2", "legacy"])
def test_pty_gateway_delivers_the_run_like_hardware(run, protocol):
    gw = PtyGateway(run.config, run.events, protocol, speed=8.0)
    src = SerialSource(gw.device_path, run.config, protocol)
    gw.start()
    raws, events = _read_all(gw, src, send_at=0.0, command=Command(0.0, 3, "drive", 100, 100))
    rx = b"".join(r.data for r in raws if r.direction == "rx")
    assert len(rx) == gw.bytes_written  # nothing lost on the way
    if protocol == "legacy":  # legacy bytes are played verbatim (v2 frames are re-sequenced live)
        assert rx == b"".join(c.data for c in gw.chunks)
    st = src.stats
    assert st["crc_errors"] == 0 and st["bytes_skipped"] == 0 and st["sequence_gaps"] == 0
    n_scans = sum(isinstance(e, Scan) for e in run.events)
    assert sum(isinstance(e, Scan) for e in events) == n_scans
    assert [c for c in gw.commands_received if c.robot == 3 and c.name == "drive"]
    if protocol == "v2":
        assert st["commands_acked"] == 1 and st["commands_failed"] == 0
        assert sum(isinstance(e, Odometry) for e in events) > 0
    else:
        assert sum(r.direction == "tx" for r in raws) == 1
        assert any(isinstance(e, Odometry) and e.robot == 3 and e.v_mps > 0 for e in events)  # derived from DRIVE


def test_raw_file_decodes_with_exact_counts(run, tmp_path, capsys):
    raws = encode_run(run.config, run.events, "v2")
    path = tmp_path / "raw.bin"
    n = write_raw(str(path), raws)
    # append one frame with a corrupted payload bit (CRC mismatch) and 5 bytes of garbage
    bad = bytearray(v2.build_frame(v2.MsgType.HEARTBEAT, 2, 0, 999, 0, bytes(6)))
    bad[12] ^= 0x04
    with open(path, "ab") as fh:
        fh.write(b"\x00" + cobs.encode(bytes(bad)) + b"\x00" + b"\x11\x22\x33\x44\x55\x00")
    assert main(["decode", str(path), "--protocol", "v2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == len(raws) and out["crc_errors"] == 1
    assert out["bytes_skipped"] == len(cobs.encode(bytes(bad))) + 1 + 6
    assert out["sequence_gaps"] == 0 and out["bytes"] == n + len(cobs.encode(bytes(bad))) + 2 + 6
    assert out["by_type"]["SCAN"] == sum(isinstance(e, Scan) for e in run.events)


def test_decode_reads_a_logs_raw_channel(run, tmp_path, capsys):
    from swarm_fg.io.log import write_log

    raws = encode_run(run.config, run.events, "legacy")
    path = tmp_path / "run.mcap"
    write_log(path, run.config, raws)
    assert main(["decode", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["protocol"] == "legacy" and out["bytes_skipped"] == 0
    assert out["events"]["scans"] == sum(isinstance(e, Scan) for e in run.events)


def test_send_cli_drive_and_dump_over_a_pty(run, capsys):
    with PtyGateway(run.config, run.events[:10], "v2", speed=1.0) as gw:
        gw.start()
        assert main(["send", "--port", gw.device_path, "--protocol", "v2", "drive", "3", "200", "-200"]) == 0
        assert "acknowledged by robot 3" in capsys.readouterr().out
        assert main(["send", "--port", gw.device_path, "--protocol", "v2", "--json", "dump", "4"]) == 0
        dumped = json.loads(capsys.readouterr().out)
        assert dumped["4"]["node_id"] == 4 and dumped["4"]["freq_hz"] == 1400
        time.sleep(0.1)
        assert Command(gw.commands_received[0].t, 3, "drive", 200, -200) == gw.commands_received[0]
    with PtyGateway(run.config, run.events[:10], "legacy", speed=1.0) as gw:
        gw.start()
        assert main(["send", "--port", gw.device_path, "dump"]) == 0
        lines = capsys.readouterr().out.strip().splitlines()
        assert [ln.split(":")[0] for ln in lines] == ["robot 2", "robot 3", "robot 4"]
        assert main(["send", "--port", gw.device_path, "set-consts", "2", "--freq-hz", "1800", "--attraction", "1.5"]) == 0
        time.sleep(0.1)
        assert gw.commands_received[-1].name == "set_consts"


@pytest.mark.parametrize("argv, message", [
    (["drive", "3", "2000", "0"], "outside -1024..1024"),
    (["drive", "1", "10", "10"], "not a robot address"),
    (["set-consts", "3", "--freq-hz", "500"], "733..20000"),
    (["set-consts", "3", "--attraction", "nan"], "finite"),
    (["set-consts", "3", "--repulsion", "inf"], "finite"),
    (["set-consts", "3", "--sensor-calib2", "0"], "nonzero"),
    (["set-consts", "3", "--sensor-calib1", "-5"], "must be > 0"),
    (["set-consts", "3", "--angular-velocity-const", "0"], "would not move"),
    (["--timeout", "-1", "dump", "3"], "--timeout"),
])
def test_send_refuses_invalid_values_before_opening_the_port(argv, message, capsys):
    assert main(["send", "--port", "/nonexistent/port", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_send_reports_a_missing_port_in_one_line(capsys):
    assert main(["send", "--port", "/nonexistent/port", "auto", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot open serial port" in err[0]


def test_registry_toml(tmp_path):
    p = tmp_path / "robots.toml"
    p.write_text(
        "[[robots]]\nid = 2\nbeacon_hz = 1000\nrange_a = 0.3\nrange_b = -1.9\n"
        "[[robots]]\nid = 3\nbeacon_hz = 1400\nsensor_calib1 = 3160.9\nsensor_calib2 = -0.5175\nwheel_base_m = 0.12\n"
        "[[landmarks]]\nid = 100\nx_m = 1.0\ny_m = 2.0\n"
    )
    cfg = load_registry(p)
    assert cfg.robot_ids == (2, 3) and cfg.robot(3).bin == 2 and cfg.robot(3).wheel_base_m == 0.12
    assert cfg.robot(3).range_b == pytest.approx(1 / -0.5175)
    assert cfg.robot(3).range_a == pytest.approx(3160.9 * 100 ** (1 / -0.5175))
    assert cfg.landmarks[0].x_m == 1.0 and cfg.source == "serial"
    from swarm_fg.io.serial_transport import write_registry

    again = tmp_path / "again.toml"
    write_registry(cfg, again)
    assert load_registry(again).robots == cfg.robots and load_registry(again).landmarks == cfg.landmarks
    bad = tmp_path / "bad.toml"
    bad.write_text("[[robots]]\nid = 1\n")
    from swarm_fg.core.errors import ConfigError

    with pytest.raises(ConfigError, match="2..254"):
        load_registry(bad)
