"""Outputs are never lost: Ctrl-C and kills while writing, overwrites of inputs and foreign files,
two writers of one output, a full disk (swarm_fg.core.atomic and every writer using it)."""

from __future__ import annotations

import errno
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm_fg.cli.main import main
from swarm_fg.core import atomic
from swarm_fg.core.atomic import partial_path
from swarm_fg.io.log import read_log

sys.path.insert(0, str(Path(__file__).parent))
import _mrclam_synth  # noqa: E402

CLI = [sys.executable, "-m", "swarm_fg.cli.main"]


def _one_line_error(err: str) -> str:
    """The single error line of a refused command (no traceback)."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _leftovers(folder: Path) -> list[str]:
    """Partial files left in ``folder`` (recursively)."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*.partial"))


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """A small run (3 robots, 20 s, with raw bytes), its batch estimate, a longer run (4 robots,
    60 s: a write long enough to interrupt) and a synthetic MRCLAM folder (300 s)."""
    d = tmp_path_factory.mktemp("runs")
    assert (
        main(
            [
                "simulate",
                "--robots",
                "3",
                "--duration",
                "20",
                "--seed",
                "2",
                "--out",
                str(d / "run.mcap"),
                "--raw-out",
                str(d / "raw.bin"),
                "--no-progress",
            ]
        )
        == 0
    )
    assert main(["batch", str(d / "run.mcap"), "--out", str(d / "est.mcap"), "--no-progress", "--no-covariance"]) == 0
    assert main(["simulate", "--robots", "4", "--duration", "60", "--out", str(d / "long.mcap"), "--no-progress"]) == 0
    return {
        "run": d / "run.mcap",
        "est": d / "est.mcap",
        "long": d / "long.mcap",
        "raw": d / "raw.bin",
        "mrclam": _mrclam_synth.write_run(d / "MRCLAM_Synth", duration_s=300.0),
    }


# ------------------------------------------------------------------------ interrupts and kills


