"""Run several estimators on one log with the same initialisation, and score them against truth.

Methods (names as in ``swarm-fg compare --methods``):

* ``ukf``: the paper's per-robot UKF baseline (:func:`swarm_fg.baseline.ukf.estimate_ukf`), started
  from the direct estimate computed once here (in landmark mode each robot starts from its
  landmark sightings instead);
* ``isam2``: the live factor-graph smoother (``swarm_fg.solvers.estimate_live``), causal;
* ``batch``: batch Levenberg-Marquardt over the whole log (``swarm_fg.solvers.estimate_batch``);
* ``gbp`` and ``ci`` (not run by default): every robot on its own data plus radio messages
  (:func:`swarm_fg.decentral.from_log.estimate_decentral`): Gaussian belief propagation or the
  covariance-intersection baseline over the simulated RFM69 radio, whose range uses the log's
  ground truth (the radio's physics, not an estimator input); scored on each robot's estimate
  of itself, with the per-robot view errors, bandwidth and neighbours' agreement in ``info``;
* ``direct``: the direct estimation repeated on every round of scans (no odometry, no memory):
  each round is one scan period (the median interval between a robot's scans, ~1.05 s), and its
  poses are given at the round's end (the moment they became available).

Every method gets the same ``use_landmarks`` choice: relative mode (default, robot-to-robot
only, aligned error) or landmark mode (anchors used, absolute error reported beside the
aligned one). Ready-made estimates (e.g. read from a file) can be added and are scored the same
way. A method that raises is reported as failed with its message; one that reports divergence,
or whose 95th-percentile error exceeds ``divergence_error_m``, as diverged. Nothing is printed
or written here: :mod:`swarm_fg.viz.report` turns a :class:`Comparison` into files.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..baseline.ukf import UKFSettings, estimate_ukf
from ..core.errors import InputError, SwarmFGError
from ..core.estimate import RobotTrajectory, SwarmEstimate
from ..core.events import GroundTruth, RunConfig, Scan
from ..core.run import RunLog
from ..decentral.from_log import estimate_decentral
from ..init import RelObservation, direct_estimate, initialize_from_scans
from ..metrics import MethodMetrics, evaluate
from ..metrics.colo import colo_score
from ..solvers import EstimatorSettings, estimate_batch, estimate_live

__all__ = [
    "METHODS",
    "DECENTRAL_METHODS",
    "MethodResult",
    "Comparison",
    "compare_run",
    "estimate_direct_rounds",
    "detection_census",
    "parse_methods",
]

log = logging.getLogger(__name__)

#: Methods compare can run, in report order.
METHODS: tuple[str, ...] = ("ukf", "isam2", "batch", "direct")
#: Decentralized methods compare also runs when asked (they need the log's ground truth for the radio).
DECENTRAL_METHODS: tuple[str, ...] = ("gbp", "ci")
_ALL = METHODS + DECENTRAL_METHODS
#: Scoring protocols: "ours" (the whole run, 1 s steps) or "colo" (also the CoLo benchmark's
#: window and bins, swarm_fg.metrics.colo; landmark mode only).
PROTOCOLS: tuple[str, ...] = ("ours", "colo")


@dataclass
class MethodResult:
    """One method's outcome: ``status`` is "ok", "diverged", "unscored" (a run without ground truth)
    or "failed" (then no estimate)."""

    name: str
    status: str
    message: str = ""
    estimate: SwarmEstimate | None = None
    metrics: MethodMetrics | None = None
    wall_time_s: float = float("nan")

    @property
    def runtime_s(self) -> float:
        """The method's own runtime if it reports one, else the wall time of the call, s."""
        if self.estimate is not None and math.isfinite(self.estimate.runtime_s):
            return float(self.estimate.runtime_s)
        return self.wall_time_s


