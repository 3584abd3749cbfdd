"""MRCLAM importer: synthetic runs with known answers, malformed copies, and dataset 6 in place."""

from __future__ import annotations

import math
from collections import Counter

import pytest

from _mrclam_synth import EPOCH, LANDMARK_BARCODES, LANDMARKS, ROBOT_BARCODES, SHARED_MRCLAM, append_lines, truth_pose, write_run
from swarm_fg.core.errors import InputError
from swarm_fg.core.events import GroundTruth, Odometry, Scan
from swarm_fg.calibration.sensor_fit import fit_sensor_model
from swarm_fg.io.mrclam import MRCLAM_ESTIMATOR_DEFAULTS, import_mrclam


def _split(events):
    odo = [e for e in events if isinstance(e, Odometry)]
    scans = [e for e in events if isinstance(e, Scan)]
    gt = [e for e in events if isinstance(e, GroundTruth)]
    return odo, scans, gt


# ----------------------------------------------------------------- synthetic runs (known answers)


def test_synthetic_run_imports_exactly(tmp_path):
    folder = write_run(tmp_path / "run")
    config, events, stats = import_mrclam(folder)
    odo, scans, gt = _split(events)
    assert config.robot_ids == (1, 2, 3, 4, 5)
    assert all(r.bin is None and r.wheel_base_m == pytest.approx(0.26) for r in config.robots)
    assert {lm.id: (lm.x_m, lm.y_m) for lm in config.landmarks} == LANDMARKS
    assert all(lm.sigma_m == pytest.approx(2e-4) for lm in config.landmarks)
    assert config.params["epoch_unix_s"] == pytest.approx(EPOCH)
    assert config.params["barcodes"] == {str(s): c for s, c in {**ROBOT_BARCODES, **LANDMARK_BARCODES}.items()}
    assert config.params["estimator_defaults"] == MRCLAM_ESTIMATOR_DEFAULTS
    # time-ordered, starting at the first row (truth at t = 0), ms-exact after the shift
    ts = [e.t for e in events]
    assert ts == sorted(ts) and ts[0] == 0.0
    assert all(abs(t * 1000 - round(t * 1000)) < 1e-6 for t in ts)
    # odometry: 10 Hz from 1 s to 19 s for 5 robots
    assert len(odo) == 5 * 181 and odo[0].t == 1.0 and odo[0].v_mps == 0.1 and odo[0].omega_radps == 0.1
    assert odo[0].v_left_mps is None
    # truth equals the closed form, headings wrapped to (-pi, pi]
    for g in gt[::97]:
        x, y, th = truth_pose(g.robot, g.t)
        assert (g.x_m, g.y_m) == pytest.approx((x, y), abs=1e-7)
        assert g.theta_rad == pytest.approx(th, abs=1e-7) and -math.pi < g.theta_rad <= math.pi
    # one scan per (robot, time), detections carry that time; landmark ids are subject ids
    keys = [(s.robot, s.t) for s in scans]
    assert len(keys) == len(set(keys))
    for s in scans:
        x, y, th = truth_pose(s.robot, s.t)
        for d in s.detections:
            assert d.t == s.t and d.bin is None and d.target in LANDMARKS
            lx, ly = LANDMARKS[d.target]
            assert d.range_m == pytest.approx(math.hypot(lx - x, ly - y), abs=1e-5)
            assert d.bearing_rad == pytest.approx(math.remainder(math.atan2(ly - y, lx - x) - th, 2 * math.pi), abs=1e-5)
    assert stats.landmark_detections == sum(len(s.detections) for s in scans) > 0
    assert stats.misread_barcodes == stats.skipped_lines.get("Robot1_Odometry.dat", 0) == 0


def test_window_is_shifted_and_holds_the_twist_in_force(tmp_path):
    folder = write_run(tmp_path / "run")
    config, events, _ = import_mrclam(folder, start_s=5.05, duration_s=4.0)
    odo, scans, gt = _split(events)
    assert config.params["window_start_s"] == pytest.approx(5.05)
    assert config.params["epoch_unix_s"] == pytest.approx(EPOCH + 5.05)
    assert config.duration_s == pytest.approx(4.0)
    assert all(0.0 <= e.t < 4.0 for e in events)
    # 5.0 s was the last odometry row before the window: its twist holds from t = 0
    first = {r: min(e.t for e in odo if e.robot == r) for r in config.robot_ids}
    assert first == {r: 0.0 for r in config.robot_ids}
    assert sum(1 for e in odo if e.t == 0.0) == 5
    g = next(e for e in gt if e.robot == 2)
    assert (g.x_m, g.y_m) == pytest.approx(truth_pose(2, g.t + 5.05)[:2], abs=1e-7)
    with pytest.raises(InputError, match="holds no data"):
        import_mrclam(folder, start_s=100.0, duration_s=5.0)
    with pytest.raises(InputError, match="duration"):
        import_mrclam(folder, duration_s=-1.0)
    for bad in ({"start_s": math.nan}, {"start_s": math.inf}, {"duration_s": math.nan}):
        with pytest.raises(InputError, match="start|duration"):
            import_mrclam(folder, **bad)


