"""A small synthetic MRCLAM run folder (same file layout, CRLF, headers) for importer tests."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

EPOCH = 1248444175.103
ROBOT_BARCODES = {1: 5, 2: 14, 3: 41, 4: 32, 5: 23}
LANDMARK_BARCODES = {6: 63, 7: 81, 8: 7, 9: 70}
LANDMARKS = {6: (3.0, 0.0), 7: (0.0, 3.0), 8: (-3.0, 0.0), 9: (0.0, -3.0)}
HEADER = "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\r\n# synthetic\r\n# {what}\r\n# {cols}\r\n"
SHARED_MRCLAM = Path(__file__).resolve().parents[2] / "shared" / "data" / "mrclam" / "MRCLAM_Dataset6"


def _write(path: Path, what: str, cols: str, rows: list[str]) -> None:
    path.write_bytes((HEADER.format(what=what, cols=cols) + "".join(r + " \r\n" for r in rows)).encode())


def truth_pose(k: int, t: float) -> tuple[float, float, float]:
    """Closed-form pose of synthetic robot k at run time t (s): a circle of radius 1 m about (0, 0)."""
    phase = 2 * math.pi * k / 5 + 0.1 * t
    return math.cos(phase), math.sin(phase), math.remainder(phase + math.pi / 2, 2 * math.pi)


def write_run(folder: Path, duration_s: float = 20.0, meas_noise: tuple[float, float, float] | None = None,
              seed: int = 0, n_meas_per_s: float = 4.0) -> Path:
    """Write a synthetic run; robots drive a 1 m circle at 0.1 rad/s (v = 0.1 m/s, omega = 0.1 rad/s).

    Odometry at 10 Hz from t = 1 s to duration - 1 s, truth at 50 Hz over [0, duration), measurements
    to every landmark in front (|bearing| < 0.6) from t = 2 s at ``n_meas_per_s``; ``meas_noise`` =
    (sigma_range_a_m, sigma_range_b, sigma_bearing_rad) adds Gaussian noise (range sigma = a + b * r).
    """
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    _write(folder / "Barcodes.dat", "Barcode Data Fomat:", "Subject #    Barcode #",
           [f"  {s} \t  {c}" for s, c in {**ROBOT_BARCODES, **LANDMARK_BARCODES}.items()])
    _write(folder / "Landmark_Groundtruth.dat", "Landmark Groundtruth Data Fomat:", "Subject # x y sx sy",
           [f"  {s} \t {x:.8f} \t {y:.8f} \t 0.00004000 \t 0.00020000" for s, (x, y) in LANDMARKS.items()])
    for k in ROBOT_BARCODES:
        odo = [f"{EPOCH + t:.3f} \t  0.100 \t  0.100" for t in np.arange(1.0, duration_s - 1.0 + 1e-9, 0.1)]
        _write(folder / f"Robot{k}_Odometry.dat", "Odometry Data Fomat:", "Time [s] v w", odo)
        gt = []
        for t in np.arange(0.0, duration_s - 1e-9, 0.02):
            x, y, th = truth_pose(k, t)
            gt.append(f"{EPOCH + t:.3f} \t {x:.8f} \t {y:.8f} \t {th:.8f}")
        _write(folder / f"Robot{k}_Groundtruth.dat", "Robot Groundtruth Data Fomat:", "Time x y theta", gt)
        meas = []
        for t in np.arange(2.0, duration_s - 1.5, 1.0 / n_meas_per_s):
            t = round(float(t), 3)
            x, y, th = truth_pose(k, t)
            for s, (lx, ly) in LANDMARKS.items():
                r = math.hypot(lx - x, ly - y)
                b = math.remainder(math.atan2(ly - y, lx - x) - th, 2 * math.pi)
                if abs(b) >= 0.6:
                    continue
                if meas_noise is not None:
                    a_r, b_r, s_b = meas_noise
                    r += rng.normal(0.0, a_r + b_r * r)
                    b += rng.normal(0.0, s_b)
                meas.append(f"{EPOCH + t:.3f} \t  {LANDMARK_BARCODES[s]} \t  {r:.6f} \t {b:.6f}")
        _write(folder / f"Robot{k}_Measurement.dat", "Measurement Data Fomat:", "Time Subject# range bearing", meas)
    return folder


def append_lines(path: Path, lines: list[str]) -> None:
    """Append CRLF lines to a fixture file."""
    with open(path, "ab") as f:
        for line in lines:
            f.write((line + "\r\n").encode())