def _signal_while_writing(argv: list[str], target: Path, sig: int, delay_s: float, after_partial: bool):
    """Run the CLI with ``argv`` and send ``sig`` ``delay_s`` after data reaches the partial file of
    ``target`` (``after_partial``; the empty partial file holding the output's lock exists from the
    start) or after the start; returns (returncode, stderr)."""
    proc = subprocess.Popen(CLI + argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if after_partial:
        deadline = time.time() + 30
        while not _has_data(partial_path(target)) and proc.poll() is None and time.time() < deadline:
            time.sleep(0.002)
    time.sleep(delay_s)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err


def _has_data(path: Path) -> bool:
    """Whether ``path`` exists and is not empty."""
    try:
        return path.stat().st_size > 0
    except FileNotFoundError:
        return False


def _check_after_signal(target: Path, old: bytes, sig: int, rc: int, err: str) -> None:
    """The old output byte for byte (or, when the command finished first, the complete new one);
    after Ctrl-C no partial file and one line; after a kill at most the partial file."""
    folder = target.parent
    if rc == 0:
        assert read_log(target).recovery.complete and not _leftovers(folder)
        return
    if target.read_bytes() != old:
        # the signal came after the outputs were renamed into place: a kill cannot be held off, and a
        # Ctrl-C after main() returned lands in the interpreter's exit. The new output is complete
        # and nothing but it remains
        assert rc in (-signal.SIGKILL, -signal.SIGINT), (rc, err)
        assert read_log(target).recovery.complete and set(os.listdir(folder)) == {target.name}
        return
    assert target.read_bytes() == old
    if sig == signal.SIGINT:
        assert not _leftovers(folder)
        if rc != -signal.SIGINT:  # (-SIGINT: Ctrl-C while Python was still starting up, before the command)
            assert rc == 130 and _one_line_error(err).endswith("interrupted")
    else:
        assert rc == -signal.SIGKILL
        assert set(os.listdir(folder)) <= {target.name, partial_path(target).name}


@pytest.mark.parametrize("command", ["simulate", "import", "batch"])
def test_ctrl_c_and_kill_while_writing_keep_the_old_output(runs, tmp_path, command):
    rng = random.Random(f"atomic-{command}")
    for sig in (signal.SIGINT, signal.SIGKILL):
        folder = tmp_path / signal.Signals(sig).name
        folder.mkdir()
        target = folder / "existing.mcap"
        shutil.copy(runs["est"], target)
        old = target.read_bytes()
        argv = {
            "simulate": ["simulate", "--robots", "4", "--duration", "60", "--no-progress"],
            "import": ["import", "mrclam", str(runs["mrclam"]), "--no-progress"],
            "batch": ["batch", str(runs["long"]), "--no-covariance", "--no-progress"],
        }[command]
        after_partial = command != "batch"  # (batch writes its few estimates in milliseconds: any moment)
        delay = rng.uniform(0.0, 0.25) if after_partial else rng.uniform(0.8, 2.5)
        rc, err = _signal_while_writing(argv + ["--out", str(target)], target, sig, delay, after_partial)
        _check_after_signal(target, old, sig, rc, err)


def test_a_killed_writers_partial_log_is_kept_until_forced(runs, tmp_path, capsys):
    target = tmp_path / "run.mcap"
    shutil.copy(runs["run"], target)
    old = target.read_bytes()
    rc, _ = _signal_while_writing(
        ["simulate", "--robots", "4", "--duration", "60", "--no-progress", "--out", str(target)],
        target,
        signal.SIGKILL,
        0.1,
        after_partial=True,
    )
    assert rc == -signal.SIGKILL and target.read_bytes() == old
    part = partial_path(target)
    assert part.exists() and read_log(part).config.robot_ids  # a killed log is still read
    argv = ["simulate", "--robots", "3", "--duration", "5", "--no-progress", "--out", str(target)]
    assert main(argv) == 2
    assert "run.mcap.partial" in _one_line_error(capsys.readouterr().err) and target.read_bytes() == old
    assert main(argv + ["--force"]) == 0
    assert not part.exists() and read_log(target).recovery.complete


# ------------------------------------------------------------------------ overwrites refused


def _refused(argv: list[str], protected: list[Path], capsys) -> str:
    """Run ``argv``: exit code 2, one line, the ``protected`` files unchanged, no partial file left."""
    before = {p: p.read_bytes() for p in protected}
    assert main(argv) == 2
    line = _one_line_error(capsys.readouterr().err)
    for p, data in before.items():
        assert p.read_bytes() == data, p
        assert not partial_path(p).exists()
    return line


def test_overwrites_of_inputs_and_foreign_files_are_refused(runs, tmp_path, capsys):
    d = tmp_path / "D"
    d.mkdir()
    x = d / "batch_robot2.tum"  # a run log named like one of batch's TUM files
    shutil.copy(runs["run"], x)
    line = _refused(["batch", str(x), "--out", str(tmp_path / "x.mcap"), "--tum", str(d), "--no-progress"], [x], capsys)
    assert "same file" in line

    r = tmp_path / "R"
    r.mkdir()
    shutil.copy(runs["run"], r / "report.md")
    shutil.copy(runs["est"], r / "summary.json")
    line = _refused(
        [
            "compare",
            str(r / "report.md"),
            "--estimates",
            str(r / "summary.json"),
            "--report",
            str(r),
            "--methods",
            "none",
            "--no-progress",
        ],
        [r / "report.md", r / "summary.json"],
        capsys,
    )
    assert "refusing to overwrite" in line

    user_tum = d / "a.tum"
    user_tum.write_text("0.0 1.0 2.0 0.0 0.0 0.0 0.0 1.0\n")
    line = _refused(
        ["batch", str(runs["run"]), "--out", str(user_tum), "--tum", str(d), "--no-progress"], [user_tum, x], capsys
    )
    assert "not an MCAP log written by swarm_fg" in line and "--force" in line

    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    for argv in (
        ["simulate", "--robots", "3", "--duration", "5", "--no-progress"],
        ["ukf", str(runs["run"]), "--no-progress"],
        ["track", "--replay", str(runs["run"]), "--no-progress"],
        ["import", "mrclam", str(runs["mrclam"]), "--no-progress"],
    ):
        assert "not an MCAP log" in _refused(argv + ["--out", str(notes)], [notes], capsys)
    mine = tmp_path / "batch.csv"
    mine.write_text("mine\n")
    _refused(
        ["batch", str(runs["run"]), "--out", str(tmp_path / "e.mcap"), "--csv", str(tmp_path), "--no-progress"],
        [mine],
        capsys,
    )
    assert not (tmp_path / "e.mcap").exists()  # refused before the estimate, nothing written


def test_a_failing_track_leaves_its_output_untouched(runs, tmp_path, capsys):
    out = tmp_path / "est.mcap"
    shutil.copy(runs["est"], out)
    for bad in (["--fixed-lag", "nan"], ["--sigma-range", "inf"]):
        _refused(["track", "--replay", str(runs["run"]), "--out", str(out), "--no-progress"] + bad, [out], capsys)


def test_force_replaces_a_foreign_file(runs, tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    assert main(["simulate", "--robots", "3", "--duration", "5", "--no-progress", "--out", str(notes), "--force"]) == 0
    assert read_log(notes).recovery.complete and not _leftovers(tmp_path)
    assert main(["simulate", "--robots", "3", "--duration", "5", "--no-progress", "--out", str(notes)]) == 0  # ours now


def test_two_writers_of_one_output_one_is_refused(runs, tmp_path, capsys):
    out = tmp_path / "same.mcap"
    first = subprocess.Popen(
        CLI + ["track", "--replay", str(runs["run"]), "--realtime", "--no-progress", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 30
        while not _has_data(partial_path(out)) and time.time() < deadline:  # (the lock's empty file comes first)
            time.sleep(0.01)
        time.sleep(1.5)  # (the session's signal handlers are set once the tracker is built)
        assert main(["track", "--replay", str(runs["run"]), "--no-progress", "--out", str(out)]) == 2
        line = _one_line_error(capsys.readouterr().err)
        assert f"is being written by another swarm-fg process (pid {first.pid})" in line
        first.send_signal(signal.SIGINT)  # ends the first session cleanly: its log is complete
        _, err = first.communicate(timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
    assert "Traceback" not in err and read_log(out).recovery.complete and not partial_path(out).exists()


# ------------------------------------------------------------------------ full disk


def _full_disk(monkeypatch, suffix: str) -> None:
    """Make writes to files whose name ends with ``suffix`` fail with ENOSPC (at the file object
    the atomic writer opens)."""
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, f):
            self._f = f

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name):
            return getattr(self._f, name)

    def fdopen(fd, *a, **kw):
        f = real_fdopen(fd, *a, **kw)
        return Full(f) if os.readlink(f"/proc/self/fd/{fd}").endswith(suffix) else f

    monkeypatch.setattr(atomic.os, "fdopen", fdopen)


@pytest.mark.skipif(not os.path.exists("/proc/self/fd"), reason="needs /proc")
@pytest.mark.parametrize("case", ["log", "csv", "report", "registry"])
def test_a_full_disk_is_one_line_naming_the_file_and_the_old_file_stays(runs, tmp_path, monkeypatch, capsys, case):
    d = tmp_path / "out"
    d.mkdir()
    sim = ["simulate", "--robots", "3", "--duration", "5", "--out", str(d / "s.mcap")]
    compare = ["compare", str(runs["run"]), "--estimates", str(runs["est"]), "--methods", "none", "--report", str(d)]
    if case == "log":
        argv, target = sim, d / "s.mcap"
        shutil.copy(runs["run"], target)
    elif case == "csv":
        argv, target = (
            ["batch", str(runs["run"]), "--out", str(d / "e.mcap"), "--csv", str(d), "--no-covariance"],
            d / "batch.csv",
        )
        target.write_text("t_s,robot,x_m,y_m,theta_rad\n0.0,2,0.0,0.0,0.0\n")
    elif case == "report":
        argv, target = compare, d / "trajectories.png"
        assert main(compare + ["--no-progress"]) == 0
    else:
        argv, target = sim + ["--registry-out", str(d / "s.robots.toml")], d / "s.robots.toml"
        target.write_text("# robot registry written by swarm_fg from a simulated run\n")
    capsys.readouterr()
    before = {p: p.read_bytes() for p in d.iterdir()}
    _full_disk(monkeypatch, target.name + ".partial")
    code = main(argv + ["--no-progress"])
    assert code != 0
    assert _one_line_error(capsys.readouterr().err).endswith(f"cannot write {target}: No space left on device")
    assert before[target] == target.read_bytes() and not _leftovers(d)
    if case == "report":  # the report's files are replaced together or not at all
        assert all(p.read_bytes() == data for p, data in before.items())


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_dev_full_as_output_and_as_standard_output(runs, capsys):
    assert main(["batch", str(runs["run"]), "--out", "/dev/full", "--no-covariance", "--no-progress"]) == 2
    assert _one_line_error(capsys.readouterr().err).endswith("cannot write /dev/full: No space left on device")
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            CLI + ["decode", str(runs["raw"]), "--protocol", "legacy", "--json", "--list"],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
        )
    assert proc.returncode != 0
    assert _one_line_error(proc.stderr).endswith("cannot write standard output: No space left on device")
