"""Online self-calibration: per-robot range scale and odometry (forward, angular) scale as
variables of the factor graph.

Range model: the observer's host calibration maps magnitudes to ranges with a per-robot scale
error, ``measured range = s_obs * true range``. ``s_obs`` is a 1-vector variable (symbol 'c')
with a prior from the calibration file (mean 1, sigma ``range_scale_prior_sigma``). Odometry
gives metric scale, so ``s_obs`` is observable once robots move relative to each other (not in
a formation that keeps its shape: its size and the common scale trade off exactly). Options:

* ``range_scale_model="receiver_beacon"``: ``measured = s_obs * g_target * true range`` with a
  beacon factor ``g`` per target robot (symbol 'b', prior sigma ``beacon_scale_prior_sigma``):
  the range comes from the beacon's brightness, which differs per transmitter (hardware
  reference §7). Only the products ``s * g`` are observable; the split of a common factor
  between receivers and beacons is set by the priors.
* ``range_scale_log``: residual ``log(s * d / range)`` (the sensor's noise is relative).
* ``saturation_magnitude``: a saturated peak reads the plateau range whatever the distance; it
  gets a bearing-only factor, so it cannot drag the scale up.

Odometry model: the true body twist is ``(a * v, b * omega)`` for the measured ``(v, omega)``,
``(a, b)`` a 2-vector variable per robot (symbol 'o'; wheel radius and wheel base errors).
The keyframe-to-keyframe delta is linear in ``(a, b)`` to first order:
``D(a, b) = D0 + J [a - 1, b - 1]`` in (x, y, theta) coordinates, with ``J`` (3x2) obtained by
integrating the zero-order-hold twists exactly at the time the factor is built. This is exact
in ``a`` and accurate to ~(delta_theta * (b-1))^2 in ``b`` (1e-6 m per 1 s keyframe here).

Both factors are ``gtsam.CustomFactor`` (no built-in factor carries a scale variable); their
analytic Jacobians are tested against numerical ones and their cost is measured in
benchmarks/bench_beyond.py.
"""

from __future__ import annotations

import math
from functools import partial

import gtsam
import numpy as np

from ..calibration.files import CalibrationFile
from .factors import offset_range_bearing_error, robust_model
from .odometry import OdometryTrack, compose_delta
from .odometry import wrap as _wrap

__all__ = [
    "range_scale_key",
    "beacon_scale_key",
    "range_detection_factor",
    "odometry_scale_key",
    "scale_prior",
    "scaled_range_bearing_factor",
    "scaled_range_bearing_error",
    "is_saturated",
    "LOG_RANGE_REFERENCE_M",
    "scaled_between_factor",
    "scaled_between_error",
    "odometry_scale_jacobian",
    "integrate_scaled",
    "read_scales",
    "ensure_scale_variable",
    "updated_calibration",
]

_ZERO3 = np.zeros(3)
_ZERO2 = np.zeros(2)


def range_scale_key(robot: int) -> int:
    """gtsam key of robot ``robot``'s range scale (a 1-vector, symbol 'c')."""
    return gtsam.symbol("c", robot)


def beacon_scale_key(robot: int) -> int:
    """gtsam key of robot ``robot``'s beacon range factor (a 1-vector, symbol 'b'): how much longer
    every receiver reads the range to this robot's IR beacon (its brightness)."""
    return gtsam.symbol("b", robot)


def odometry_scale_key(robot: int) -> int:
    """gtsam key of robot ``robot``'s odometry scale (forward, angular) (a 2-vector, symbol 'o')."""
    return gtsam.symbol("o", robot)


def scale_prior(key: int, mean: np.ndarray, sigma: np.ndarray) -> gtsam.NonlinearFactor:
    """Gaussian prior on a scale vector ``mean`` (n,) with per-component ``sigma`` (n,)."""
    mean = np.atleast_1d(np.asarray(mean, dtype=float))
    sigma = np.atleast_1d(np.asarray(sigma, dtype=float))
    return gtsam.PriorFactorVector(key, mean, gtsam.noiseModel.Diagonal.Sigmas(sigma))


