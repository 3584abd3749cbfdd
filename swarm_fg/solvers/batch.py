"""Batch re-optimisation of a whole log: Levenberg-Marquardt over every factor, with marginals.

The factors are exactly those the live tracker would build (same :class:`GraphBuilder`), so
the batch solution is what the full live smoother converges to. Initial values are the
builder's odometry-composed guesses (``batch_init="dead_reckoning"``) or the live smoother's
final estimate (``"live"``, which avoids wrong minima of LM on long real runs).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import gtsam
import numpy as np

from ..core.errors import EstimationError
from ..core.estimate import RobotTrajectory, SwarmEstimate
from ..core.run import RunLog
from ..graph.builder import GraphBuilder
from ..graph.residuals import nis_of
from ..graph.selfcal import read_scales
from ..graph.settings import EstimatorSettings
from .live import IncrementalSmoother, world_covariance
from .sigma_learning import MIN_DETECTIONS, detection_residuals, detection_rows, fit_sigmas, keyframe_gap_s

__all__ = ["estimate_batch", "build_graph", "solve_lm", "progress_passes"]

log = logging.getLogger(__name__)


def build_graph(
    run: RunLog,
    settings: EstimatorSettings,
    on_progress: Callable[[int], None] | None = None,
) -> tuple[GraphBuilder, gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Run the causal builder over a log without solving; returns it, all factors and initial values.
    ``on_progress(n)`` is told how many events were consumed since its last call (a progress bar)."""
    builder, graph, values, _ = _build_graph(run, settings, on_progress)
    return builder, graph, values


def _build_graph(
    run: RunLog,
    settings: EstimatorSettings,
    on_progress: Callable[[int], None] | None = None,
) -> tuple[GraphBuilder, gtsam.NonlinearFactorGraph, gtsam.Values, list[int]]:
    """:func:`build_graph`, plus the indices of the detection factors in the graph."""
    builder = GraphBuilder(run.config, settings)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    detection_index: list[int] = []

    def take(inc):
        if inc is not None and not inc.empty:
            detection_index.extend(graph.size() + i for i in inc.detection_factor_index)
            graph.push_back(inc.factors)
            values.insert(inc.values)

    n = 0
    for e in run.sensor_events():
        for t in builder.due_ticks(e.t):
            take(builder.tick(t))
            if on_progress is not None:
                on_progress(n)
                n = 0
        builder.feed(e)
        n += 1
    take(builder.finish_tick())
    if on_progress is not None and n:
        on_progress(n)
    return builder, graph, values, detection_index


