"""The paper's UKF as the code runs it: its constants, and one predict and one update step by hand.

The constants are Miller & Wallace's ("Kalman Filtering" and the noise discussion before it,
shared/reference/paper-miller-wallace.tex): Merwe sigma points n = 3, alpha = 1e-5, beta = 2,
kappa = 3 - n = 0; Q = diag(sigma_x^2, sigma_y^2, sigma_theta^2) per 1/30 s step with
sigma_x = sigma_y = 0.1 cm, sigma_theta = 0.03 rad; R = diag(sigma_dist^2, sigma_angle^2, ...)
with sigma_dist = 15 cm, sigma_angle = 0.15 rad. The paper gives no P0; the original code's is
diag(5 px^2, 5 px^2, 0.1 rad^2) at 5 px/cm (shared/reference/swarm-thesis-hardware-and-software.md
§2.7). The expected steps are computed here from scratch (own sigma points, own unscented
transform, own motion and measurement model), not with filterpy or swarm_fg code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_fg.baseline import ukf as ukf_mod
from swarm_fg.baseline.angle_ukf import AngleAwareUKF
from swarm_fg.baseline.twist_history import TwistHistory
from swarm_fg.baseline.ukf import UKFSettings, _process_scan, _Run, estimate_ukf
from swarm_fg.core.events import Detection, Odometry, RobotInfo, RunConfig, Scan
from swarm_fg.core.run import RunLog
from swarm_fg.models.diffdrive import arc_delta

# the paper's numbers, in SI
ALPHA, BETA, KAPPA, N = 1e-5, 2.0, 0.0, 3
SIGMA_XY_M, SIGMA_THETA_RAD, STEP_S = 0.001, 0.03, 1.0 / 30.0
SIGMA_DIST_M, SIGMA_ANGLE_RAD = 0.15, 0.15
PX_M = 0.01 / 5.0  # the original code's pixel: 5 px per cm
P0_PAPER = np.diag([5.0 * PX_M**2, 5.0 * PX_M**2, 0.1])
Q_PAPER = np.diag([SIGMA_XY_M**2, SIGMA_XY_M**2, SIGMA_THETA_RAD**2])


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def _merwe(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Van der Merwe's scaled sigma points (2n+1, n) and weights Wm, Wc for the paper's alpha, beta, kappa."""
    n = len(x)
    lam = ALPHA**2 * (n + KAPPA) - n
    L = np.linalg.cholesky((n + lam) * P)
    pts = np.vstack([x, x + L.T, x - L.T])
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wm[0] = lam / (n + lam)
    wc = wm.copy()
    wc[0] += 1.0 - ALPHA**2 + BETA
    return pts, wm, wc


def _mean(ys: np.ndarray, w: np.ndarray, angles: np.ndarray) -> np.ndarray:
    m = w @ ys
    m[angles] = np.arctan2(w @ np.sin(ys[:, angles]), w @ np.cos(ys[:, angles]))
    return m


def _dev(ys: np.ndarray, m: np.ndarray, angles: np.ndarray) -> np.ndarray:
    d = ys - m
    d[:, angles] = _wrap(d[:, angles])
    return d