# ---------------------------------------------------------------------------- range scale
#: Distance at which the paper characterised its range noise (sigma_dist = 15 cm at 61 cm); a
#: log-range factor's sigma is ``sigma_range_m / LOG_RANGE_REFERENCE_M`` (the same weight there).
LOG_RANGE_REFERENCE_M = 0.61


def scaled_range_bearing_error(
    x_a: np.ndarray,
    target: np.ndarray,
    scale: float,
    range_m: float,
    bearing_rad: float,
    want_jacobians: bool = False,
    log_range: bool = False,
    d_a: np.ndarray | None = None,
    d_b: np.ndarray | None = None,
):
    """Error (2,) of observer pose ``x_a`` (3,) seeing ``target`` (pose (3,) or point (2,)) with its
    ranges read ``scale`` times too long; ``l`` = target in the observer's frame, ``|l|`` in m:

    * linear: ``(scale * |l| - range_m, wrap(bearing(l) - bearing_rad))`` (m, rad);
    * ``log_range``: ``(log(scale * |l| / range_m), ...)`` (dimensionless, rad): the IR sensor's
      noise is relative (log-normal), so this residual is unbiased where the linear one is biased
      by ``exp(sigma^2 / 2)`` and a far reading does not weigh more than a near one.

    ``d_a`` (3,) / ``d_b`` (2,) are optional body-frame offsets from the keyframes to the
    detection time (as :func:`swarm_fg.graph.factors.offset_range_bearing_error`). With Jacobians:
    ``(err, H_a (2x3), H_b (2x3 or 2x2), H_s (2x1))``, gtsam right perturbations.
    """
    if d_a is not None or d_b is not None:
        d_a = _ZERO3 if d_a is None else np.asarray(d_a, dtype=float)
        d_b = _ZERO2 if d_b is None else np.asarray(d_b, dtype=float)[:2]
        err0, h_a, h_b = offset_range_bearing_error(x_a, target, d_a, d_b, range_m, bearing_rad, want_jacobians)
        dist = err0[0] + range_m
        bearing_err = err0[1]
        j_a = None if h_a is None else (h_a[0], h_a[1])
        j_b = None if h_b is None else (h_b[0], h_b[1])
    else:
        ca, sa = math.cos(x_a[2]), math.sin(x_a[2])
        gx, gy = float(target[0]) - x_a[0], float(target[1]) - x_a[1]
        lx, ly = ca * gx + sa * gy, -sa * gx + ca * gy
        dist = math.hypot(lx, ly)
        bearing_err = _wrap(math.atan2(ly, lx) - bearing_rad)
        j_a = j_b = None
        if want_jacobians:
            r = max(dist, 1e-9)
            r2 = r * r
            # d l / d(right perturbation of X_a) = [[-1, 0, ly], [0, -1, -lx]]
            j_a = ((-lx / r, -ly / r, 0.0), (ly / r2, -lx / r2, -1.0))
            # d l = R_a^T R_b d rho_b (pose) or R_a^T d p (point)
            if len(target) == 3:
                c, s = math.cos(target[2] - x_a[2]), math.sin(target[2] - x_a[2])
                j_b = (
                    (lx / r * c + ly / r * s, -lx / r * s + ly / r * c, 0.0),
                    (-ly / r2 * c + lx / r2 * s, ly / r2 * s + lx / r2 * c, 0.0),
                )
            else:
                j_b = (
                    (lx / r * ca - ly / r * sa, lx / r * sa + ly / r * ca),
                    (-ly / r2 * ca - lx / r2 * sa, -ly / r2 * sa + lx / r2 * ca),
                )
    if log_range:
        err = np.array([math.log(max(scale * dist, 1e-12) / range_m), bearing_err])
        k_d, h_s = 1.0 / max(dist, 1e-9), 1.0 / scale
    else:
        err = np.array([scale * dist - range_m, bearing_err])
        k_d, h_s = scale, dist
    if not want_jacobians:
        return err, None, None, None
    h_a = np.array([[k_d * v for v in j_a[0]], list(j_a[1])])
    h_b = np.array([[k_d * v for v in j_b[0]], list(j_b[1])])
    return err, h_a, h_b, np.array([[h_s], [0.0]])