@dataclass
class Comparison:
    """Everything a comparison report needs (no file or plot here)."""

    config: RunConfig
    landmarks: bool
    dt_s: float
    results: dict[str, MethodResult]
    truth: list[GroundTruth]
    initialisation: dict[str, Any] = field(default_factory=dict)
    detections: dict[str, int] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    protocol: str = "ours"
    colo: dict[str, dict[str, Any]] = field(default_factory=dict)  #: method -> ColoScore.summary()

    def summary(self) -> dict[str, Any]:
        """JSON-able summary: per method the headline numbers, status and message."""
        methods: dict[str, Any] = {}
        for name, r in self.results.items():
            d: dict[str, Any] = {"status": r.status, "message": r.message}
            if r.metrics is not None:
                d.update(r.metrics.summary())
                if not self.landmarks:
                    d.pop("mean_absolute_position_error_m", None)
            else:
                for k in (
                    "mean_position_error_m",
                    "rmse_position_error_m",
                    "p95_position_error_m",
                    "mean_heading_error_rad",
                    "nees_mean",
                ):
                    d[k] = None
                if self.landmarks:
                    d["mean_absolute_position_error_m"] = None
            # the estimator's own consistency check (no truth): NIS of its detection factors
            nis = (r.estimate.info.get("consistency") if r.estimate is not None else None) or {}
            for k in ("nis_mean", "nis_all_mean", "nis_inlier_fraction"):
                d[k] = nis.get(k)
            rt = r.runtime_s
            d["runtime_s"] = rt if math.isfinite(rt) else None
            if r.estimate is not None:
                d["info"] = _jsonable(r.estimate.info)
            if name in self.colo:
                d["colo"] = self.colo[name]
            methods[name] = d
        return {
            "mode": "landmark" if self.landmarks else "relative",
            "evaluation_interval_s": self.dt_s,
            "robots": list(self.config.robot_ids),
            "scenario": self.config.scenario,
            "source": self.config.source,
            "seed": self.config.seed,
            "initialisation": _jsonable(self.initialisation),
            "detections": dict(self.detections),
            "settings": _jsonable(self.settings),
            "protocol": self.protocol,
            "methods": methods,
        }


def _jsonable(x: Any) -> Any:
    """Numbers, strings, lists and dicts only (numpy and NaN made safe)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        if len(x) > 50:  # long per-update series (e.g. latencies) are summarised
            arr = np.asarray([v for v in x if isinstance(v, (int, float))], dtype=float)
            return {
                "count": len(x),
                "mean": float(arr.mean()) if len(arr) else None,
                "max": float(arr.max()) if len(arr) else None,
            }
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if x is None or isinstance(x, str):
        return x
    return str(x)


def parse_methods(text: str) -> tuple[str, ...]:
    """``"ukf,isam2"`` -> ("ukf", "isam2"); InputError for an unknown or empty list."""
    names = tuple(m.strip() for m in text.split(",") if m.strip())
    unknown = [m for m in names if m not in _ALL]
    if unknown or not names:
        raise InputError(f"unknown method(s) {', '.join(unknown) or '(none)'}; choose from {','.join(_ALL)}")
    return names


def detection_census(run: RunLog, use_landmarks: bool) -> dict[str, int]:
    """Count the run's detections by kind: robot-to-robot, landmark, self, ambiguous, unknown."""
    robots = set(run.config.robot_ids)
    landmarks = {lm.id for lm in run.config.landmarks}
    c = {
        "total": 0,
        "robot_to_robot": 0,
        "landmark": 0,
        "landmark_unused": 0,
        "self": 0,
        "ambiguous": 0,
        "unknown_target": 0,
    }
    for s in run.scans:
        for d in s.detections:
            c["total"] += 1
            if d.target is None:
                c["ambiguous"] += 1
            elif d.target == s.robot:
                c["self"] += 1
            elif d.target in robots:
                c["robot_to_robot"] += 1
            elif d.target in landmarks:
                c["landmark" if use_landmarks else "landmark_unused"] += 1
            else:
                c["unknown_target"] += 1
    return c


def _scan_period(scans: Sequence[Scan]) -> float:
    """Median interval between consecutive scans of the same robot, s (1.05 s if unknown)."""
    last: dict[int, float] = {}
    gaps: list[float] = []
    for s in scans:
        if s.robot in last and s.t > last[s.robot]:
            gaps.append(s.t - last[s.robot])
        last[s.robot] = s.t
    return float(np.median(gaps)) if gaps else 1.05


