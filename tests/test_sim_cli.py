"""``swarm-fg simulate`` smoke tests: a log that reads back, raw gateway bytes, one-line errors."""

from __future__ import annotations

import dataclasses
import importlib.util
import math

import pytest

from swarm_fg.cli.main import main
from swarm_fg.io.log import read_log


def test_simulate_writes_a_log_and_a_summary(tmp_path, capsys):
    out = tmp_path / "run.mcap"
    rc = main(["simulate", "--scenario", "flock", "--robots", "3", "--duration", "4", "--seed", "1",
               "--out", str(out), "--no-progress"])
    assert rc == 0
    line = capsys.readouterr().out
    assert "3 robots" in line and "detections" in line and "outlier share" in line
    log = read_log(out)
    assert log.config.source == "sim" and log.config.scenario == "flock" and log.config.seed == 1
    assert set(log.config.robot_ids) == {o.robot for o in log.odometry} == {g.robot for g in log.ground_truth}
    assert log.scans and all(s.t_start <= d.t <= s.t for s in log.scans for d in s.detections)


def test_noise_free_options_reach_the_simulator(tmp_path):
    out = tmp_path / "exact.mcap"
    assert main(["simulate", "--scenario", "static", "--robots", "3", "--duration", "3", "--noise-free",
                 "--bins", "2", "--out", str(out), "--no-progress"]) == 0
    log = read_log(out)
    assert log.config.params["noise"] is False and log.config.params["n_bins"] == 2
    # bins 0, 1, 0: only the robot alone on bin 1 keeps its identity
    assert {d.target for s in log.scans for d in s.detections} <= {None, 3}


@pytest.mark.skipif(importlib.util.find_spec("swarm_fg.sim.virtual_gateway") is None, reason="virtual gateway not built")
@pytest.mark.parametrize("protocol", ["legacy", "v2"])
def test_raw_out_writes_gateway_bytes(tmp_path, protocol):
    out, raw = tmp_path / "run.mcap", tmp_path / "raw.bin"
    assert main(["simulate", "--scenario", "static", "--robots", "2", "--duration", "3", "--out", str(out),
                 "--raw-out", str(raw), "--protocol", protocol, "--no-progress"]) == 0
    data = raw.read_bytes()
    assert len(data) > 50
    log = read_log(out)
    assert b"".join(r.data for r in log.raw_serial if r.direction == "rx") == data


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--scenario", "swirl"], "valid scenarios: static, line"),
        (["--robots", "0"], "--robots: must be 1..1000"),
        (["--duration", "0"], "--duration: must be positive"),
        (["--outlier-rate", "2"], "--outlier-rate: must be >= 0 and <= 1"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(tmp_path, capsys, argv, message):
    rc = main(["simulate", "--out", str(tmp_path / "x.mcap"), "--no-progress", *argv])
    err = capsys.readouterr().err
    assert rc != 0
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists()


def _flat(value):
    """Every scalar of an event (or a sequence of them), in field order, for a tolerant comparison."""
    if dataclasses.is_dataclass(value):
        for f in dataclasses.fields(value):
            yield from _flat(getattr(value, f.name))
    elif isinstance(value, (tuple, list)):
        yield type(value).__name__, len(value)
        for item in value:
            yield from _flat(item)
    elif isinstance(value, dict):
        yield "dict", sorted(value)
        for key in sorted(value):
            yield from _flat(value[key])
    else:
        yield value


def _same_events(recorded, fresh) -> list[str]:
    """Where two event lists differ: types, ids, counts and None exactly; floats to 1e-9 relative.

    The simulator's floats go through libm and numpy's SIMD kernels (sin, cos, pow, exp), whose
    last bit differs between CPUs and library builds: the shipped log, made on one machine, and a
    fresh run on another differ by about one ulp (4e-16 relative measured between two machines).
    1e-9 leaves room for a few operations' worth of such rounding, and is far below any change a
    real simulator edit makes (the smallest, a stepper-quantisation fix, moved values by ~1e-3).
    """
    a, b = list(_flat(recorded)), list(_flat(fresh))
    if len(a) != len(b):
        return [f"{len(a)} values recorded, {len(b)} simulated"]
    diffs = []
    for i, (x, y) in enumerate(zip(a, b)):
        if isinstance(x, float) and isinstance(y, float):
            if not math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12):
                diffs.append(f"value {i}: {x!r} != {y!r}")
        elif x != y or type(x) is not type(y):
            diffs.append(f"value {i}: {x!r} != {y!r}")
    return diffs


def test_shipped_demo_log_is_what_the_simulator_makes():
    """data/demo_flock.mcap holds what the simulator makes now, to float rounding (see _same_events)."""
    import sys
    from pathlib import Path

    from swarm_fg.core.events import GroundTruth, Odometry, Scan

    data = Path(__file__).resolve().parents[1] / "data"
    sys.path.insert(0, str(data))
    try:
        import make_demo
    finally:
        sys.path.pop(0)
    from swarm_fg.sim import simulate

    result = simulate(make_demo.DEMOS["demo_flock.mcap"])
    log = read_log(data / "demo_flock.mcap")
    for kind, recorded in ((Scan, log.scans), (Odometry, log.odometry), (GroundTruth, log.ground_truth)):
        assert recorded, f"the demo log holds no {kind.__name__} events"
        diffs = _same_events(recorded, [e for e in result.events if isinstance(e, kind)])
        assert not diffs, f"{kind.__name__}: {len(diffs)} differences, first {diffs[:3]}; run `python data/make_demo.py`"
    config_diffs = _same_events([log.config], [result.config])
    assert not config_diffs, f"run config: {config_diffs[:3]}"


@pytest.mark.skipif(importlib.util.find_spec("swarm_fg.io.serial_transport") is None, reason="no registry writer")
def test_registry_out_is_what_the_host_needs(tmp_path):
    from swarm_fg.io.serial_transport import load_registry

    out, reg = tmp_path / "run.mcap", tmp_path / "robots.toml"
    assert main(["simulate", "--scenario", "static", "--robots", "3", "--duration", "2", "--bins", "2",
                 "--out", str(out), "--registry-out", str(reg), "--no-progress"]) == 0
    host = load_registry(reg)
    sim = read_log(out).config
    assert [(r.id, r.bin) for r in host.robots] == [(r.id, r.bin) for r in sim.robots]
    assert [r.range_a for r in host.robots] == pytest.approx([r.range_a for r in sim.robots])