def _scaled_rb(
    range_m: float,
    bearing_rad: float,
    is_landmark: bool,
    log_range: bool,
    d_a,
    d_b,
    this: gtsam.CustomFactor,
    values: gtsam.Values,
    jacobians: list | None,
) -> np.ndarray:
    # keys: observer pose, target pose (or point), receiver scale[, beacon scale]
    keys = this.keys()
    pa = values.atPose2(keys[0])
    x_a = (pa.x(), pa.y(), pa.theta())
    if is_landmark:
        target = np.asarray(values.atPoint2(keys[1]), dtype=float)
    else:
        pb = values.atPose2(keys[1])
        target = (pb.x(), pb.y(), pb.theta())
    c = float(values.atVector(keys[2])[0])
    g = float(values.atVector(keys[3])[0]) if len(keys) > 3 else 1.0
    err, h_a, h_b, h_s = scaled_range_bearing_error(
        x_a, target, c * g, range_m, bearing_rad, jacobians is not None, log_range, d_a, d_b
    )
    if jacobians is not None:
        jacobians[0] = h_a
        jacobians[1] = h_b
        jacobians[2] = h_s * g
        if len(keys) > 3:
            jacobians[3] = h_s * c
    return err


def is_saturated(magnitude: float | None, saturation_magnitude: float | None) -> bool:
    """True when a peak of strength ``magnitude`` is at the receiver's saturation plateau (its
    range is then only an upper bound on the distance); False when either is unknown."""
    return magnitude is not None and saturation_magnitude is not None and magnitude >= saturation_magnitude


def scaled_range_bearing_factor(
    observer_key: int,
    target_key: int,
    scale_key: int,
    range_m: float,
    bearing_rad: float,
    sigma_range_m: float,
    sigma_bearing_rad: float,
    kernel: str,
    k: float,
    is_landmark: bool = False,
    *,
    beacon_key: int | None = None,
    log_range: bool = False,
    d_a: np.ndarray | None = None,
    d_b: np.ndarray | None = None,
    magnitude: float | None = None,
    saturation_magnitude: float | None = None,
) -> gtsam.NonlinearFactor:
    """A detection whose range is read ``c * g`` times too long: factor on the observer's pose,
    the target's pose (or landmark point), the observer's receiver scale ``c`` (1-vector at
    ``scale_key``) and optionally the target's beacon factor ``g`` (1-vector at ``beacon_key``; 1
    without it).

    ``sigma_range_m`` (m) and ``sigma_bearing_rad`` (rad) are 1-sigma; with ``log_range`` the
    range row's sigma is ``sigma_range_m / LOG_RANGE_REFERENCE_M`` (relative). ``d_a`` (3,),
    ``d_b`` (2,): optional offsets from the keyframe poses to the detection time. A saturated
    reading (``magnitude >= saturation_magnitude``, both known) reads the plateau range, longer
    than the distance whatever the scale: it gets a built-in bearing-only factor (no scale) when
    there are no offsets, else its range sigma is inflated tenfold.
    """
    sat = is_saturated(magnitude, saturation_magnitude)
    no_offsets = d_a is None and d_b is None
    if sat and no_offsets:
        model = robust_model(gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_bearing_rad)), kernel, k)
        cls = gtsam.BearingFactor2D if is_landmark else gtsam.BearingFactorPose2
        return cls(observer_key, target_key, gtsam.Rot2(float(bearing_rad)), model)
    sr = float(sigma_range_m) / LOG_RANGE_REFERENCE_M if log_range else float(sigma_range_m)
    if sat:
        sr *= 10.0
    model = robust_model(gtsam.noiseModel.Diagonal.Sigmas(np.array([sr, float(sigma_bearing_rad)])), kernel, k)
    d_a = None if d_a is None else np.asarray(d_a, dtype=float).copy()
    d_b = None if d_b is None else np.asarray(d_b, dtype=float)[:2].copy()
    func = partial(_scaled_rb, float(range_m), float(bearing_rad), bool(is_landmark), bool(log_range), d_a, d_b)
    keys = [observer_key, target_key, scale_key] + ([] if beacon_key is None else [beacon_key])
    return gtsam.CustomFactor(model, keys, func)