def test_a_window_past_the_runs_end_lasts_to_its_last_row(tmp_path):
    folder = write_run(tmp_path / "run")
    whole, _, _ = import_mrclam(folder)
    config, events, _ = import_mrclam(folder, start_s=whole.duration_s - 1.0, duration_s=5.0)
    assert config.duration_s == pytest.approx(max(e.t for e in events)) and config.duration_s <= 1.0


def test_measurements_without_odometry_are_dropped_and_counted(tmp_path):
    folder = write_run(tmp_path / "run")
    # robot 3 sees robot 2 before anyone has odometry, during, and after robot 3's last sample (19 s)
    append_lines(folder / "Robot3_Measurement.dat", [
        f"{EPOCH + 0.5:.3f} \t 14 \t 1.0 \t 0.1",
        f"{EPOCH + 10.0:.3f} \t 14 \t 1.0 \t 0.1",
        f"{EPOCH + 19.5:.3f} \t 14 \t 1.0 \t 0.1",
        f"{EPOCH + 10.0:.3f} \t 41 \t 0.3 \t 0.0",  # its own barcode: kept, counted
    ])
    _, events, stats = import_mrclam(folder)
    assert stats.before_odometry == 1 and stats.after_odometry == 1
    assert stats.robot_detections == 2 and stats.self_detections == 1
    scan = next(e for e in events if isinstance(e, Scan) and e.robot == 3 and e.t == 10.0)
    assert sorted(d.target for d in scan.detections if d.target in ROBOT_BARCODES) == [2, 3]


def test_odometry_duplicates_keep_the_last_row_and_unsorted_rows_are_sorted(tmp_path):
    folder = write_run(tmp_path / "run")
    append_lines(folder / "Robot1_Odometry.dat", [f"{EPOCH + 5.0:.3f} \t 0.2 \t -0.3", f"{EPOCH + 5.05:.3f} \t 0.0 \t 0.0"])
    _, events, stats = import_mrclam(folder)
    odo = [e for e in events if isinstance(e, Odometry) and e.robot == 1]
    assert stats.odometry_duplicate_times == 1 and stats.odometry_out_of_order == 1
    assert [e.t for e in odo] == sorted(e.t for e in odo)
    at5 = [e for e in odo if e.t == 5.0]
    assert len(at5) == 1 and (at5[0].v_mps, at5[0].omega_radps) == (0.2, -0.3)
    assert any(e.t == 5.05 and e.v_mps == 0.0 for e in odo)


# ----------------------------------------------------------------- malformed copies


def test_missing_file_is_a_one_line_error_naming_it(tmp_path):
    folder = write_run(tmp_path / "run")
    (folder / "Robot4_Odometry.dat").unlink()
    with pytest.raises(InputError, match=r"misses Robot4_Odometry\.dat$") as exc:
        import_mrclam(folder)
    assert "\n" not in str(exc.value)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="is not an MRCLAM run"):
        import_mrclam(empty)
    with pytest.raises(InputError, match="no such folder"):
        import_mrclam(tmp_path / "nowhere")


def test_garbage_lines_are_skipped_and_counted_with_file_and_line(tmp_path):
    folder = write_run(tmp_path / "run")
    path = folder / "Robot2_Measurement.dat"
    n_lines = len(path.read_bytes().splitlines())
    append_lines(path, ["1248444190.000 \t 14 \t oops \t 0.1", "1248444191.000 14", "nan nan nan nan"])
    _, clean_events, _ = import_mrclam(write_run(tmp_path / "clean"))
    _, events, stats = import_mrclam(folder)
    assert stats.skipped_lines == {"Robot2_Measurement.dat": 3}
    assert stats.bad_lines[0].startswith(f"Robot2_Measurement.dat:{n_lines + 1}: ")
    assert len(events) == len(clean_events)


def test_unknown_barcode_is_dropped_and_counted(tmp_path):
    folder = write_run(tmp_path / "run")
    append_lines(folder / "Robot5_Measurement.dat", [f"{EPOCH + 6.0:.3f} \t 99 \t 2.0 \t 0.0"] * 2
                 + [f"{EPOCH + 6.0:.3f} \t 14 \t 2.0 \t 0.0"])
    _, events, stats = import_mrclam(folder)
    assert stats.misread_barcodes == 2 and stats.misread_by_barcode == {99: 2}
    dets = [d for e in events if isinstance(e, Scan) and e.robot == 5 for d in e.detections if d.t == 6.0]
    assert [d.target for d in dets if d.target in ROBOT_BARCODES] == [2]
    assert all(d.target is not None for d in dets)


