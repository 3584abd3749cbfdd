"""Range power-law calibration: the real calib.csv, exact recovery, pair sweeps, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from swarm_fg.calibration.files import load_calibration_file
from swarm_fg.calibration.range_fit import detect_plateau, fit_power_law, fit_power_law_points
from swarm_fg.calibration.range_sweep import parse_sweep_csv, read_sweep_csv
from swarm_fg.cli.main import main
from swarm_fg.core.errors import CalibrationError, InputError

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "swarm-thesis"
CALIB_CSV = DATA / "calib.csv"
needs_data = pytest.mark.skipif(not CALIB_CSV.exists(), reason="shared swarm-thesis data not present")


@needs_data
def test_real_calib_csv_parsed_with_crlf_header_and_trailing_commas():
    sweep = read_sweep_csv(CALIB_CSV)
    assert sweep.distance_m.size == 65  # README: 65 data rows, the two "," lines skipped
    assert sweep.distance_m[0] == pytest.approx(0.15) and sweep.distance_m[-1] == pytest.approx(1.00)
    assert sweep.magnitude[0] == pytest.approx(1.22) and sweep.magnitude[-1] == pytest.approx(0.1)
    assert sweep.receiver is None and sweep.transmitter is None


@needs_data
def test_real_calib_csv_fit_matches_independent_least_squares_and_readme():
    sweep = read_sweep_csv(CALIB_CSV)
    fit = fit_power_law(sweep.distance_m, sweep.magnitude)
    # Saturation found from the data: the plateau at ~1.22 ends at 22 cm (README), the knee after it.
    assert fit.saturation.plateau_end_m == pytest.approx(0.22)
    assert fit.saturation.plateau_level == pytest.approx(1.22, abs=0.005)
    assert 0.26 <= fit.d_min_m <= 0.33
    assert fit.d_max_m == pytest.approx(1.0)
    # Independent check: numpy.polyfit in log-log on exactly the points the fit used.
    used = sweep.distance_m >= fit.d_min_m - 1e-9
    assert used.sum() == fit.n_points
    slope, intercept = np.polyfit(np.log(sweep.distance_m[used]), np.log(sweep.magnitude[used]), 1)
    assert fit.b == pytest.approx(slope, rel=1e-9)
    assert fit.a == pytest.approx(math.exp(intercept), rel=1e-9)
    # README: m = 583.9 d_cm^-1.877 on the points >= 30 cm; the automatic region is close to it.
    assert fit.b == pytest.approx(-1.877, abs=0.01)  # measured -1.8835 (from 31 cm)
    assert fit.a_cm == pytest.approx(583.9, rel=0.04)  # measured 599.8 (+2.7 %)
    # and on exactly the README's region the plain fit reproduces the README's numbers
    a30, b30 = fit_power_law_points(sweep.distance_m[sweep.distance_m >= 0.30], sweep.magnitude[sweep.distance_m >= 0.30])
    assert b30 == pytest.approx(-1.877, abs=5e-4)
    assert a30 * 100.0 ** (-b30) == pytest.approx(583.9, rel=1e-3)
    assert fit.rms_range_error_m < 0.019  # measured 0.0124 m


def test_exact_power_law_with_plateau_is_recovered_exactly():
    d = np.linspace(0.10, 1.2, 60)
    a, b = 0.12, -1.95
    m = np.minimum(a * d**b, 2.0)  # hard clip: everything below ~0.19 m reads 2.0
    fit = fit_power_law(d, m)
    assert fit.a == pytest.approx(a, rel=1e-10)
    assert fit.b == pytest.approx(b, rel=1e-10)
    d_clip = (2.0 / a) ** (1.0 / b)
    assert fit.saturation.plateau_end_m < d_clip < fit.d_min_m
    assert fit.rms_residual == pytest.approx(0.0, abs=1e-12)
    assert fit.range_m(fit.magnitude(0.5)) == pytest.approx(0.5)
    a_cm, inv_b = fit.firmware_constants
    assert a_cm * 50.0**b == pytest.approx(a * 0.5**b)  # same law with d in cm
    assert inv_b == pytest.approx(1.0 / b)


def test_soft_knee_is_excluded_and_noise_fit_is_unbiased():
    rng = np.random.default_rng(4)
    d = np.linspace(0.15, 1.0, 86)
    a, b = 0.1, -1.9
    clean = a * d**b
    soft = (clean**-6 + 1.2**-6) ** (-1 / 6)  # smooth saturation at 1.2, like the real sensor
    m = soft * np.exp(rng.normal(0.0, 0.01, d.size))
    fit = fit_power_law(d, m)
    assert fit.saturation.n_plateau + fit.saturation.n_knee > 0
    # beyond the knee the compression is below the noise: the law is recovered
    assert fit.b == pytest.approx(b, abs=0.03)  # seeds 0-11: within 0.019
    assert fit.a == pytest.approx(a, rel=0.012)  # seeds 0-11: within 0.8 %
    assert soft[d >= fit.d_min_m].max() / clean[d >= fit.d_min_m].max() > 0.95


def test_plateau_detection_and_fit_errors():
    assert detect_plateau(np.array([0.1, 0.2, 0.3]), np.array([3.0, 1.0, 0.5])) == 0
    assert detect_plateau(np.array([0.1, 0.2, 0.3, 0.4]), np.array([2.0, 1.99, 1.0, 0.5])) == 2
    with pytest.raises(CalibrationError):
        fit_power_law(np.array([0.1, 0.2, 0.3]), np.array([1.0, 0.5, 0.3]))
    with pytest.raises(CalibrationError, match="not below"):
        fit_power_law(np.linspace(0.2, 1, 10), np.linspace(0.1, 1, 10), exclude_saturated=False)


def test_pair_sweep_format_and_units():
    text = "receiver,transmitter,distance_mm,magnitude\r\n3,5,300,1.0\r\n3,6,300,0.5\r\n,,,\r\n"
    s = parse_sweep_csv(text)
    assert s.distance_m.tolist() == [0.3, 0.3]
    assert s.receiver.tolist() == [3, 3] and s.transmitter.tolist() == [5, 6]
    assert set(s.groups()) == {(3, 5), (3, 6)}
    with pytest.raises(InputError, match="unit"):
        parse_sweep_csv("distance,magnitude\n1,2\n")
    assert parse_sweep_csv("distance,magnitude\n1,2\n", distance_unit="m").distance_m.tolist() == [1.0]
    with pytest.raises(InputError, match="header"):
        parse_sweep_csv("a,b\n1,2\n")


def _pair_csv(path: Path, rng: np.random.Generator) -> dict[tuple[int, int], tuple[float, float]]:
    laws = {(3, 5): (0.10, -1.9), (3, 6): (0.08, -1.9), (4, 5): (0.12, -2.0)}
    lines = ["receiver,transmitter,distance_cm,magnitude"]
    for (rx, tx), (a, b) in laws.items():
        for dcm in range(15, 101, 5):
            m = min(a * (dcm / 100) ** b, 2.5) * math.exp(rng.normal(0.0, 0.002))
            lines.append(f"{rx},{tx},{dcm},{m:.6f}")
    path.write_text("\r\n".join(lines) + "\r\n")
    return laws


def test_cli_range_pairs_json_and_toml(tmp_path, capsys):
    rng = np.random.default_rng(7)
    csv_path = tmp_path / "pairs.csv"
    laws = _pair_csv(csv_path, rng)
    out = tmp_path / "cal.toml"
    assert main(["calibrate", "range", str(csv_path), "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert {"A", "B", "d_min_m", "d_max_m", "rms_residual"} <= set(res)
    pairs = {(p["receiver"], p["transmitter"]): p for p in res["pairs"]}
    assert set(pairs) == set(laws)
    for key, (a, b) in laws.items():
        assert pairs[key]["A"] == pytest.approx(a, rel=0.0025)  # seeds 0-7: within 0.16 %
        assert pairs[key]["B"] == pytest.approx(b, abs=0.003)  # seeds 0-7: within 0.0019
    cal = load_calibration_file(out)
    assert set(cal.pairs) == set(laws)
    assert set(cal.robots) == {3, 4}
    assert cal.meta["source"] == str(csv_path) and "date" in cal.meta and "log-log" in cal.meta["method"]


@needs_data
def test_cli_range_real_data_json_and_plot(tmp_path, capsys):
    out, fig = tmp_path / "robot_3.toml", tmp_path / "fit.png"
    assert main(["calibrate", "range", str(CALIB_CSV), "--robot", "3", "--out", str(out), "--plot", str(fig),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["B"] == pytest.approx(-1.877, abs=0.01) and res["d_max_m"] == pytest.approx(1.0)
    assert fig.stat().st_size > 10_000
    cal = load_calibration_file(out)
    assert cal.robot_fields(3) == {"range_a": pytest.approx(res["A"]), "range_b": pytest.approx(res["B"])}
    assert main(["calibrate", "range", str(CALIB_CSV)]) == 0
    text = capsys.readouterr().out
    assert "saturated: plateau" in text and "SensorCalib1" in text
    assert main(["calibrate", "range", str(tmp_path / "missing.csv")]) == 2


@needs_data
def test_shipped_calibration_file_matches_a_fresh_fit():
    shipped = Path(__file__).resolve().parents[1] / "calibration" / "swarm_thesis_calib_csv.toml"
    cal = load_calibration_file(shipped)
    sweep = read_sweep_csv(CALIB_CSV)
    fit = fit_power_law(sweep.distance_m, sweep.magnitude)
    assert cal.default["range_a"] == pytest.approx(fit.a, rel=1e-9)
    assert cal.default["range_b"] == pytest.approx(fit.b, rel=1e-9)
    assert cal.default["d_min_m"] == pytest.approx(fit.d_min_m)


@needs_data
def test_cli_range_push_writes_set_consts_through_a_pty_gateway(tmp_path, capsys):
    import time

    vg = pytest.importorskip("swarm_fg.sim.virtual_gateway")
    from swarm_fg.core.events import Odometry, RobotInfo, RunConfig

    cfg = RunConfig(robots=(RobotInfo(2, beacon_hz=1000.0, bin=0), RobotInfo(3, beacon_hz=1200.0, bin=1)))
    events = [Odometry(0.0, 2, 0.0, 0.0), Odometry(0.0, 3, 0.0, 0.0), Odometry(5.0, 2, 0.0, 0.0)]
    assert main(["calibrate", "range", str(CALIB_CSV), "--push"]) == 2  # needs --port and --robot
    with vg.PtyGateway(cfg, events, "legacy", speed=1.0) as gw:
        gw.start()
        assert main(["calibrate", "range", str(CALIB_CSV), "--robot", "3", "--push", "--port", gw.device_path]) == 0
        assert "pushed SensorCalib1/2 to robot 3" in capsys.readouterr().out
        time.sleep(0.1)
        assert gw.commands_received[-1].name == "set_consts" and gw.commands_received[-1].robot == 3


def test_a_sweep_at_one_distance_or_with_a_flat_law_is_refused():
    import numpy as np

    from swarm_fg.calibration.range_fit import fit_power_law
    from swarm_fg.core.errors import CalibrationError

    with pytest.raises(CalibrationError, match="two or more distances"):
        fit_power_law(np.full(6, 1.2), np.array([0.5, 0.52, 0.49, 0.51, 0.5, 0.5]))
    with pytest.raises(CalibrationError, match="not below"):
        fit_power_law(np.linspace(0.3, 0.7, 9), np.full(9, 0.5), exclude_saturated=False)


def test_robot_flag_must_name_a_receiver_of_the_sweep(tmp_path):
    from swarm_fg.cli.main import main

    csv = tmp_path / "pairs.csv"
    rows = ["receiver,transmitter,distance_cm,magnitude"]
    for rx in (3, 4):
        for d in range(30, 100, 10):
            rows.append(f"{rx},2,{d},{3000.0 * d ** -1.9:.6f}")
    csv.write_text("\n".join(rows) + "\n")
    assert main(["calibrate", "range", str(csv), "--robot", "7", "--out", str(tmp_path / "r.toml")]) == 2
    assert not (tmp_path / "r.toml").exists()
    assert main(["calibrate", "range", str(csv), "--robot", "3", "--out", str(tmp_path / "r.toml")]) == 0


def test_a_pair_too_thin_to_fit_is_named_and_skipped_not_fatal(tmp_path, capsys):
    rng = np.random.default_rng(7)
    csv_path = tmp_path / "pairs.csv"
    laws = _pair_csv(csv_path, rng)
    with csv_path.open("a") as f:
        f.write("4,6,30,0.9\r\n4,6,40,0.5\r\n")  # two rows only
    out = tmp_path / "cal.toml"
    assert main(["calibrate", "range", str(csv_path), "--out", str(out)]) == 0
    assert "skipped pair 4 <- 6" in capsys.readouterr().err
    assert set(load_calibration_file(out).pairs) == set(laws)
    thin = tmp_path / "thin.csv"
    thin.write_text("receiver,transmitter,distance_cm,magnitude\r\n" + "\r\n".join(
        [line for line in csv_path.read_text().splitlines()[1:] if not line.startswith("4,")] + ["4,6,30,0.9"]) + "\r\n")
    assert main(["calibrate", "range", str(thin), "--robot", "4", "--out", str(tmp_path / "r4.toml")]) != 0
    assert "--robot 4: receiver 4" in capsys.readouterr().err


def test_a_unit_that_contradicts_the_header_is_refused_and_a_poor_fit_is_reported(tmp_path, capsys):
    with pytest.raises(InputError, match="contradicts"):
        parse_sweep_csv("Dist (cm),magnitude\n30,2\n", distance_unit="m")
    rng = np.random.default_rng(3)
    noisy = tmp_path / "noisy.csv"
    rows = [f"{d},{0.1 * (d / 100) ** -1.9 * math.exp(rng.normal(0, 0.8)):.5f}" for d in range(15, 101, 3)]
    noisy.write_text("distance_cm,magnitude\n" + "\n".join(rows) + "\n")
    assert main(["calibrate", "range", str(noisy)]) == 0
    assert "warning: a poor fit" in capsys.readouterr().err
    clean = tmp_path / "clean.csv"
    rows = [f"{d},{0.1 * (d / 100) ** -1.9 * math.exp(rng.normal(0, 0.02)):.5f}" for d in range(15, 101, 3)]
    clean.write_text("distance_cm,magnitude\n" + "\n".join(rows) + "\n")
    assert main(["calibrate", "range", str(clean)]) == 0
    assert "poor fit" not in capsys.readouterr().err