def range_detection_factor(
    selfcal,
    noise,
    scale_keys: set[int],
    key_exists,
    inc,
    t: float,
    observer: int,
    target: int | None,
    observer_key: int,
    target_key: int,
    det,
    sigma_range_m: float,
    sigma_bearing_rad: float,
) -> gtsam.NonlinearFactor:
    """The self-calibrating factor of one detection, as the graph builder adds it.

    Hands out the observer's receiver scale (and, with ``selfcal.range_scale_model ==
    "receiver_beacon"``, the target robot's beacon factor; ``target`` None = a landmark, whose
    beacon has no factor) through :func:`ensure_scale_variable` into increment ``inc`` at time
    ``t`` (s), then builds :func:`scaled_range_bearing_factor` for ``det`` (a Detection) between
    ``observer_key`` and ``target_key`` with the builder's sigmas (m, rad), the kernel of
    ``noise`` (a :class:`~swarm_fg.graph.settings.NoiseSettings`) and the residual form
    (``range_scale_log``) and saturation level of ``selfcal`` (a
    :class:`~swarm_fg.graph.settings.SelfCalSettings`)."""
    s = selfcal
    skey = ensure_scale_variable(
        scale_keys, range_scale_key(observer), 1, s.range_scale_prior_sigma, t, inc, key_exists
    )
    bkey = None
    if target is not None and s.range_scale_model == "receiver_beacon":
        bkey = ensure_scale_variable(
            scale_keys, beacon_scale_key(target), 1, s.beacon_scale_prior_sigma, t, inc, key_exists
        )
    return scaled_range_bearing_factor(
        observer_key,
        target_key,
        skey,
        det.range_m,
        det.bearing_rad,
        sigma_range_m,
        sigma_bearing_rad,
        noise.robust,
        noise.huber_k,
        is_landmark=target is None,
        beacon_key=bkey,
        log_range=s.range_scale_log,
        magnitude=det.magnitude,
        saturation_magnitude=s.saturation_magnitude,
    )


# ---------------------------------------------------------------------------- odometry scale
def integrate_scaled(track: OdometryTrack, t0: float, t1: float, a: float, b: float) -> np.ndarray:
    """``T_t0_t1`` (3,) of ``track`` with every twist scaled to ``(a * v, b * omega)``; exact arcs."""
    # the track's segment lists are read directly (the zero-order-hold samples)
    ts, vs, ws = track._t, track._v, track._w  # noqa: SLF001 - read-only use of the samples
    i = max(0, int(np.searchsorted(ts, t0, side="right")) - 1)
    pose = (0.0, 0.0, 0.0)
    t = t0
    while t < t1 - 1e-12:
        t_next = ts[i + 1] if i + 1 < len(ts) else math.inf
        te = min(t1, t_next)
        v, w, dt = a * vs[i], b * ws[i], te - t
        dth = w * dt
        if abs(w) < 1e-9:
            step = (v * dt, 0.5 * v * dt * dth, dth)
        else:
            r = v / w
            step = (r * math.sin(dth), r * (1.0 - math.cos(dth)), dth)
        pose = compose_delta(pose, step)
        t = te
        i += 1
    return np.array([pose[0], pose[1], pose[2]])


def odometry_scale_jacobian(
    track: OdometryTrack, t0: float, t1: float, h: float = 1e-4
) -> tuple[np.ndarray, np.ndarray]:
    """The unscaled delta ``D0`` (3,) over [t0, t1] and ``dD/d(a, b)`` (3x2) at a = b = 1
    (central differences of the exact integration)."""
    d0 = integrate_scaled(track, t0, t1, 1.0, 1.0)
    j = np.empty((3, 2))
    j[:, 0] = (integrate_scaled(track, t0, t1, 1.0 + h, 1.0) - integrate_scaled(track, t0, t1, 1.0 - h, 1.0)) / (2 * h)
    j[:, 1] = (integrate_scaled(track, t0, t1, 1.0, 1.0 + h) - integrate_scaled(track, t0, t1, 1.0, 1.0 - h)) / (2 * h)
    return d0, j