def estimate_direct_rounds(run: RunLog, round_s: float | None = None) -> SwarmEstimate:
    """Direct estimation (``swarm_fg.init.direct_estimate``, method "fg") on every round of scans.

    Rounds are consecutive windows of ``round_s`` seconds (default: the median scan period)
    from the first scan; a round's robot-to-robot detections (self, landmark and unidentified
    ones dropped) give the poses of the robots they determine, dated at the round's end, in the
    frame with the gauge robot at (0, 0, 0). No covariance. ``info`` counts solved,
    under-determined and failed rounds.
    """

    t_start = time.perf_counter()
    scans = sorted(run.scans, key=lambda s: s.t)
    if not scans:
        raise InputError("the run has no scans")
    period = round_s or _scan_period(scans)
    ids = run.config.robot_ids
    robots = set(ids)
    rows: dict[int, list[tuple[float, np.ndarray]]] = {}
    counts = {"rounds": 0, "ok": 0, "under_determined": 0, "failed": 0, "empty": 0}
    t0 = scans[0].t
    i = 0
    while i < len(scans):
        k = int((scans[i].t - t0) // period)
        t_end = t0 + (k + 1) * period
        while t_end <= scans[i].t:  # floor division and this sum can round differently
            k += 1
            t_end = t0 + (k + 1) * period
        obs = []
        while i < len(scans) and scans[i].t < t_end:
            s = scans[i]
            for d in s.detections:
                if d.target is not None and d.target != s.robot and d.target in robots and s.robot in robots:
                    obs.append(RelObservation(s.robot, d.target, d.range_m, d.bearing_rad))
            i += 1
        counts["rounds"] += 1
        if not obs:
            counts["empty"] += 1
            continue
        try:
            res = direct_estimate(ids, obs)
        except SwarmFGError as exc:
            counts["failed"] += 1
            log.debug("direct round at %.2f s failed: %s", t_end, exc)
            continue
        counts[res.status if res.status in counts else "failed"] += 1
        for rid, p in res.poses.items():
            rows.setdefault(rid, []).append((t_end, np.asarray(p, dtype=float)))
    trajs = {
        rid: RobotTrajectory(rid, np.array([r[0] for r in rr]), np.array([r[1] for r in rr]))
        for rid, rr in rows.items()
    }
    return SwarmEstimate("direct", trajs, time.perf_counter() - t_start, {"round_s": period, **counts})


def _diverged(est: SwarmEstimate, metrics: MethodMetrics | None, divergence_error_m: float) -> str:
    """Why a method counts as diverged, or "" if it does not."""
    reasons = []
    if est.info.get("diverged"):
        robots = est.info.get("diverged_robots") or {}
        reasons.append(
            "the filter reported divergence"
            + (f" (robots {', '.join(map(str, robots))})" if robots else "")
            + (f", {est.info.get('covariance_resets')} covariance resets" if est.info.get("covariance_resets") else "")
        )
    if (
        metrics is not None
        and math.isfinite(metrics.p95_position_error_m)
        and metrics.p95_position_error_m > divergence_error_m
    ):
        reasons.append(f"p95 position error {metrics.p95_position_error_m:.2f} m > {divergence_error_m:.2f} m")
    return "; ".join(reasons)


def compare_run(
    run: RunLog,
    methods: Sequence[str] = METHODS,
    landmarks: bool = False,
    estimates: Mapping[str, SwarmEstimate] | None = None,
    dt_s: float = 1.0,
    *,
    estimator_settings: Any = None,
    ukf_settings: Any = None,
    divergence_error_m: float = 1.0,
    on_method: Callable[[str], None] | None = None,
    require_truth: bool = False,
    protocol: str = "ours",
) -> Comparison:
    """Run ``methods`` on ``run`` (a RunLog with ground truth) and score each one.

    ``landmarks`` selects landmark mode (anchors used, absolute error) instead of relative mode.
    ``estimates`` adds ready-made estimates by name. ``estimator_settings`` (an
    ``EstimatorSettings``; default: its defaults, then the run's ``params["estimator_defaults"]``,
    with ``initializer="direct"``, the UKF's initialisation) and ``ukf_settings`` (a
    ``UKFSettings``; default: the paper's, with the run's sensor sigmas if it has some) override
    the defaults; their ``use_landmarks`` is set from ``landmarks``. ``on_method(name)`` is called before each
    method starts (progress display). ``protocol="colo"`` (landmark mode only) also scores each
    method on the CoLo benchmark's protocol (:func:`swarm_fg.metrics.colo.colo_score`: 600 s
    from 5 s after the latest first truth sample, 1 s bins), reported as ``"colo"`` per method
    in the summary. A run without ground truth is estimated, not scored: each
    method is reported with status "unscored" (with ``require_truth``: InputError instead).
    Raises InputError for an unknown method; a failing method is reported, not raised.
    """

    if protocol not in PROTOCOLS:
        raise InputError(f"unknown scoring protocol {protocol!r}; choose from {','.join(PROTOCOLS)}")
    if protocol == "colo" and not landmarks:
        raise InputError("the CoLo protocol scores the absolute error: it needs landmark mode (--landmarks)")
    for m in methods:
        if m not in _ALL:
            raise InputError(f"unknown method {m!r}; choose from {','.join(_ALL)}")
    if not run.ground_truth and require_truth:
        raise InputError(
            "the run has no ground truth: the methods cannot be scored (drop --require-truth to "
            "report the estimates unscored)"
        )
    if landmarks and not run.config.landmarks:
        raise InputError("--landmarks needs a run with landmarks (anchors) in its configuration")
    if not run.scans:
        raise InputError("the run has no scans")

    initial: Any = None
    init_info: dict[str, Any] = {}
    if "ukf" in methods:
        if ukf_settings is None:
            # the run's own sensor model (e.g. MRCLAM's camera), as the factor graph gets it
            sensor = {
                k: v
                for k, v in (run.config.params.get("estimator_defaults") or {}).items()
                if k in ("sigma_range_m", "sigma_bearing_rad", "sigma_range_per_m") and v is not None
            }
            ukf_settings = UKFSettings(**sensor)
        ukf_settings = replace(ukf_settings, use_landmarks=landmarks)
        try:
            t_init = time.perf_counter()
            initial = initialize_from_scans(run.config, run.scans, max_window_s=ukf_settings.init_max_window_s)
            res = initial[1]
            init_info = {
                "t_ref_s": initial[0],
                "status": res.status,
                "message": res.message,
                "unconstrained": list(res.unconstrained),
                "runtime_s": time.perf_counter() - t_init,
            }
        except SwarmFGError as exc:
            init_info = {"status": "failed", "message": str(exc)}
    if any(m in methods for m in ("isam2", "batch")):
        if estimator_settings is None:
            # the run's own defaults (e.g. MRCLAM's sensor model), and the same initialisation as
            # the UKF: direct estimation on the first scans
            estimator_settings = EstimatorSettings().with_overrides(
                **(run.config.params.get("estimator_defaults") or {})
            )
            estimator_settings = replace(estimator_settings, initializer="direct")
        estimator_settings = replace(estimator_settings, use_landmarks=landmarks)

    results: dict[str, MethodResult] = {}
    for name in methods:
        if on_method is not None:
            on_method(name)
        t0 = time.perf_counter()
        try:
            if name == "ukf":
                if initial is None and not landmarks:  # landmark mode starts from the anchors
                    raise SwarmFGError(
                        f"no initialisation: {init_info.get('message', 'direct estimation unavailable')}"
                    )
                est = estimate_ukf(run, ukf_settings, initial=initial)
            elif name == "isam2":
                est = estimate_live(run, estimator_settings)
            elif name == "batch":
                est = estimate_batch(run, estimator_settings)
            elif name in DECENTRAL_METHODS:
                est = estimate_decentral(run, name, landmarks=landmarks)
            else:
                est = estimate_direct_rounds(run)
        except (SwarmFGError, RuntimeError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            # RuntimeError: gtsam's IndeterminantLinearSystemException and friends
            log.warning("method %s failed: %s", name, exc)
            results[name] = MethodResult(
                name, "failed", f"{type(exc).__name__}: {exc}", wall_time_s=time.perf_counter() - t0
            )
            continue
        results[name] = MethodResult(name, "ok", "", est, wall_time_s=time.perf_counter() - t0)
    for name, est in (estimates or {}).items():
        results[name] = MethodResult(name, "ok", "ready-made estimate", est)

    colo: dict[str, dict[str, Any]] = {}
    for r in results.values():
        if r.estimate is None:
            continue
        if not r.estimate.trajectories:
            r.status, r.message = "failed", "the method produced no poses"
            continue
        if not run.ground_truth:
            n = sum(len(tr.t) for tr in r.estimate.trajectories.values())
            r.status, r.message = (
                "unscored",
                f"no ground truth: {len(r.estimate.trajectories)} robots, {n} poses, not scored",
            )
            continue
        try:
            r.metrics = evaluate(r.estimate, run.ground_truth, dt_s=dt_s, absolute=landmarks)
        except SwarmFGError as exc:
            r.status, r.message = "failed", f"could not be scored: {exc}"
            continue
        if not r.metrics.times_s.size:
            r.status, r.message = "failed", "no time at which both estimate and truth cover two robots"
            continue
        why = _diverged(r.estimate, r.metrics, divergence_error_m)
        if why:
            r.status, r.message = "diverged", why
        if protocol == "colo":
            colo[r.name] = colo_score(r.estimate, run.ground_truth).summary()

    settings_info: dict[str, Any] = {}
    if estimator_settings is not None:
        flat = estimator_settings.to_flat()
        settings_info["estimator"] = {
            k: flat[k]
            for k in (
                "robust",
                "huber_k",
                "sigma_range_m",
                "sigma_bearing_rad",
                "sigma_range_per_m",
                "use_landmarks",
                "initializer",
                "detection_factor",
                "learn_sigmas",
                "learn_sigmas_every_s",
            )
        }
    if ukf_settings is not None:
        settings_info["ukf"] = {
            k: getattr(ukf_settings, k)
            for k in (
                "sigma_range_m",
                "sigma_bearing_rad",
                "sigma_range_per_m",
                "process_sigma_xy_m",
                "process_sigma_theta_rad",
                "use_landmarks",
            )
        }
    return Comparison(
        config=run.config,
        landmarks=landmarks,
        dt_s=dt_s,
        results=results,
        truth=list(run.ground_truth),
        initialisation=init_info,
        detections=detection_census(run, landmarks),
        settings=settings_info,
        protocol=protocol,
        colo=colo,
    )
