"""Sweep grid expansion, parameter routing, run keys, the result store and aggregation (no Dask)."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from swarm_fg.core.errors import InputError
from swarm_fg.app.sweep import (
    ResultStore,
    RunSpec,
    SweepGrid,
    aggregate,
    comparable,
    grid_from_toml,
    parse_param,
    parse_seeds,
    resolve_param,
    write_plots,
    write_tables,
)


def test_parse_seeds_and_params():
    assert parse_seeds("1-3,7,2") == (1, 2, 3, 7)
    assert parse_seeds(5) == (5,)
    assert parse_seeds([3, 3, 1]) == (3, 1)
    with pytest.raises(InputError):
        parse_seeds("5-2")
    with pytest.raises(InputError):
        parse_seeds("a-b")
    assert parse_param("sigma_range_m=0.1,0.15") == ("sigma_range_m", (0.1, 0.15))
    assert parse_param("fixed_lag_s=none,5") == ("fixed_lag_s", (None, 5))
    assert parse_param("robust=huber,cauchy") == ("robust", ("huber", "cauchy"))
    assert parse_param("use_landmarks=false") == ("use_landmarks", (False,))
    with pytest.raises(InputError):
        parse_param("sigma_range_m")


def test_parameters_go_to_the_settings_that_have_them():
    assert resolve_param("sigma_range_m") == (("estimator", "ukf"), "sigma_range_m")
    assert resolve_param("fixed_lag_s") == (("estimator",), "fixed_lag_s")
    assert resolve_param("alpha") == (("ukf",), "alpha")
    assert resolve_param("outlier_rate") == (("sim",), "outlier_rate")
    assert resolve_param("ukf.sigma_range_m") == (("ukf",), "sigma_range_m")
    for bad in ("no_such_thing", "sim.sigma_range_m", "foo.alpha", "robots", "seed"):
        with pytest.raises(InputError):
            resolve_param(bad)
    spec = RunSpec("flock", 3, 1, 10.0, ("ukf", "isam2"),
                   (("estimator.huber_k", 2.0), ("outlier_rate", 0.2), ("sigma_range_m", 0.1)))
    sim, est, ukf = spec.settings()
    assert (sim.scenario, sim.robots, sim.seed, sim.duration_s, sim.outlier_rate) == ("flock", 3, 1, 10.0, 0.2)
    assert est.noise.sigma_range_m == 0.1 and ukf.sigma_range_m == 0.1 and est.noise.huber_k == 2.0
    assert est.noise.sigma_bearing_rad == 0.15  # untouched default


def test_expand_is_the_full_product_in_grid_order():
    grid = SweepGrid(("flock", "line"), (3, 5), (1, 2, 3), 10.0, ("isam2",),
                     (("sigma_range_m", (0.1, 0.15)), ("outlier_rate", (0.0, 0.1))))
    specs = grid.expand()
    assert len(specs) == 2 * 2 * 4 * 3
    assert len({s.key for s in specs}) == len(specs)
    assert [s.seed for s in specs[:3]] == [1, 2, 3]
    assert specs[0].scenario == "flock" and specs[-1].scenario == "line" and specs[-1].robots == 5
    assert {s.params for s in specs} == {
        (("outlier_rate", o), ("sigma_range_m", r)) for o in (0.0, 0.1) for r in (0.1, 0.15)}
    # every seed of a cell shares the cell
    assert len({s.cell for s in specs}) == 2 * 2 * 4


def test_expand_rejects_bad_cells_before_running():
    with pytest.raises(InputError, match="fixed_lag_s"):
        SweepGrid(("flock",), (3,), (1,), 10.0, ("isam2",), (("fixed_lag_s", (0.5,)),)).expand()
    with pytest.raises(InputError, match="noise_test"):
        SweepGrid(("noise_test",), (3,), (1,), 10.0, ("isam2",)).expand()
    with pytest.raises(InputError, match="method"):
        SweepGrid(("flock",), (3,), (1,), 10.0, ("kalman",)).expand()
    with pytest.raises(InputError):
        SweepGrid(("flock",), (3,), (1,), 0.0, ("isam2",)).expand()


def test_run_key_is_a_function_of_every_setting():
    a = RunSpec("flock", 5, 1, 60.0, ("ukf", "isam2"), (("sigma_range_m", 0.1),))
    assert a.key == RunSpec("flock", 5, 1, 60, ("ukf", "isam2"), (("sigma_range_m", 0.1),)).key
    assert a.key == RunSpec.from_dict(json.loads(json.dumps(a.to_dict()))).key
    assert RunSpec.from_dict(a.to_dict()) == a
    others = [
        RunSpec("flock", 5, 2, 60.0, ("ukf", "isam2"), (("sigma_range_m", 0.1),)),
        RunSpec("flock", 6, 1, 60.0, ("ukf", "isam2"), (("sigma_range_m", 0.1),)),
        RunSpec("line", 5, 1, 60.0, ("ukf", "isam2"), (("sigma_range_m", 0.1),)),
        RunSpec("flock", 5, 1, 61.0, ("ukf", "isam2"), (("sigma_range_m", 0.1),)),
        RunSpec("flock", 5, 1, 60.0, ("ukf",), (("sigma_range_m", 0.1),)),
        RunSpec("flock", 5, 1, 60.0, ("ukf", "isam2"), (("sigma_range_m", 0.15),)),
        RunSpec("flock", 5, 1, 60.0, ("ukf", "isam2"), ()),
        RunSpec("flock", 5, 1, 60.0, ("ukf", "isam2"), (("sigma_range_m", 0.1),), landmarks=True),
        RunSpec("flock", 5, 1, 60.0, ("ukf", "isam2"), (("sigma_range_m", 0.1),), dt_s=0.5),
    ]
    assert len({a.key, *(o.key for o in others)}) == len(others) + 1
    assert a.key.startswith("flock-r5-s1-")


def test_grid_file_and_overrides(tmp_path):
    p = tmp_path / "grid.toml"
    p.write_text('scenarios = ["flock", "line"]\nrobots = [3, 4]\nseeds = "1-4"\nduration_s = 12\n'
                 'methods = "isam2,batch"\n[params]\nsigma_range_m = [0.1, 0.2]\n"sim.outlier_rate" = 0.05\n')
    g = grid_from_toml(p)
    assert g.scenarios == ("flock", "line") and g.robots == (3, 4) and g.seeds == (1, 2, 3, 4)
    assert g.duration_s == 12.0 and g.methods == ("isam2", "batch")
    assert dict(g.params) == {"sigma_range_m": (0.1, 0.2), "sim.outlier_rate": (0.05,)}
    assert len(g.expand()) == 2 * 2 * 2 * 4
    g2 = grid_from_toml(p, seeds=(9,), robots=None)
    assert g2.seeds == (9,) and g2.robots == (3, 4)
    (tmp_path / "bad.toml").write_text("scenarios = ['flock']\nrobotz = [3]\n")
    with pytest.raises(Exception, match="robotz"):
        grid_from_toml(tmp_path / "bad.toml")
    with pytest.raises(InputError):
        grid_from_toml(tmp_path / "missing.toml")


def _record(seed: int, err: dict[str, float | None], status: dict[str, str] | None = None, params=()) -> dict:
    spec = RunSpec("flock", 4, seed, 10.0, tuple(err), tuple(params))
    methods = {}
    for m, e in err.items():
        methods[m] = {"status": (status or {}).get(m, "ok"), "mean_position_error_m": e,
                      "p95_position_error_m": None if e is None else 2 * e, "runtime_s": 0.5}
    return {"key": spec.key, "spec": spec.to_dict(), "status": "ok", "error": "",
            "summary": {"methods": methods, "detections": {"total": 1}}}


def test_store_round_trip_and_pending(tmp_path):
    store = ResultStore(tmp_path)
    specs = [RunSpec("flock", 4, s, 10.0, ("isam2",)) for s in (1, 2, 3)]
    rec_ok = _record(1, {"isam2": 0.1})
    assert rec_ok["key"] == specs[0].key
    store.save(rec_ok)
    store.save({"key": specs[1].key, "spec": specs[1].to_dict(), "status": "error", "error": "boom", "summary": None})
    store.path(specs[2].key).write_text('{"key": "half-writ')  # a torn file counts as not done
    assert store.load(specs[0].key) == rec_ok
    assert store.load(specs[2].key) is None
    assert [s.seed for s in store.pending(specs)] == [2, 3]
    assert [s.seed for s in store.pending(specs, retry_failed=False)] == [3]
    assert [r["spec"]["seed"] for r in store.records(specs)] == [1, 2]
    assert not list(tmp_path.glob("runs/.*.tmp"))


def test_aggregate_mean_std_and_failure_counts(tmp_path):
    recs = [
        _record(1, {"isam2": 1.0, "ukf": 4.0}),
        _record(2, {"isam2": 2.0, "ukf": None}, {"ukf": "failed"}),
        _record(3, {"isam2": 3.0, "ukf": 6.0}, {"ukf": "diverged"}),
    ]
    bad = RunSpec("flock", 4, 4, 10.0, ("isam2", "ukf"))
    recs.append({"key": bad.key, "spec": bad.to_dict(), "status": "error", "error": "simulator exploded", "summary": None})
    rows = {r["method"]: r for r in aggregate(recs)}
    assert set(rows) == {"isam2", "ukf"}
    i, u = rows["isam2"], rows["ukf"]
    assert (i["runs"], i["ok"], i["diverged"], i["failed"]) == (4, 3, 0, 1)
    assert i["mean_position_error_m_mean"] == pytest.approx(2.0)
    assert i["mean_position_error_m_std"] == pytest.approx(1.0)  # sample std of 1, 2, 3
    assert i["p95_position_error_m_mean"] == pytest.approx(4.0)
    assert (u["ok"], u["diverged"], u["failed"]) == (1, 1, 2)
    assert u["mean_position_error_m_mean"] == pytest.approx(5.0)  # diverged runs still have numbers
    assert u["mean_position_error_m_std"] == pytest.approx(math.sqrt(2.0))
    assert math.isnan(u["nees_mean_mean"])
    assert i["seeds"] == "1 2 3 4"

    paths = write_tables(list(rows.values()), tmp_path)
    with paths["csv"].open() as fh:
        table = list(csv.DictReader(fh))
    assert [t["method"] for t in table] == ["isam2", "ukf"]
    assert float(table[0]["mean_position_error_m_mean"]) == pytest.approx(2.0)
    md = paths["md"].read_text()
    assert "| flock | 4 | defaults | isam2 | 4 | 3 | 0 | 1 | 2.000 ± 1.000 |" in md


def test_aggregate_separates_parameter_points_and_plots(tmp_path):
    recs = []
    rng = np.random.default_rng(3)
    for r in (0.1, 0.2):
        for seed in (1, 2):
            recs.append(_record(seed, {"isam2": float(r + rng.uniform(0, 0.01))}, params=(("sigma_range_m", r),)))
    rows = aggregate(recs)
    assert [(row["sigma_range_m"], row["runs"]) for row in rows] == [(0.1, 2), (0.2, 2)]
    assert rows[0]["params"] == "sigma_range_m=0.1"
    plots = write_plots(rows, tmp_path)
    names = sorted(p.name for p in plots)
    assert names == ["error_flock.png", "error_vs_sigma_range_m.png", "runtime_flock.png"]
    assert all(p.stat().st_size > 1000 for p in plots)


def test_comparable_ignores_timings_only():
    a = _record(1, {"isam2": 0.1})
    b = json.loads(json.dumps(a))
    b["summary"]["methods"]["isam2"]["runtime_s"] = 99.0
    b["wall_time_s"], b["pid"] = 5.0, 1
    assert comparable(a) == comparable(b)
    b["summary"]["methods"]["isam2"]["mean_position_error_m"] = 0.1000001
    assert comparable(a) != comparable(b)


def test_cli_dry_run_merges_grid_file_and_options(tmp_path, capsys):
    from swarm_fg.cli.main import main

    p = tmp_path / "grid.toml"
    p.write_text('scenarios = ["line"]\nrobots = [3]\nseeds = [1, 2]\nduration_s = 5\nmethods = ["isam2"]\n'
                 '[params]\nsigma_range_m = [0.1, 0.2]\n')
    out = tmp_path / "out"
    assert main(["sweep", "--grid", str(p), "--seeds", "4", "--param", "sim.outlier_rate=0,0.1,0.2",
                 "--out", str(out), "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == "6 runs, 6 to do"  # 2 sigma values x 3 outlier rates x seed 4
    assert all(" seed 4 " in line and line.startswith("todo  line-r3-s4-") for line in lines[:-1])
    assert not (out / "runs").exists()  # a dry run writes nothing
    assert main(["sweep", "--grid", str(p), "--param", "nope=1", "--out", str(out), "--dry-run"]) == 2
    assert "nope" in capsys.readouterr().err