def test_barcodes_without_a_robot_is_an_error(tmp_path):
    folder = write_run(tmp_path / "run")
    data = (folder / "Barcodes.dat").read_bytes()
    assert b"  3 \t  41 \r\n" in data
    (folder / "Barcodes.dat").write_bytes(data.replace(b"  3 \t  41 \r\n", b""))
    with pytest.raises(InputError, match=r"robot subject\(s\) \[3\]"):
        import_mrclam(folder)


# ----------------------------------------------------------------- sensor model fit


def test_sensor_fit_recovers_range_dependent_noise(tmp_path):
    folder = write_run(tmp_path / "run", duration_s=200.0, meas_noise=(0.03, 0.02, 0.01), n_meas_per_s=8.0)
    config, events, _ = import_mrclam(folder)
    fit = fit_sensor_model(config, events, 0.0, 200.0)
    assert fit.n > 2000
    # noise seeds 0-5 (6,004 detections each): bearing sigma within 1.1 %, range sigma at 2.5 and
    # 3.5 m within 4.0 %, range bias within 0.0018 m, bearing bias within 0.00014 rad
    assert fit.sigma_bearing_rad == pytest.approx(0.01, rel=0.02)
    for r in (2.5, 3.5):  # the ranges the synthetic landmarks are seen at
        assert fit.sigma_range_m + fit.sigma_range_per_m * r == pytest.approx(0.03 + 0.02 * r, rel=0.06)
    assert abs(fit.range_bias_m) < 0.003 and abs(fit.bearing_bias_rad) < 0.00025
    with pytest.raises(InputError, match="need at least 20"):
        fit_sensor_model(config, events, 0.0, 2.1)


def test_sensor_fit_leaves_out_detections_inside_a_truth_gap(tmp_path):
    """Vicon truth of robot 1 missing for 30 s (3 rad of its circle): the fit uses no detection
    inside the gap, where interpolated truth would be wrong by up to 1 m, and recovers the noise."""
    folder = write_run(tmp_path / "run", duration_s=120.0, meas_noise=(0.03, 0.02, 0.01), n_meas_per_s=8.0)
    path = folder / "Robot1_Groundtruth.dat"
    lines = path.read_bytes().split(b"\r\n")
    path.write_bytes(b"\r\n".join(ln for ln in lines if ln.startswith(b"#") or not ln.strip()
                                   or not 40.0 <= float(ln.split()[0]) - EPOCH < 70.0))
    config, events, _ = import_mrclam(folder)
    (ga, gb), = config.params["truth_gaps_s"]["1"]
    assert ga == pytest.approx(39.98) and gb == pytest.approx(70.0)
    dets = [(s.robot, d.t) for s in events if isinstance(s, Scan) for d in s.detections]
    inside = sum(1 for r, t in dets if r == 1 and ga < t < gb)
    assert inside > 50
    fit = fit_sensor_model(config, events, 0.0, 120.0)
    assert fit.n == len(dets) - inside
    # seeds 0-3: bearing sigma 0.0098-0.0100 rad, no outliers (with the gap used: 0.0076-0.0079
    # rad, the wrong truth taken as a heavy tail, 4 % outliers)
    assert fit.sigma_bearing_rad == pytest.approx(0.01, rel=0.035)
    assert fit.outlier_fraction < 0.005


# ----------------------------------------------------------------- dataset 6 in place

needs_data = pytest.mark.skipif(not (SHARED_MRCLAM / "Barcodes.dat").is_file(), reason="MRCLAM dataset 6 not present")

#: README table: ground-truth, odometry and measurement rows per robot
README_ROWS = {1: (49241, 61785, 1942), 2: (59705, 65005, 4031), 3: (56977, 61158, 5627),
               4: (61714, 52916, 2399), 5: (57467, 60567, 5378)}


@pytest.fixture(scope="module")
def dataset6():
    return import_mrclam(SHARED_MRCLAM)