def _pose(p: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def scaled_between_error(
    x0: np.ndarray, x1: np.ndarray, s: np.ndarray, d0: np.ndarray, jac_s: np.ndarray, want_jacobians: bool = False
):
    """Error (3,) = Logmap(D(s)^-1 X0^-1 X1), ``D(s) = D0 + J (s - 1)`` in (x, y, theta); ``x0``,
    ``x1`` (3,) poses, ``s`` (2,) scale. With Jacobians (err, H0 3x3, H1 3x3, Hs 3x2)."""
    dp = np.asarray(d0) + np.asarray(jac_s) @ (np.asarray(s, dtype=float) - 1.0)
    p0, p1, d = _pose(x0), _pose(x1), _pose(dp)
    h = p0.between(p1)
    hp = d.between(h)
    jlog = np.zeros((3, 3), order="F")
    err = np.asarray(gtsam.Pose2.Logmap(hp, jlog)) if want_jacobians else np.asarray(gtsam.Pose2.Logmap(hp))
    if not want_jacobians:
        return err, None, None, None
    h0 = -jlog @ h.inverse().AdjointMap()
    h1 = jlog.copy()
    c, sn = math.cos(dp[2]), math.sin(dp[2])
    m = np.array([[c, sn, 0.0], [-sn, c, 0.0], [0.0, 0.0, 1.0]])  # (x, y, theta) coords -> tangent at D
    hs = -jlog @ hp.inverse().AdjointMap() @ m @ jac_s
    return err, h0, h1, hs


def _scaled_between(
    d0: np.ndarray, jac_s: np.ndarray, this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None
) -> np.ndarray:
    keys = this.keys()
    a, b = values.atPose2(keys[0]), values.atPose2(keys[1])
    x0 = np.array([a.x(), a.y(), a.theta()])
    x1 = np.array([b.x(), b.y(), b.theta()])
    s = np.asarray(values.atVector(keys[2]), dtype=float)
    err, h0, h1, hs = scaled_between_error(x0, x1, s, d0, jac_s, jacobians is not None)
    if jacobians is not None:
        jacobians[0] = h0
        jacobians[1] = h1
        jacobians[2] = hs
    return err


def scaled_between_factor(
    key0: int,
    key1: int,
    scale_key: int,
    d0: np.ndarray,
    jac_s: np.ndarray,
    cov: np.ndarray,
    kernel: str = "none",
    k: float = 3.0,
) -> gtsam.NonlinearFactor:
    """Odometry between two keyframes with the robot's (forward, angular) scale as a variable:
    ``d0`` (3,) the measured delta, ``jac_s`` (3x2) its derivative w.r.t. the scale, ``cov`` (3x3)."""
    model = robust_model(gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, dtype=float)), kernel, k)
    func = partial(_scaled_between, np.asarray(d0, dtype=float).copy(), np.asarray(jac_s, dtype=float).copy())
    return gtsam.CustomFactor(model, [key0, key1, scale_key], func)


# ---------------------------------------------------------------------------- reporting
def read_scales(robots, values_exists, value_of, covariance_of) -> dict[str, dict[int, tuple[float, ...]]]:
    """Scale estimates of ``robots`` (ids) as JSON-able dicts:
    ``{"range_scale": {id: (value, sigma)}, "odometry_scale": {id: (forward, sigma, angular, sigma)}}``,
    plus ``"beacon_scale": {id: (value, sigma)}`` when beacon factors were estimated.

    ``values_exists(key)``, ``value_of(key) -> (n,)`` and ``covariance_of(key) -> (n, n) | None``
    read the solver's current estimate (sigma NaN when no covariance)."""
    out: dict[str, dict[int, tuple[float, ...]]] = {"range_scale": {}, "odometry_scale": {}}
    if any(values_exists(beacon_scale_key(rid)) for rid in robots):
        out["beacon_scale"] = {}
    for rid in robots:
        for name, key in (
            ("range_scale", range_scale_key(rid)),
            ("odometry_scale", odometry_scale_key(rid)),
            ("beacon_scale", beacon_scale_key(rid)),
        ):
            if not values_exists(key):
                continue
            v = np.atleast_1d(np.asarray(value_of(key), dtype=float))
            c = covariance_of(key)
            sig = np.sqrt(np.diag(c)) if c is not None else np.full(len(v), np.nan)
            row: list[float] = []
            for vi, si in zip(v, sig):
                row += [float(vi), float(si)]
            out[name][int(rid)] = tuple(row)
    return out