def solve_lm(
    graph: gtsam.NonlinearFactorGraph,
    initial: gtsam.Values,
    max_iterations: int = 100,
    relative_tolerance: float = 1e-7,
) -> tuple[gtsam.Values, dict[str, Any]]:
    """Levenberg-Marquardt; returns the optimum and figures (iterations, initial/final error).
    Stops after ``max_iterations`` or when an iteration lowers the error by less than
    ``relative_tolerance`` (a fraction)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(relative_tolerance)
    params.setAbsoluteErrorTol(1e-9)
    try:
        opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
        result = opt.optimize()
    except RuntimeError as exc:
        raise EstimationError(f"batch optimisation failed: {exc}") from None
    return result, {
        "iterations": int(opt.iterations()),
        "initial_error": float(graph.error(initial)),
        "final_error": float(graph.error(result)),
    }


def estimate_batch(
    run: RunLog, settings: EstimatorSettings | None = None, *, on_progress: Callable[[int], None] | None = None
) -> SwarmEstimate:
    """Batch estimate of a whole run (method "batch"): keyframe poses of every placed robot with
    world-frame marginal covariances. ``info`` holds counts, LM figures and robots not placed.
    ``on_progress(n)`` is told how many events were consumed since its last call (a progress bar;
    with ``batch.learn_sigmas`` it is told of every pass, so the events count once per pass:
    :func:`progress_passes`).

    With ``batch.learn_sigmas`` the run is solved ``1 + learn_sigmas_passes`` times: each pass
    after the first uses the range/bearing sigmas fitted to the previous solution's detection
    residuals (:mod:`swarm_fg.solvers.sigma_learning`); ``info["learned_sigmas"]`` holds the fit
    of every pass. Too few residuals to fit keeps the configured sigmas (a warning)."""
    s = settings or EstimatorSettings()
    if not s.batch.learn_sigmas:
        return _estimate_batch_once(run, s, on_progress)
    n_identified = len(detection_rows(run.scans))
    if n_identified < MIN_DETECTIONS:  # nothing to fit (e.g. frequency reuse: no detection names its target)
        log.warning(
            "batch: sensor sigmas not learned (%d detections name their target, %d needed); the configured ones are kept",
            n_identified,
            MIN_DETECTIONS,
        )
        consumed = [0]

        def counted(n: int) -> None:
            consumed[0] += n
            if on_progress is not None:
                on_progress(n)

        est = _estimate_batch_once(run, s, counted)
        if on_progress is not None:
            for _ in range(s.batch.learn_sigmas_passes):  # the passes the progress bar counted on
                on_progress(consumed[0])
        est.info["learned_sigmas"] = []
        return est
    t_start = time.perf_counter()
    fits: list[dict[str, float | int]] = []
    no_cov = replace(s.batch, batch_covariance=False)
    est = _estimate_batch_once(run, replace(s, batch=no_cov), on_progress)
    landmarks = {lm.id: lm for lm in run.config.landmarks} if s.placement.use_landmarks else None
    max_gap = keyframe_gap_s(s.odometry.keyframe_interval_s)
    current = s
    covariance_done = False
    for i in range(s.batch.learn_sigmas_passes):
        try:
            learned = fit_sigmas(detection_residuals(run, est, landmarks, max_gap))
        except EstimationError as exc:
            log.warning("batch: sensor sigmas not learned (%s); the configured ones are kept", exc)
            break
        fits.append(learned.summary())
        current = replace(current, noise=learned.applied_to(current.noise))
        last = i == s.batch.learn_sigmas_passes - 1
        est = _estimate_batch_once(run, replace(current, batch=s.batch if last else no_cov), on_progress)
        covariance_done = last and s.batch.batch_covariance
    if s.batch.batch_covariance and not covariance_done:  # the loop stopped early: solve again with them
        est = _estimate_batch_once(run, replace(current, batch=s.batch), on_progress)
    est.info["learned_sigmas"] = fits
    return SwarmEstimate("batch", est.trajectories, time.perf_counter() - t_start, est.info)


def progress_passes(settings: EstimatorSettings) -> int:
    """How many times :func:`estimate_batch` with ``settings`` reports the run's events to its
    ``on_progress`` (a progress bar's total is that times the events)."""
    b = settings.batch
    return 1 + (b.learn_sigmas_passes if b.learn_sigmas else 0)


def _estimate_batch_once(
    run: RunLog, s: EstimatorSettings, on_progress: Callable[[int], None] | None = None
) -> SwarmEstimate:
    """One batch solve of ``run`` with settings ``s`` (:func:`estimate_batch` without learning)."""
    t_start = time.perf_counter()
    b = s.batch
    if b.batch_init == "live":
        interval = b.batch_init_update_interval_s
        if b.batch_init_lag_s is not None:
            interval = min(interval, 0.5 * b.batch_init_lag_s)
        causal = replace(
            s,
            isam2=replace(
                s.isam2,
                fixed_lag_s=b.batch_init_lag_s,
                live_covariance=False,
                marginalize_between_updates=False,
                learn_sigmas_every_s=0.0,  # batch's own sigmas throughout (the ones it learned, if so)
            ),
        )
        live = IncrementalSmoother(run.config, causal, keep_graph=True, update_interval_s=interval)
        live.compute_nis = False  # batch takes its own at the solution
        live.feed_log(run.odometry_by_robot(), run.scans, on_progress)
        live.finish()
        builder, graph, detection_index = live.builder, live.all_factors, live.all_detection_index
        initial = live.current_values() if live.updates else gtsam.Values()
        info: dict[str, Any] = live.info()
        if b.batch_init_lag_s is not None and info["counts"].get("dropped_outside_lag"):
            log.warning(
                "batch: %d detections arrived more than batch_init_lag_s (%.1f s) late and are left out; "
                "raise batch_init_lag_s to keep them",
                info["counts"]["dropped_outside_lag"],
                b.batch_init_lag_s,
            )
    else:
        builder, graph, initial, detection_index = _build_graph(run, replace(s, fixed_lag_s=None), on_progress)
        joined = builder.connected_robots()
        info = {
            "counts": dict(builder.counts),
            "factors_added": int(graph.size()),
            "robots_estimated": joined,
            "robots_not_placed": sorted(set(run.config.robot_ids) - set(joined)),
            "reference_robot": builder.reference_robot,
            "pending_detections": builder.pending_count(),
        }
    if graph.size() == 0:
        log.warning("batch: no robot could be placed; empty estimate")
        return SwarmEstimate("batch", {}, time.perf_counter() - t_start, info)
    result, lm_info = solve_lm(graph, initial, b.batch_max_iterations, b.batch_relative_tolerance)
    info.update(lm_info)
    # NIS of every detection factor at the solution (graph.residuals)
    info["consistency"] = nis_of((graph.at(i) for i in detection_index), result).summary()
    marginals = None
    if b.batch_covariance:
        try:
            marginals = gtsam.Marginals(graph, result)
        except RuntimeError as exc:
            log.warning("batch: marginal covariances unavailable: %s", exc)
    if builder.scale_keys:  # self-calibration variables (swarm_fg.graph.selfcal)

        def _cov(key):
            try:
                return np.asarray(marginals.marginalCovariance(key)) if marginals is not None else None
            except RuntimeError:
                return None

        info.update(read_scales(run.config.robot_ids, result.exists, result.atVector, _cov))
    if builder.associator is not None:
        info["association"] = builder.associator.summary()
    trajs: dict[int, RobotTrajectory] = {}
    n_kf = 0
    scale = s.noise.covariance_scale_for(bool(builder.landmarks))  # consistency calibration (app.covcal)
    for rid in builder.connected_robots():
        kfs = builder.keyframes_of(rid)
        poses = np.empty((len(kfs), 3))
        cov = np.empty((len(kfs), 3, 3)) if marginals is not None else None
        for i, kf in enumerate(kfs):
            p = result.atPose2(kf.key)
            poses[i] = (p.x(), p.y(), p.theta())
            if cov is not None:
                cov[i] = scale * world_covariance(p.theta(), marginals.marginalCovariance(kf.key))
        trajs[rid] = RobotTrajectory(rid, np.array([kf.t for kf in kfs]), poses, cov)
        n_kf += len(kfs)
    info["keyframes"] = n_kf
    return SwarmEstimate("batch", trajs, time.perf_counter() - t_start, info)
