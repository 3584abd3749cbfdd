"""Defects an adversarial tester found after issue 23 (atomic outputs, bad values refused): outputs
committed together, a signal after the commit, the output lock from the start, read-only targets,
FIFOs and symlink loops as outputs, nested and oversized files, registry shapes, huge settings,
decompression-bomb images, and logs with valid CRCs but bad values."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest

from swarm_fg.cli.main import main
from swarm_fg.core import atomic
from swarm_fg.core.atomic import output_session, partial_path, write_file
from swarm_fg.core.errors import InputError
from swarm_fg.core.events import Detection, Odometry, Scan, event_fields_ok

CLI = [sys.executable, "-m", "swarm_fg.cli.main"]


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _partials(folder: Path) -> list[Path]:
    return sorted(folder.rglob("*.partial"))


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("adv23")
    assert main(["simulate", "--robots", "3", "--duration", "8", "--seed", "4", "--out", str(d / "run.mcap"),
                 "--no-progress"]) == 0
    return d / "run.mcap"


# ------------------------------------------------------------------ 1. outputs committed together


@pytest.mark.parametrize("later", ["csv", "tum", "calibration"])
def test_a_failing_later_output_leaves_every_old_output(run, tmp_path, monkeypatch, capsys, later):
    out = tmp_path / "old.mcap"
    d = tmp_path / "d"
    d.mkdir()
    assert main(["batch", str(run), "--out", str(out), "--csv", str(d), "--no-progress", "--no-covariance"]) == 0
    old = {p: p.read_bytes() for p in (out, d / "batch.csv")}
    from swarm_fg.io import export

    def fail(*a, **kw):
        raise InputError(f"cannot write {d}/x: Permission denied")

    argv = ["batch", str(run), "--out", str(out), "--csv", str(d), "--no-progress", "--no-covariance"]
    if later == "csv":
        monkeypatch.setattr(export, "write_csv", fail)
    elif later == "tum":
        monkeypatch.setattr(export, "write_tum", fail)
        argv += ["--tum", str(tmp_path / "tum")]
    else:
        import swarm_fg.calibration.files as files

        monkeypatch.setattr(files, "save_calibration", fail)
        argv += ["--self-calibrate", "range", "--write-calibration", str(tmp_path / "cal.toml")]
    capsys.readouterr()
    assert main(argv) == 2
    assert "Permission denied" in _one_line(capsys.readouterr().err)
    assert all(p.read_bytes() == data for p, data in old.items())  # the log written first is not replaced
    assert not _partials(tmp_path)


def test_write_files_in_a_session_renames_nothing_until_the_end(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("t_s,robot,x_m,y_m,theta_rad\nold\n")
    with pytest.raises(RuntimeError):
        with output_session():
            write_file(a, "t_s,robot,x_m,y_m,theta_rad\nnew\n", "csv")
            assert a.read_text().endswith("old\n")  # finished, not yet renamed
            raise RuntimeError("a later step fails")
    assert a.read_text().endswith("old\n") and not _partials(tmp_path)
    with output_session():
        write_file(a, "t_s,robot,x_m,y_m,theta_rad\nnew\n", "csv")
        write_file(b, "t_s,robot,x_m,y_m,theta_rad\nb\n", "csv")
    assert a.read_text().endswith("new\n") and b.exists() and not _partials(tmp_path)


# ------------------------------------------------------------------ 2. a signal during/after the commit


def test_a_signal_during_the_commit_does_not_interrupt_a_finished_command(run, tmp_path, monkeypatch, capsys):
    out = tmp_path / "o.mcap"
    real = atomic.AtomicOutput._finish_pending

    def finish_then_signal(self):
        real(self)
        os.kill(os.getpid(), signal.SIGINT)  # right after the rename
        time.sleep(0.05)

    monkeypatch.setattr(atomic.AtomicOutput, "_finish_pending", finish_then_signal)
    assert main(["simulate", "--robots", "2", "--duration", "3", "--out", str(out), "--no-progress"]) == 0
    assert "interrupted" not in capsys.readouterr().err and out.exists() and not _partials(tmp_path)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored


# ------------------------------------------------------------------ 3. the lock from the start


def test_a_second_writer_is_refused_while_the_first_is_still_computing(tmp_path, capsys):
    out = tmp_path / "c.mcap"
    first = subprocess.Popen(CLI + ["simulate", "--robots", "10", "--duration", "400", "--out", str(out),
                                    "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 30
        while not partial_path(out).exists() and time.time() < deadline:
            time.sleep(0.01)
        assert partial_path(out).exists() and partial_path(out).stat().st_size == 0  # still simulating
        assert main(["simulate", "--robots", "2", "--duration", "2", "--out", str(out), "--no-progress"]) == 2
        line = _one_line(capsys.readouterr().err)
        assert f"is being written by another swarm-fg process (pid {first.pid})" in line
        assert not out.exists()
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=60)
    assert not out.exists() and not _partials(tmp_path)  # interrupted: nothing written, lock file gone


# ------------------------------------------------------------------ 4-6. read-only, FIFO, symlink loop


def test_a_read_only_output_is_refused_unless_forced(run, tmp_path, capsys):
    out = tmp_path / "ro.mcap"
    out.write_bytes(run.read_bytes())
    out.chmod(0o444)
    argv = ["simulate", "--robots", "2", "--duration", "2", "--out", str(out), "--no-progress"]
    assert main(argv) == 2
    assert "is read-only" in _one_line(capsys.readouterr().err) and out.read_bytes() == run.read_bytes()
    assert main(argv + ["--force"]) == 0 and out.read_bytes() != run.read_bytes()


@pytest.mark.parametrize("where", ["out", "csv", "tum", "report"])
def test_fifo_outputs_are_refused_not_waited_on(run, tmp_path, capsys, where):
    d = tmp_path / "d"
    d.mkdir()
    out = tmp_path / "e.mcap"
    argv = ["batch", str(run), "--out", str(out), "--no-progress", "--no-covariance"]
    if where == "out":
        os.mkfifo(out)
    elif where == "csv":
        os.mkfifo(d / "batch.csv")
        argv += ["--csv", str(d)]
    elif where == "tum":
        os.mkfifo(d / "batch_robot3.tum")
        argv += ["--tum", str(d)]
    else:
        os.mkfifo(d / "summary.json")
        argv = ["compare", str(run), "--methods", "ukf", "--report", str(d), "--no-progress"]
    assert main(argv) == 2
    assert "FIFO" in _one_line(capsys.readouterr().err)
    assert not _partials(tmp_path) and (where == "out" or not out.exists())


def test_dev_null_stays_an_output(run, capsys):
    assert main(["simulate", "--robots", "2", "--duration", "2", "--out", os.devnull, "--no-progress"]) == 0


def test_a_symlink_loop_as_output_is_one_line(tmp_path, capsys):
    os.symlink(tmp_path / "loop1", tmp_path / "loop2")
    os.symlink(tmp_path / "loop2", tmp_path / "loop1")
    assert main(["simulate", "--duration", "2", "--out", str(tmp_path / "loop1"), "--no-progress"]) == 2
    assert "symbolic links" in _one_line(capsys.readouterr().err)


# ------------------------------------------------------------------ 7-9. files: nesting, size, shape, values

DEEP_TOML = "x = " + "[" * 3000 + "]" * 3000 + "\n"


@pytest.mark.parametrize("case", ["settings", "registry", "grid", "markers", "camera-calib", "camera-json", "big"])
def test_nested_and_oversized_files_are_one_line(run, tmp_path, capsys, case):
    f = tmp_path / "f.toml"
    f.write_text("[estimator]\nsigma_range_m = " + DEEP_TOML[4:])
    if case == "settings":
        argv = ["batch", str(run), "--out", str(tmp_path / "o.mcap"), "--settings", str(f), "--no-progress"]
    elif case == "registry":
        f.write_text(DEEP_TOML)
        argv = ["track", "--port", str(tmp_path / "no-tty"), "--robots", str(f)]
    elif case == "grid":
        f.write_text(DEEP_TOML)
        argv = ["sweep", "--grid", str(f), "--serial", "--out", str(tmp_path / "sw")]
    elif case in ("markers", "camera-calib"):
        f.write_text(DEEP_TOML)
        img = tmp_path / "i.png"
        import cv2
        import numpy as np

        cv2.imwrite(str(img), np.full((32, 32), 255, np.uint8))
        argv = ["mocap", str(img), f"--{case}", str(f), "--json"]
    elif case == "camera-json":
        f = tmp_path / "camera_calib.json"
        f.write_text("[" * 100000 + "]" * 100000)
        argv = ["calibrate", "import-camera", str(f), "--out", str(tmp_path / "cam.toml")]
    else:
        with open(f, "wb") as fh:
            fh.truncate(17 * 1024 * 1024)  # sparse: 17 MiB of zeros
        argv = ["batch", str(run), "--out", str(tmp_path / "o.mcap"), "--settings", str(f), "--no-progress"]
    assert main(argv) == 2
    line = _one_line(capsys.readouterr().err)
    assert ("over the limit" in line) if case == "big" else ("nested too deeply" in line), line


@pytest.mark.parametrize("text", ["robots = 5\n", "robots = [1, 2]\n", '[[robots]]\nid = 2\n[landmarks]\nid = 100\n'])
def test_registry_of_the_wrong_shape_is_one_line(run, tmp_path, capsys, text):
    f = tmp_path / "r.toml"
    f.write_text(text)
    assert main(["track", "--port", str(tmp_path / "no-tty"), "--robots", str(f)]) == 2
    assert "must be an array of tables" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize("text", ["odom_sigma_per_sqrt_m = 1e200", "sigma_range_m = 1e300", "huber_k = 1e300",
                                  "keyframe_interval_s = 1e300", "odom_sigma_rad_per_sqrt_m = 1e5"])
def test_huge_settings_values_are_refused(run, tmp_path, capsys, text):
    f = tmp_path / "s.toml"
    f.write_text(f"[estimator]\n{text}\n")
    assert main(["batch", str(run), "--out", str(tmp_path / "o.mcap"), "--settings", str(f), "--no-progress"]) == 2
    assert "must be >=" in _one_line(capsys.readouterr().err)


# ------------------------------------------------------------------ 10. images


def _bomb_png(path: Path) -> Path:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 100000, 100000, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + chunk(b"IEND", b""))
    return path


def test_a_decompression_bomb_image_is_one_line(tmp_path, capsys):
    bomb = _bomb_png(tmp_path / "bomb.png")
    assert main(["mocap", str(bomb), "--json"]) == 2
    assert "100000x100000" in _one_line(capsys.readouterr().err)
    assert main(["calibrate", "camera", str(bomb), str(bomb), str(bomb), "--board", "5x7:0.033:0.0165",
                 "--out", str(tmp_path / "cam.toml")]) == 2
    assert "100000x100000" in _one_line(capsys.readouterr().err)


def test_an_opencv_error_while_decoding_is_one_line(tmp_path, monkeypatch, capsys):
    import cv2
    import numpy as np

    img = tmp_path / "i.png"
    cv2.imwrite(str(img), np.full((32, 32), 255, np.uint8))

    def broken(*a, **kw):
        raise cv2.error("OpenCV(5): error: (-215:Assertion failed) pixels <= CV_IO_MAX_IMAGE_PIXELS")

    monkeypatch.setattr(cv2, "imread", broken)
    assert main(["mocap", str(img), "--json"]) == 2
    assert "cannot read image" in _one_line(capsys.readouterr().err)


# ------------------------------------------------------------------ 11. logs with valid CRCs, bad values


def _crafted(src: Path, dst: Path, mutate) -> Path:
    """A copy of log ``src`` with each payload passed through ``mutate`` (tests/_bad_values.py)."""
    from _bad_values import crafted_log

    return crafted_log(src, dst, mutate)


def _once(topic: str, key: str, value):
    def m(t, d, st):
        if t == topic and not st.get(topic):
            st[topic] = 1
            d[key] = value
        return d
    return m


def _first_detection(key: str, value):
    def m(t, d, st):
        if t == "/scans" and d.get("detections") and not st.get("x"):
            st["x"] = 1
            d["detections"][0][key] = value
        return d
    return m


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory) -> Path:
    """A run with one message per event (no blocks), so single events can be altered."""
    from swarm_fg.io.log import LogWriter, read_log

    d = tmp_path_factory.mktemp("adv23plain")
    assert main(["simulate", "--robots", "3", "--duration", "8", "--seed", "5", "--out", str(d / "b.mcap"),
                 "--no-progress"]) == 0
    log = read_log(d / "b.mcap")
    with LogWriter(d / "plain.mcap", log.config) as w:
        w.write_all(sorted([*log.odometry, *log.scans, *log.ground_truth], key=lambda e: e.t))
    return d / "plain.mcap"


@pytest.mark.parametrize("name, mutate", [
    ("odometry v text", _once("/odometry", "v_mps", "fast")),
    ("odometry v list", _once("/odometry", "v_mps", [1, 2])),
    ("scan t nan", _once("/scans", "t", float("nan"))),
    ("range 1e308", _first_detection("range_m", 1e308)),
])
@pytest.mark.parametrize("command", ["batch", "ukf"])
def test_logs_with_bad_values_are_estimated_without_a_traceback(plain_run, tmp_path, capsys, name, mutate, command):
    log = _crafted(plain_run, tmp_path / "bad.mcap", mutate)
    argv = [command, str(log), "--out", str(tmp_path / "o.mcap"), "--no-progress"]
    assert main(argv + (["--no-covariance"] if command == "batch" else [])) == 0, capsys.readouterr().err
    assert "Traceback" not in capsys.readouterr().err


def test_a_log_with_too_many_robots_is_refused(plain_run, tmp_path, capsys):
    def many(t, d, st):
        if t == "/config":
            d["robots"] = [dict(d["robots"][0], id=i, bin=i) for i in range(2, 2003)]
        return d

    log = _crafted(plain_run, tmp_path / "many.mcap", many)
    assert main(["compare", str(log), "--methods", "ukf", "--report", str(tmp_path / "r"), "--no-progress"]) == 3
    assert "/config" in _one_line(capsys.readouterr().err)


def test_event_checks_reject_wrong_types_and_absurd_ranges():
    assert not Odometry(0.0, 2, "fast", 0.0).is_finite() and not Odometry(0.0, 2, [1], 0.0).is_finite()
    assert Odometry(0.0, 2, 0.1, 0.0).is_finite()
    assert not Detection(0.0, 1e308, 0.0, 3).is_usable() and not Detection(0.0, "1", 0.0, 3).is_usable()
    assert Detection(0.0, 0.5, 0.0, 3).is_usable()
    assert not Scan(float("nan"), 2).is_finite()
    assert event_fields_ok(Odometry(0.0, 2, 0.1, 0.0)) and not event_fields_ok(Odometry(0.0, 2, "x", 0.0))
    assert not event_fields_ok(Odometry(0.0, "2", 0.1, 0.0))
    assert event_fields_ok(Scan(1.0, 2, (Detection(0.9, 0.5, 0.1, 3),)))
    assert not event_fields_ok(Scan(1.0, 2, (Detection(0.9, [0.5], 0.1, 3),)))


# ------------------------------------------------------------------ 12. sweep --scheduler addresses


@pytest.mark.parametrize("address", ["foo://::::", "tcp://", "tcp://host:99999", "host", "tcp://a b:1"])
def test_a_bad_scheduler_address_is_one_line(tmp_path, capsys, address):
    assert main(["sweep", "--scheduler", address, "--out", str(tmp_path / "sw"), "--duration", "1"]) == 2
    assert "--scheduler" in _one_line(capsys.readouterr().err)


def test_good_scheduler_addresses_pass_the_check():
    from swarm_fg.cli.sweep import check_scheduler_address

    for a in ("tcp://10.0.0.5:8786", "localhost:8786", "tls://[::1]:8786", "inproc://x/1"):
        assert check_scheduler_address(a) == a


@pytest.mark.parametrize("reply", [b"", b"HTTP/1.0 400 Bad request\r\n\r\n" + b"\xff" * 64])
def test_a_server_that_is_not_a_dask_scheduler_is_one_line_not_a_hang(tmp_path, capsys, monkeypatch, reply):
    """A loopback server that accepts and stays silent, or answers garbage: one line within the
    connect timeout (shortened here), never a hang or a traceback."""
    import socket
    import threading

    from swarm_fg.app.sweep import runners

    monkeypatch.setattr(runners, "CONNECT_TIMEOUT_S", 2.0)
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    port = server.getsockname()[1]
    stop = threading.Event()
    held = []

    def serve() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            held.append(conn)
            if reply:
                conn.sendall(reply)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    t0 = time.monotonic()
    try:
        rc = main(["sweep", "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "sw"), "--duration", "1"])
    finally:
        stop.set()
        thread.join(2)
        for c in held:
            c.close()
        server.close()
    assert rc != 0 and time.monotonic() - t0 < 15
    assert "Dask scheduler" in _one_line(capsys.readouterr().err)