@needs_data
def test_dataset6_counts_match_the_readme(dataset6):
    config, events, stats = dataset6
    odo, scans, gt = _split(events)
    for k, (n_gt, n_odo, n_meas) in README_ROWS.items():
        assert stats.rows[f"Robot{k}_Groundtruth.dat"] == n_gt
        assert stats.rows[f"Robot{k}_Odometry.dat"] == n_odo
        assert stats.rows[f"Robot{k}_Measurement.dat"] == n_meas
    assert not stats.skipped_lines
    assert len(gt) == sum(v[0] for v in README_ROWS.values()) - stats.truth_duplicate_times
    assert len(odo) == sum(v[1] for v in README_ROWS.values()) - stats.odometry_duplicate_times
    # every measurement row is a kept detection or a counted drop
    dropped = (stats.misread_barcodes + stats.unknown_subjects + stats.invalid_measurements + stats.before_odometry
               + stats.after_odometry + stats.target_without_odometry)
    assert stats.robot_detections + stats.landmark_detections + dropped == sum(v[2] for v in README_ROWS.values())
    assert stats.landmark_detections == 15383
    assert stats.robot_detections == 3981
    # 6 misread barcodes (43 once, 34 twice, 50 three times), 7 detections of a robot before its first odometry
    assert stats.misread_by_barcode == {43: 1, 34: 2, 50: 3}
    assert stats.target_without_odometry == 7 and dropped == 13
    assert stats.odometry_duplicate_times == 23 and stats.odometry_out_of_order == 0
    assert Counter(type(e) for e in events)[Scan] == stats.scans


@needs_data
def test_dataset6_landmarks_barcodes_and_early_truth_end(dataset6):
    config, events, stats = dataset6
    assert len(config.landmarks) == 15 and {lm.id for lm in config.landmarks} == set(range(6, 21))
    assert all(lm.sigma_m < 1e-3 for lm in config.landmarks)
    assert [config.params["barcodes"][str(k)] for k in range(1, 6)] == [5, 14, 41, 32, 23]
    assert config.duration_s == pytest.approx(900.0, abs=1.0)
    end1 = max(e.t for e in events if isinstance(e, GroundTruth) and e.robot == 1)
    assert 771.0 < end1 < 773.0 and config.params["truth_span_s"]["1"][1] == end1
    assert all(config.params["truth_span_s"][str(k)][1] > 899.0 for k in range(2, 6))
    last_meas1 = max(e.t for e in events if isinstance(e, Scan) and e.robot == 1)
    assert 750.0 < last_meas1 < 753.0
    # raw cross-check of one line: Robot3's first measurement row
    first = next(line for line in (SHARED_MRCLAM / "Robot3_Measurement.dat").read_text().splitlines()
                 if not line.startswith("#")).split()
    barcode_to_subject = {v: int(k) for k, v in config.params["barcodes"].items()}
    t0 = round(float(first[0]) - config.params["epoch_unix_s"], 3)
    scan = next(e for e in events if isinstance(e, Scan) and e.robot == 3)
    assert scan.t == pytest.approx(t0, abs=1e-9)
    d = scan.detections[0]
    assert (d.target, d.range_m, d.bearing_rad) == (barcode_to_subject[int(first[1])], float(first[2]), float(first[3]))
    dets = [d for e in events if isinstance(e, Scan) for d in e.detections]
    assert max(abs(d.bearing_rad) for d in dets) < 0.7
    assert 0.5 < min(d.range_m for d in dets) and max(d.range_m for d in dets) < 9.0


@needs_data
def test_dataset6_defaults_match_the_calibration_window(dataset6):
    """The documented defaults are what fit_sensor_model gives on the calibration window (0-120 s),
    rounded, and the fit itself gives docs/mrclam.md's figures (1,696 detections)."""
    config, events, _ = dataset6
    fit = fit_sensor_model(config, events, 0.0, 120.0)
    d = MRCLAM_ESTIMATOR_DEFAULTS
    for r in (1.5, 3.0, 6.0):  # the rounded defaults are 3.7-4.8 % below the fit at these ranges
        assert d["sigma_range_m"] + d["sigma_range_per_m"] * r == pytest.approx(
            fit.sigma_range_m + fit.sigma_range_per_m * r, rel=0.07)
    assert d["sigma_bearing_rad"] >= fit.sigma_bearing_rad
    # the maximum-likelihood fit (BFGS; tolerances for the optimiser, not the data): measured
    # 0.0324 + 0.0309 r, bearing 0.00564 rad, nu 20.3 / 1.83, range bias -0.0253 m, 6.0 % outliers
    assert fit.n == 1696
    assert fit.sigma_range_m == pytest.approx(0.0324, rel=0.02)
    assert fit.sigma_range_per_m == pytest.approx(0.0309, rel=0.02)
    assert fit.sigma_bearing_rad == pytest.approx(0.00564, rel=0.02)
    assert fit.nu_bearing == pytest.approx(1.83, rel=0.05)
    assert fit.range_bias_m == pytest.approx(-0.0253, abs=0.001)
    assert fit.outlier_fraction == pytest.approx(0.0596, abs=0.003)  # heavy tails: a robust kernel is needed
    assert d["robust"] in ("cauchy", "huber")