def _move(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Pose (x, y, theta) after the body-frame displacement ``delta`` (dx forward, dy left, dtheta)."""
    x, y, th = pose
    return np.array([x + math.cos(th) * delta[0] - math.sin(th) * delta[1],
                     y + math.sin(th) * delta[0] + math.cos(th) * delta[1], th + delta[2]])


def _range_bearing(pose: np.ndarray, targets: np.ndarray) -> np.ndarray:
    out = []
    for tx, ty in targets:
        out += [math.hypot(tx - pose[0], ty - pose[1]), math.atan2(ty - pose[1], tx - pose[0]) - pose[2]]
    return np.array(out)


_X_ANGLES = np.array([False, False, True])


def _config(n: int) -> RunConfig:
    return RunConfig(tuple(RobotInfo(r, bin=r - 1) for r in range(1, n + 1)), source="synthetic")


class _Init:
    """Stand-in for a DirectResult (tests only)."""

    def __init__(self, poses: dict) -> None:
        self.poses, self.unconstrained, self.status, self.message = poses, (), "ok", "stand-in"


def test_settings_and_the_filters_built_from_them_hold_the_papers_constants(monkeypatch) -> None:
    """Defaults, and what the filters of a real run get: sigma points, weights, Q, P0, R, step."""
    s = UKFSettings()
    assert (s.alpha, s.beta, s.kappa) == (ALPHA, BETA, KAPPA)
    assert s.sigma_range_m == SIGMA_DIST_M and s.sigma_bearing_rad == SIGMA_ANGLE_RAD and s.sigma_range_per_m == 0.0
    assert s.process_sigma_xy_m == SIGMA_XY_M and s.process_sigma_theta_rad == SIGMA_THETA_RAD
    assert s.step_s == pytest.approx(STEP_S, rel=1e-12)
    assert s.initial_sigma_xy_m**2 == pytest.approx(P0_PAPER[0, 0], rel=1e-12)
    assert s.initial_sigma_theta_rad**2 == pytest.approx(P0_PAPER[2, 2], rel=1e-12)

    made: list[tuple[AngleAwareUKF, np.ndarray]] = []
    counts = {"predict": 0}
    seen_R: list[np.ndarray] = []

    class Spy(AngleAwareUKF):
        def __init__(self, x0, P0, *args, **kwargs):
            super().__init__(x0, P0, *args, **kwargs)
            made.append((self, np.array(P0)))

        def predict(self, dt, Q=None, **kw):
            counts["predict"] += 1
            return super().predict(dt, Q, **kw)

        def update(self, z, R, hx, mask, **kw):
            seen_R.append(np.array(R))
            return super().update(z, R, hx, mask, **kw)

    monkeypatch.setattr(ukf_mod, "AngleAwareUKF", Spy)
    # three robots standing still at known poses, each scanning the other two once a second
    poses = {1: np.array([0.0, 0.0, 0.3]), 2: np.array([0.5, 0.1, -1.0]), 3: np.array([0.2, 0.6, 2.0])}
    odo = [Odometry(k / 30.0, r, 0.0, 0.0) for k in range(91) for r in poses]
    scans = []
    for t in (1.0, 2.0, 3.0):
        for r, p in poses.items():
            dets = []
            for m, q in poses.items():
                if m != r:
                    rr, bb = _range_bearing(p, q[None, :2])
                    dets.append(Detection(t - 0.5, rr, float(_wrap(bb)), m, m - 1))
            scans.append(Scan(t, r, tuple(dets)))
    est = estimate_ukf(RunLog(_config(3), odo, scans), initial=(0.5, _Init(poses)))
    assert est.info["updates"] == 9 and len(made) == 3

    _, wm, wc = _merwe(np.zeros(3), np.eye(3))
    for f, p0 in made:
        assert f.points.n == N and (f.points.alpha, f.points.beta, f.points.kappa) == (ALPHA, BETA, KAPPA)
        # weights of about -1e10 / +1.7e9: relative agreement, they are computed the same way
        np.testing.assert_allclose(f.points.Wm, wm, rtol=1e-12)
        np.testing.assert_allclose(f.points.Wc, wc, rtol=1e-12)
        np.testing.assert_allclose(f.ukf.Q, Q_PAPER, rtol=1e-12, atol=0.0)
        np.testing.assert_allclose(p0, P0_PAPER, rtol=1e-12, atol=0.0)
    # one predict per robot per 1/30 s step from t_ref = 0.5 s to the last event at 3.0 s
    assert counts["predict"] == 3 * 75
    # each update fuses two targets: R = diag(sigma_dist^2, sigma_angle^2, sigma_dist^2, sigma_angle^2)
    want_R = np.diag([SIGMA_DIST_M**2, SIGMA_ANGLE_RAD**2] * 2)
    for R in seen_R:
        np.testing.assert_allclose(R, want_R, rtol=1e-12, atol=0.0)


def _paper_run(n: int) -> _Run:
    return _Run(UKFSettings(), _config(n), {r: TwistHistory() for r in range(1, n + 1)})


def test_one_predict_step_equals_an_unscented_transform_computed_by_hand() -> None:
    """A predict from P0 through the arc motion: mean, covariance (incl. Q) of an independent UT.

    The body displacement is larger than one 1/30 s step's so that the mean's second-order term
    (the arc bent by the heading spread, E[cos th] < cos E[th]) and beta's share of the covariance
    are far above the tolerance.
    """
    st = _paper_run(1)
    x0 = np.array([0.02, -0.01, 0.4])  # near the origin: the +-1e10 weights cancel on small numbers
    f = st.new_filter(x0, st.P0)
    delta = arc_delta(0.3, 0.6, 0.5)  # 0.15 m along an arc, 0.3 rad of turn
    f.predict(STEP_S, delta=delta)

    pts, wm, wc = _merwe(x0, P0_PAPER)
    ys = np.array([_move(p, delta) for p in pts])
    mean = _mean(ys, wm, _X_ANGLES)
    d = _dev(ys, mean, _X_ANGLES)
    cov = (d.T * wc) @ d + Q_PAPER
    # the +-1e10 weights cancel: measured 6e-8 m, 1.1e-6 rad and 2.0e-8 in P between the two
    # implementations (P's tolerance stays 10x below Q's position variance, 1e-6 m^2)
    np.testing.assert_allclose(f.x[:2], mean[:2], rtol=0.0, atol=1e-6)
    assert abs(f.x[2] - mean[2]) < 1e-5
    np.testing.assert_allclose(f.P, cov, rtol=0.0, atol=1e-7)
    # alpha -> 0 closed form: mean f(x) + P_thth/2 d2f/dth2, covariance J P J^T + beta dd^T + Q
    th, (dx, dy, _) = x0[2], delta
    c, s = math.cos(th), math.sin(th)
    shift = 0.5 * P0_PAPER[2, 2] * np.array([-(c * dx - s * dy), -(s * dx + c * dy), 0.0])
    J = np.array([[1.0, 0.0, -(s * dx + c * dy)], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    assert np.linalg.norm(shift) > 5e-3
    # measured 2.1e-7 m, 3.8e-8 rad and 8.5e-9 in P
    np.testing.assert_allclose(f.x, _move(x0, delta) + shift, rtol=0.0, atol=1e-6)
    np.testing.assert_allclose(f.P, J @ P0_PAPER @ J.T + BETA * np.outer(shift, shift) + Q_PAPER, rtol=0.0, atol=1e-7)


def test_one_update_step_equals_an_unscented_update_computed_by_hand() -> None:
    """One scan of two targets (one bearing across +-pi), R from the paper: mean and covariance."""
    st = _paper_run(3)
    x_obs = np.array([0.05, 0.02, math.pi - 0.3])
    P = np.diag([1e-2, 8e-3, 0.05])
    P[0, 2] = P[2, 0] = 2e-3
    targets = {2: np.array([0.5, -0.15, 1.0]), 3: np.array([-0.4, 0.7, -2.0])}
    st.filters[1] = st.new_filter(x_obs, P)
    for r, p in targets.items():
        st.filters[r] = st.new_filter(p, st.P0)
    truth = np.array([0.0, 0.1, math.pi - 0.52])  # the observer is not where its filter thinks
    txy = np.array([targets[2][:2], targets[3][:2]])
    z = _range_bearing(truth, txy)
    z[1::2] = _wrap(z[1::2])
    assert z[1] < -math.pi + 0.1 and _range_bearing(x_obs, txy)[1] % (2 * math.pi) < math.pi  # across the wrap
    t = 5.0
    _process_scan(st, Scan(t, 1, (Detection(t, z[0], z[1], 2, 1), Detection(t, z[2], z[3], 3, 2))), t)
    f = st.filters[1]

    z_angles = np.array([False, True, False, True])
    R = np.diag([SIGMA_DIST_M**2, SIGMA_ANGLE_RAD**2] * 2)
    pts, wm, wc = _merwe(x_obs, P)
    zs = np.array([_range_bearing(p, txy) for p in pts])
    z_mean = _mean(zs, wm, z_angles)
    dz = _dev(zs, z_mean, z_angles)
    dx = _dev(pts, x_obs, _X_ANGLES)
    S = (dz.T * wc) @ dz + R
    K = ((dx.T * wc) @ dz) @ np.linalg.inv(S)
    innovation = z - z_mean
    innovation[z_angles] = _wrap(innovation[z_angles])
    want_x = x_obs + K @ innovation
    want_x[2] = _wrap(want_x[2])
    want_P = P - K @ S @ K.T
    assert np.linalg.norm(want_x[:2] - x_obs[:2]) > 5e-3 and abs(want_x[2] - x_obs[2]) > 1e-2  # a real correction
    # the +-1e10 weights cancel: measured 2.8e-7 m, 5.5e-7 rad and 8.3e-9 in P between the two implementations
    np.testing.assert_allclose(f.x, want_x, rtol=0.0, atol=2e-6)
    np.testing.assert_allclose(f.P, want_P, rtol=0.0, atol=5e-8)
    assert st.updates == 1 and st.detections_used == 2


def test_motion_model_is_the_exact_differential_drive_arc() -> None:
    """arc_delta and a multi-piece TwistHistory against the closed-form circle of each twist."""
    for v, w, dt in ((0.03, 0.35, 2.0), (0.1, -1.2, 1.5), (0.05, 1e-12, 3.0), (0.0, 0.8, 1.0)):
        r = v / w if abs(w) > 1e-9 else math.inf
        want = ([v * dt, 0.0, w * dt] if math.isinf(r) else [r * math.sin(w * dt), r * (1.0 - math.cos(w * dt)), w * dt])
        np.testing.assert_allclose(arc_delta(v, w, dt), want, rtol=0.0, atol=1e-12)
    # a quarter circle of radius 0.5 m: forward speed v = (v_l + v_r) / 2, radius v / omega
    np.testing.assert_allclose(arc_delta(0.5 * math.pi / 2, math.pi / 2, 1.0), [0.5, 0.5, math.pi / 2], atol=1e-12)
    h = TwistHistory()
    h.add(0.0, 0.1, 0.5)
    h.add(1.0, 0.2, -0.25)
    pose = np.zeros(3)
    for v, w, dt in ((0.1, 0.5, 1.0), (0.2, -0.25, 2.0)):
        r = v / w
        pose = _move(pose, np.array([r * math.sin(w * dt), r * (1.0 - math.cos(w * dt)), w * dt]))
    np.testing.assert_allclose(h.delta(0.0, 3.0), pose, rtol=0.0, atol=1e-12)
