"""A tiny real sweep: Dask LocalCluster == serial, resumability, a failing run recorded, the CLI."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("distributed")

from swarm_fg.cli.main import main  # noqa: E402
from swarm_fg.app.sweep import ResultStore, RunSpec, SweepGrid, comparable, run_dask, run_serial, run_task  # noqa: E402

GRID = SweepGrid(("flock",), (3,), (1, 2), 8.0, ("isam2", "batch"), (("sigma_range_m", (0.1, 0.15)),))
CLI_GRID = ["--scenarios", "flock", "--robots", "3", "--seeds", "1-2", "--duration", "8",
            "--methods", "isam2,batch", "--param", "sigma_range_m=0.1,0.15", "--no-progress"]


@pytest.fixture(scope="module")
def serial_dir(tmp_path_factory):
    """The 4 runs done serially through the CLI (tables and plots written too)."""
    out = tmp_path_factory.mktemp("serial")
    assert main(["sweep", "--serial", "--out", str(out), *CLI_GRID]) == 0
    return out


def test_cli_serial_writes_runs_tables_and_plots(serial_dir, capsys):
    specs = GRID.expand()
    assert len(specs) == 4
    store = ResultStore(serial_dir)
    recs = store.records(specs)
    assert [r["key"] for r in recs] == [s.key for s in specs]
    assert all(r["status"] == "ok" for r in recs)
    for r in recs:
        assert set(r["summary"]["methods"]) == {"isam2", "batch"}
        assert r["summary"]["seed"] == r["spec"]["seed"] and r["summary"]["scenario"] == "flock"
        assert all(m["status"] == "ok" for m in r["summary"]["methods"].values())
        assert r["summary"]["settings"]["estimator"]["sigma_range_m"] == r["spec"]["params"]["sigma_range_m"]
    md = (serial_dir / "sweep.md").read_text()
    assert md.count("| flock | 3 | sigma_range_m=") == 4  # 2 parameter points x 2 methods
    assert {p.name for p in serial_dir.glob("*.png")} == {"error_flock.png", "runtime_flock.png",
                                                           "error_vs_sigma_range_m.png"}
    summary = json.loads((serial_dir / "sweep.json").read_text())
    assert summary["runs"] == 4 and summary["errors"] == {}
    # a rerun of the same command redoes nothing
    before = {p.name: p.stat().st_mtime_ns for p in (serial_dir / "runs").glob("*.json")}
    capsys.readouterr()
    assert main(["sweep", "--serial", "--out", str(serial_dir), *CLI_GRID]) == 0
    assert "0 run now" in capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in (serial_dir / "runs").glob("*.json")} == before


def test_local_cluster_matches_serial_and_resumes(serial_dir, tmp_path):
    specs = GRID.expand()
    store = ResultStore(tmp_path)
    out = run_dask(specs, store, workers=2, show_progress=False)
    assert (out.total, out.ran, out.skipped, out.failed, out.executor, out.workers) == (4, 4, 0, 0, "dask", 2)
    dask_recs = store.records(specs)
    serial_recs = ResultStore(serial_dir).records(specs)
    assert [comparable(r) for r in dask_recs] == [comparable(r) for r in serial_recs]
    # the work really ran in the workers, not here
    import os

    assert all(r["pid"] != os.getpid() for r in dask_recs)
    again = run_dask(specs, store, workers=2, show_progress=False)
    assert (again.ran, again.skipped) == (0, 4)
    # a grown grid runs only what is new, and serially gives the same as on the cluster
    grown = SweepGrid(GRID.scenarios, GRID.robots, (1, 2, 3), GRID.duration_s, GRID.methods, GRID.params).expand()
    more = run_serial(grown, store, show_progress=False)
    assert (more.ran, more.skipped) == (2, 4)
    assert sorted(more.ran_keys) == sorted(s.key for s in grown if s.seed == 3)


def test_a_failing_run_is_recorded_and_does_not_stop_the_sweep(tmp_path):
    good = RunSpec("line", 2, 1, 5.0, ("isam2",))
    bad = RunSpec("line", 2, 1, 5.0, ("isam2",), landmarks=True)  # the line scenario has no anchors
    store = ResultStore(tmp_path)
    out = run_serial([bad, good], store, show_progress=False)
    assert (out.ran, out.failed) == (2, 1)
    rec = store.load(bad.key)
    assert rec["status"] == "error" and "landmark" in rec["error"] and rec["summary"] is None
    assert store.load(good.key)["status"] == "ok"
    assert run_serial([bad, good], store, show_progress=False, retry_failed=False).ran == 0
    assert run_serial([bad, good], store, show_progress=False).ran_keys == [bad.key]
    assert run_task(bad)["status"] == "error"  # the task function itself never raises
