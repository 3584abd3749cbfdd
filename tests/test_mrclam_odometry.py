"""Dataset 6's imported odometry against its Vicon truth: one time base, v and omega in their places.

The estimators' accuracy barely moves when the odometry is mis-timed by a few tenths of a second
(the Creates' odometry leads the motion by ~0.17 s in the raw files; 0.2 s either way changes the
300-420 s window's errors by 1-4 %), so the importer's timing is checked here directly: the lag
at which the odometry's yaw rate best matches the truth's heading rate, and the odometry
integrated over 2 s chords against the truth's relative motion. Window 300-360 s (cheap: the
files are read once, ~0.6 s).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from _mrclam_synth import SHARED_MRCLAM
from swarm_fg.io.mrclam import import_mrclam_run

WINDOW = (300.0, 60.0)
LAGS_S = np.round(np.arange(-0.5, 0.501, 0.02), 2)
CHORD_S = 2.0
STEP_S = 0.005


@pytest.fixture(scope="module")
def streams():
    """Per robot: odometry columns (t, v, omega) and truth (t, x, y, unwrapped theta), window time."""
    run, _ = import_mrclam_run(SHARED_MRCLAM, *WINDOW)
    odo = run.odometry_by_robot()
    tc = run.ground_truth.columns
    truth = {}
    for k in run.config.robot_ids:
        sel = tc["robot"] == k
        truth[k] = (tc["t"][sel], tc["x_m"][sel], tc["y_m"][sel], np.unwrap(tc["theta_rad"][sel]))
    return odo, truth


def _held(t_odo: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the odometry row in force (zero-order hold) at each time of ``t``."""
    return np.clip(np.searchsorted(t_odo, t, side="right") - 1, 0, len(t_odo) - 1)


def test_odometry_yaw_rate_matches_the_truth_at_the_datasets_own_lag(streams):
    """Pooled over the five robots, the odometry's yaw rate matches the truth's heading rate best
    when the odometry is delayed by 0.16 s (measured on 300-360 s; 0.16-0.18 s on every other
    60-120 s window of the run): the importer keeps the two streams on the run's one clock.
    A shift of the odometry by 0.1 s or more moves this lag out of the band."""
    odo, truth = streams
    cost = np.zeros(len(LAGS_S))
    n = 0
    for k, (tt, _, _, th) in truth.items():
        g = np.arange(tt[0] + 0.6, tt[-1] - 0.6, 0.05)
        rate = np.gradient(np.interp(g, tt, th), g)
        t_odo, _, w = odo[k]
        for j, lag in enumerate(LAGS_S):
            cost[j] += np.sum((w[_held(t_odo, g - lag)] - rate) ** 2)
        n += len(g)
    rms = np.sqrt(cost / n)
    best = float(LAGS_S[np.argmin(rms)])
    assert 0.12 <= best <= 0.22, best  # measured 0.16 s
    assert rms.min() < 0.12, rms.min()  # measured 0.0785 rad/s (omega negated: 0.24)


def test_odometry_integrated_over_chords_follows_the_truth(streams):
    """The odometry (v forward, omega CCW) integrated over 2 s chords, every 1 s, against the
    truth's motion in the robot's frame at the chord's start: translation and heading change
    agree to what the Creates' biased odometry gives (v and omega swapped: 0.21 m; omega
    negated: 0.41 rad)."""
    odo, truth = streams
    err_xy, err_th = [], []
    for k, (tt, x, y, th) in truth.items():
        t_odo, v, w = odo[k]
        fine = np.arange(tt[0], tt[-1], STEP_S)
        held = _held(t_odo, fine)
        for a in np.arange(tt[0] + 1.0, tt[-1] - CHORD_S - 1.0, 1.0):
            m = (fine >= a) & (fine < a + CHORD_S)
            vi, wi = v[held[m]], w[held[m]]
            h = np.concatenate([[0.0], np.cumsum(wi * STEP_S)])
            dx, dy = np.sum(vi * np.cos(h[:-1])) * STEP_S, np.sum(vi * np.sin(h[:-1])) * STEP_S
            xa, ya, ta = (float(np.interp(a, tt, c)) for c in (x, y, th))
            xb, yb, tb = (float(np.interp(a + CHORD_S, tt, c)) for c in (x, y, th))
            c, s = math.cos(ta), math.sin(ta)
            ex, ey = c * (xb - xa) + s * (yb - ya), -s * (xb - xa) + c * (yb - ya)
            err_xy.append(math.hypot(dx - ex, dy - ey))
            err_th.append(h[-1] - (tb - ta))
    assert len(err_xy) > 250
    rms_xy = math.sqrt(float(np.mean(np.square(err_xy))))
    rms_th = math.sqrt(float(np.mean(np.square(err_th))))
    assert rms_xy < 0.028, rms_xy  # measured 0.0186 m (60 s windows elsewhere in the run: 0.020-0.021)
    assert rms_th < 0.075, rms_th  # measured 0.0487 rad (elsewhere: 0.043-0.051)
