"""``swarm-fg import mrclam`` end to end: synthetic run, a short window of dataset 6, errors."""

from __future__ import annotations

import json

import pytest

from _mrclam_synth import SHARED_MRCLAM, write_run
from swarm_fg.cli.main import main
from swarm_fg.core.events import GroundTruth, Odometry, Scan
from swarm_fg.io.log import read_log
from swarm_fg.io.mrclam import import_mrclam


def _same_as_import(log, folder, start=None, duration=None):
    config, events, _ = import_mrclam(folder, start, duration)
    assert log.config == config
    assert log.odometry == [e for e in events if isinstance(e, Odometry)]
    assert log.scans == [e for e in events if isinstance(e, Scan)]
    assert log.ground_truth == [e for e in events if isinstance(e, GroundTruth)]
    return config, events


def test_cli_imports_a_synthetic_run(tmp_path, capsys):
    folder = write_run(tmp_path / "run")
    out = tmp_path / "run.mcap"
    assert main(["import", "mrclam", str(folder), "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert f"wrote {out}" in text and "4 landmarks" in text
    _same_as_import(read_log(out), folder)


def test_cli_json_statistics(tmp_path, capsys):
    folder = write_run(tmp_path / "run")
    out = tmp_path / "w.mcap"
    assert main(["import", "mrclam", str(folder), "-o", str(out), "--start", "2", "--duration", "5", "--json",
                 "--no-progress"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["window_s"] == [2.0, 7.0] and d["events"] == d["odometry"] + d["scans"] + d["ground_truth"]
    _same_as_import(read_log(out), folder, 2.0, 5.0)


def test_cli_missing_file_is_one_line_on_stderr(tmp_path, capsys):
    folder = write_run(tmp_path / "run")
    (folder / "Robot2_Measurement.dat").unlink()
    assert main(["import", "mrclam", str(folder), "--out", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Robot2_Measurement.dat" in err and err.startswith("swarm-fg import: error:")
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.skipif(not (SHARED_MRCLAM / "Barcodes.dat").is_file(), reason="MRCLAM dataset 6 not present")
def test_cli_short_window_of_dataset6(tmp_path, capsys):
    out = tmp_path / "ds6.mcap"
    assert main(["import", "mrclam", str(SHARED_MRCLAM), "--out", str(out), "--start", "300", "--duration", "30",
                 "--no-progress"]) == 0
    log = read_log(out)
    config, events = _same_as_import(log, SHARED_MRCLAM, 300.0, 30.0)
    assert config.params["window_start_s"] == 300.0 and len(config.landmarks) == 15
    assert all(0.0 <= e.t < 30.0 for e in events)
    assert {e.robot for e in log.odometry} == {1, 2, 3, 4, 5}
    assert min(e.t for e in log.odometry) == 0.0  # the twist in force at the window start
    assert len(log.scans) > 50