def ensure_scale_variable(inserted: set[int], key: int, dim: int, sigma: float, t: float, inc, key_exists=None) -> int:
    """Make sure scale variable ``key`` (``dim``-vector, prior mean 1, sigma ``sigma``) is in the
    graph: the first time, its value and prior go into increment ``inc``; ``inserted`` holds the
    keys already handed out. Refreshes the key's (fixed-lag) timestamp to ``t``. With a fixed-lag
    smoother (``key_exists(key)``) a scale marginalised out after a long silence starts again from
    its prior. Returns ``key``."""
    if key in inserted and key_exists is not None and not inc.values.exists(key) and not key_exists(key):
        inserted.discard(key)
    if key not in inserted:
        inserted.add(key)
        inc.values.insert(key, np.ones(dim))
        inc.factors.push_back(scale_prior(key, np.ones(dim), np.full(dim, sigma)))
    inc.key_times[key] = t
    return key


def updated_calibration(config, scales: dict, source: str = "self-calibration"):
    """A :class:`swarm_fg.calibration.files.CalibrationFile` with the estimated scales folded in.

    ``scales``: ``{"range_scale": {id: (s, sigma)}, "odometry_scale": {id: (a, sa, b, sb)}}`` as in
    ``SwarmEstimate.info``. Range: host range = s * true range and d = (m / A)^(1/B), so the
    corrected law has ``range_a = A * s**B`` (B unchanged). Odometry: true omega = b * omega and
    omega = (v_r - v_l) / L, so ``wheel_base_m = L / b``; the forward scale ``a`` (wheel radius)
    has no RobotInfo field and is recorded as ``odometry_forward_scale``. Sigmas are kept. With
    ``"beacon_scale": {id: (g, sigma)}`` (receiver x beacon model) every (receiver, transmitter)
    pair also gets its own law ``range_a = A * (s * g)**B`` (the file's ``[[pairs]]``)."""

    robots: dict[int, dict] = {}
    rs = scales.get("range_scale", {}) or {}
    os_ = scales.get("odometry_scale", {}) or {}
    for info in config.robots:
        entry: dict = {}
        if info.id in rs:
            s, sig = rs[info.id][0], rs[info.id][1]
            entry["range_scale_estimated"] = float(s)
            entry["range_scale_sigma"] = float(sig)
            if info.range_a > 0:
                entry["range_a"] = float(info.range_a * s**info.range_b)
                entry["range_b"] = float(info.range_b)
        if info.id in os_:
            a, sa, b, sb = os_[info.id][:4]
            entry["wheel_base_m"] = float(info.wheel_base_m / b)
            entry["odometry_forward_scale"] = float(a)
            entry["odometry_forward_scale_sigma"] = float(sa)
            entry["odometry_angular_scale"] = float(b)
            entry["odometry_angular_scale_sigma"] = float(sb)
        if entry:
            robots[int(info.id)] = entry
    # receiver x beacon model: one pair law per (receiver, transmitter) with scale c_rx * g_tx
    bs = scales.get("beacon_scale", {}) or {}
    pairs: dict[tuple[int, int], dict] = {}
    for rx in config.robots:
        if rx.id not in rs or not rx.range_a > 0:
            continue
        for tx, (g, g_sig) in ((k, v[:2]) for k, v in bs.items() if k != rx.id):
            p = rs[rx.id][0] * g
            pairs[(int(rx.id), int(tx))] = {
                "range_a": float(rx.range_a * p**rx.range_b),
                "range_b": float(rx.range_b),
                "range_scale_estimated": float(p),
                "beacon_scale_sigma": float(g_sig),
            }
    meta = {
        "method": "online self-calibration in the factor graph (swarm_fg.graph.selfcal): range scale per "
        "receiver"
        + (" times a beacon factor per transmitter (pair laws)" if pairs else "")
        + ", forward/angular odometry scale per robot",
        "source": source,
    }
    return CalibrationFile(meta=meta, robots=robots, pairs=pairs)
