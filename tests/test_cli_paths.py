"""The CLI's file arguments and argument checks: an output never overwrites an input, unwritable
outputs and bad values are one-line errors before any work, figures are reported where written,
compare refuses estimates of another run and fails when nothing could be scored."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import pytest

from swarm_fg.cli.main import main
from swarm_fg.io.log import read_log, write_log

pytest.importorskip("swarm_fg.sim")
from swarm_fg.sim import SimSettings, simulate  # noqa: E402


def _sim(path, scenario="flock", robots=3, duration=10.0, seed=1):
    sim = simulate(SimSettings(scenario, robots, duration, seed=seed))
    write_log(path, sim.config, sim.events)
    return path


@pytest.fixture(scope="module")
def run_path(tmp_path_factory):
    return _sim(tmp_path_factory.mktemp("paths") / "run.mcap")


@pytest.fixture(scope="module")
def sweep_csv(tmp_path_factory):
    """A clean power-law distance sweep (magnitude = 2 d_m^-1.2), as `calibrate range` reads it."""
    path = tmp_path_factory.mktemp("sweep") / "sweep.csv"
    rows = [f"{d},{2.0 * (d / 100.0) ** -1.2:.5f}" for d in range(20, 101, 2)]
    path.write_text("Dist (cm),Return strength\n" + "\n".join(rows) + "\n")
    return path


def _one_line_error(capsys, *words: str) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "error" in err[0], err
    for w in words:
        assert w in err[0], err[0]
    return err[0]


@pytest.mark.parametrize("argv", [
    ["batch", "{run}", "--out", "{run}", "--no-progress"],
    ["batch", "{run}", "--out", "{dir}/./run.mcap", "--no-progress"],
    ["batch", "{run}", "--out", "{dir}/hard.mcap", "--no-progress"],
    ["ukf", "{run}", "--out", "{run}", "--no-progress"],
    ["track", "--replay", "{run}", "--out", "{run}", "--no-progress"],
    ["calibrate", "noise", "{run}", "--out", "{run}"],
])
def test_an_output_naming_the_input_is_refused_and_the_input_kept(argv, run_path, tmp_path, capsys):
    run = tmp_path / "run.mcap"
    run.write_bytes(run_path.read_bytes())
    os.link(run, tmp_path / "hard.mcap")
    before = run.read_bytes()
    assert main([a.format(run=run, dir=tmp_path) for a in argv]) == 2
    _one_line_error(capsys, "same file", "refusing")
    assert run.read_bytes() == before


@pytest.mark.parametrize("extra, words", [
    (["--raw-out", "{out}"], ("--out and --raw-out",)),
    (["--registry-out", "{out}"], ("--out and --registry-out",)),
    (["--registry-out", "{dir}"], ("--registry-out", "folder")),
    (["--registry-out", "{dir}/nodir/r.toml"], ("--registry-out", "does not exist")),
    (["--raw-out", "{dir}/nodir/raw.bin"], ("--raw-out", "does not exist")),
])
def test_simulate_checks_its_outputs_before_simulating(extra, words, tmp_path, capsys):
    out = tmp_path / "z.mcap"
    argv = ["simulate", "--robots", "3", "--duration", "5", "--out", str(out), "--no-progress"]
    assert main(argv + [a.format(out=out, dir=tmp_path) for a in extra]) == 2
    _one_line_error(capsys, *words)
    assert not out.exists()


def test_decode_of_a_folder_is_a_one_line_error(tmp_path, capsys):
    assert main(["decode", str(tmp_path)]) == 2
    _one_line_error(capsys, "folder")


def test_decode_names_the_protocol_that_does_decode_the_bytes(tmp_path, capsys):
    raw = tmp_path / "raw.bin"
    assert main(["simulate", "--robots", "3", "--duration", "5", "--out", str(tmp_path / "r.mcap"),
                 "--raw-out", str(raw), "--no-progress"]) == 0  # legacy framing by default
    capsys.readouterr()
    assert main(["decode", str(raw)]) == 0  # decode's default for .bin: v2
    captured = capsys.readouterr()
    assert "frames          0" in captured.out
    assert "no v2 frames" in captured.err and "--protocol legacy" in captured.err
    assert main(["decode", str(raw), "--protocol", "legacy"]) == 0
    assert capsys.readouterr().err == ""


def test_calibrate_plots_report_the_file_written_and_refuse_bad_paths(run_path, sweep_csv, tmp_path, capsys):
    noise = _sim(tmp_path / "noise.mcap", "noise_test", robots=2, duration=30.0)
    assert main(["calibrate", "noise", str(noise), "--distance", "0.61", "--plot", str(tmp_path / "histo")]) == 0
    assert f"wrote {tmp_path / 'histo.png'}" in capsys.readouterr().out
    assert (tmp_path / "histo.png").is_file() and not (tmp_path / "histo").exists()
    assert main(["calibrate", "range", str(sweep_csv), "--plot", str(tmp_path / "fit")]) == 0
    assert f"wrote {tmp_path / 'fit.png'}" in capsys.readouterr().out and (tmp_path / "fit.png").is_file()
    adir = tmp_path / "adir"
    adir.mkdir()
    for argv in (["noise", str(noise), "--distance", "0.61"], ["range", str(sweep_csv)]):
        for plot, words in ((adir, ("folder",)), (tmp_path / "nodir" / "x.png", ("does not exist",)),
                            (tmp_path / "x.v2", ("figure format",))):
            assert main(["calibrate", *argv, "--plot", str(plot)]) == 2
            _one_line_error(capsys, "--plot", *words)
    assert not (tmp_path / "adir.png").exists()
    assert main(["calibrate", "range", str(sweep_csv), "--out", str(sweep_csv)]) == 2
    _one_line_error(capsys, "same file")


def test_track_leaves_no_log_behind_when_it_cannot_start(run_path, tmp_path, capsys, monkeypatch):
    out = tmp_path / "trk.mcap"
    assert main(["track", "--replay", str(run_path), "--record", str(tmp_path / "r.mcap"), "--out", str(out),
                 "--no-progress"]) == 2
    _one_line_error(capsys, "--record")
    assert not out.exists() and not (tmp_path / "r.mcap").exists()
    monkeypatch.setenv("MPLBACKEND", "Agg")  # no display: the live plot cannot open its window
    assert main(["track", "--replay", str(run_path), "--plot", "--out", str(out), "--no-progress"]) == 2
    _one_line_error(capsys, "live plot")
    assert not out.exists()


def test_ukf_landmarks_needs_a_run_with_landmarks_like_compare(run_path, tmp_path, capsys):
    out = tmp_path / "o.mcap"
    assert main(["ukf", str(run_path), "--out", str(out), "--landmarks", "--no-progress"]) == 2
    _one_line_error(capsys, "--landmarks needs a run with landmarks")
    assert not out.exists()


@pytest.mark.parametrize("argv, words", [
    (["--marker-size", "-1"], ("--marker-size",)),
    (["--fps", "0"], ("--fps",)),
    (["--fps", "-2"], ("--fps",)),
])
def test_mocap_refuses_non_positive_sizes_and_rates(argv, words, tmp_path, capsys):
    cv2 = pytest.importorskip("cv2")
    import numpy as np

    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), np.full((48, 64), 255, np.uint8))  # a frame without markers
    assert main(["mocap", str(frame), "--json", *argv]) == 2
    _one_line_error(capsys, *words, "positive")


@pytest.mark.parametrize("dt", ["0", "-1"])
def test_compare_refuses_a_non_positive_dt_before_running(dt, run_path, tmp_path, capsys):
    rep = tmp_path / "rep"
    assert main(["compare", str(run_path), "--dt", dt, "--methods", "isam2", "--report", str(rep), "--no-progress"]) == 2
    _one_line_error(capsys, "--dt")
    assert not rep.exists()


def test_compare_refuses_estimates_of_another_run(run_path, tmp_path, capsys):
    for name, kw in (("seed2", dict(seed=2)), ("five", dict(robots=5))):
        other = _sim(tmp_path / f"{name}.mcap", **kw)
        est = tmp_path / f"{name}_est.mcap"
        assert main(["ukf", str(other), "--out", str(est), "--no-progress"]) == 0
        capsys.readouterr()
        assert main(["compare", str(run_path), "--estimates", str(est), "--methods", "none",
                     "--report", str(tmp_path / "rep"), "--no-progress"]) == 2
        _one_line_error(capsys, str(est), "not an estimate of this run")


@pytest.fixture(scope="module")
def one_truth_path(run_path):
    """The run with the truth of one robot only: no time can be scored."""
    run = read_log(run_path)
    keep = run.config.robot_ids[0]
    path = run_path.parent / "one_truth.mcap"
    write_log(path, run.config, [*run.odometry, *run.scans, *(g for g in run.ground_truth if g.robot == keep)])
    return path


def test_compare_fails_when_no_method_is_scored_but_writes_the_report(one_truth_path, tmp_path, capsys):
    rep = tmp_path / "rep"
    assert main(["compare", str(one_truth_path), "--methods", "direct", "--report", str(rep), "--no-progress"]) == 5
    captured = capsys.readouterr()
    err = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert len(err) == 1 and "no method produced a scored result" in err[0]
    assert "| direct | failed |" in captured.out  # the table and the report still come first
    assert (rep / "summary.json").is_file() and (rep / "report.md").is_file()


def test_compare_report_draws_no_empty_legend(one_truth_path, tmp_path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        main(["compare", str(one_truth_path), "--methods", "direct", "--report", str(tmp_path / "rep"), "--no-progress"])
    assert not [w for w in caught if "No artists with labels" in str(w.message)]
    assert (tmp_path / "rep" / "error_distribution.png").is_file()


def test_sweep_on_a_local_cluster_is_quiet_without_verbose(tmp_path):
    pytest.importorskip("distributed")
    res = subprocess.run([sys.executable, "-m", "swarm_fg.cli.main", "sweep", "--out", str(tmp_path / "sw"),
                          "--robots", "3", "--duration", "5", "--methods", "direct", "--workers", "1",
                          "--no-progress", "--no-plots"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "INFO distributed" not in res.stderr


def test_simulate_refuses_measurement_errors_with_noise_free(tmp_path):
    out = tmp_path / "x.mcap"
    assert main(["simulate", "--noise-free", "--outlier-rate", "0.1", "--duration", "5", "--out", str(out)]) == 2
    assert not out.exists()
