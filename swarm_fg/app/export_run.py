"""Every estimate of a log, and its ground truth, as per-robot TUM and CSV files (``swarm-fg export``).

A log's estimates are its ``/estimates/<method>`` channels (the live tracker's ``isam2``, ``batch``,
``ukf``, anything written into a log); its ground truth is exported as the method ``truth``. Each
method gives one file per robot, ``<method>_robot<id>.tum`` / ``.csv`` (the CSV with the
world-frame covariance where the method gives one), written by :mod:`swarm_fg.io.export`.
Self-calibration scales a log carries (``params["self_calibration"]``, written by ``batch
--self-calibrate``) go to ``<method>_scales.csv`` beside the CSV files (``robot, quantity, value,
sigma``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.estimate import RobotTrajectory, SwarmEstimate
from ..core.run import RunLog

__all__ = ["TRUTH", "truth_estimate", "run_estimates", "run_scales", "export_paths", "export_run"]

#: the name the ground truth is exported under
TRUTH = "truth"


def truth_estimate(run: RunLog) -> SwarmEstimate:
    """The run's ground truth as a SwarmEstimate named ``truth`` (no covariance); repeated
    times of one robot keep their last pose (TUM readers need increasing times)."""
    by_robot: dict[int, dict[float, tuple[float, float, float]]] = {}
    for g in run.ground_truth:
        by_robot.setdefault(g.robot, {})[float(g.t)] = (g.x_m, g.y_m, g.theta_rad)
    trajs = {}
    for rid, rows in by_robot.items():
        t = np.array(sorted(rows))
        trajs[rid] = RobotTrajectory(rid, t, np.array([rows[k] for k in t], dtype=float).reshape(-1, 3))
    return SwarmEstimate(TRUTH, trajs)


def run_estimates(run: RunLog, methods: Sequence[str] | None = None) -> dict[str, SwarmEstimate]:
    """The run's estimates by method (its ground truth as ``truth``), all of them or the ``methods``
    named; InputError for a method the log does not hold, or a log with nothing to export."""
    available = dict(run.estimates)
    out: dict[str, SwarmEstimate] = {}
    names = list(methods) if methods else [*sorted(available), *([TRUTH] if run.ground_truth else [])]
    for name in names:
        if name == TRUTH and run.ground_truth and name not in available:
            out[name] = truth_estimate(run)
        elif name in available:
            out[name] = SwarmEstimate.from_pose_events(name, available[name])
        else:
            have = [*sorted(available), *([TRUTH] if run.ground_truth else [])]
            raise InputError(f"the log holds no {name!r} estimate (it holds: {', '.join(have) or 'none'})")
    if not out:
        raise InputError("the log holds no estimates (/estimates/<method>) and no ground truth: nothing to export")
    for est in out.values():
        for rid, tr in list(est.trajectories.items()):
            keep = np.concatenate([[True], np.diff(tr.t) > 0]) if len(tr.t) else np.zeros(0, bool)
            if not keep.all():  # equal times: the last one (TUM needs increasing times)
                last = np.concatenate([np.diff(tr.t) > 0, [True]])
                est.trajectories[rid] = RobotTrajectory(
                    rid, tr.t[last], tr.poses[last], None if tr.cov is None else tr.cov[last]
                )
    return out


def run_scales(run: RunLog, methods: Sequence[str] | None = None) -> dict[str, dict]:
    """The self-calibration scales the log carries, by method (all, or those of ``methods``)."""
    cal = (run.config.params or {}).get("self_calibration") or {}
    if not isinstance(cal, dict):
        return {}
    return {m: v for m, v in cal.items() if isinstance(v, dict) and (not methods or m in methods)}


def _scales_path(csv_dir, method: str) -> Path:
    from ..io.export import robot_file_name

    return Path(csv_dir) / (robot_file_name(method, 0, "x")[: -len("_robot0.x")] + "_scales.csv")


def export_paths(
    estimates: dict[str, SwarmEstimate],
    tum_dir: str | os.PathLike[str] | None,
    csv_dir: str | os.PathLike[str] | None,
    scales: dict | None = None,
) -> list[tuple[Path, str]]:
    """The (path, kind) of every file :func:`export_run` writes (to check them before the work)."""
    from ..io.export import robot_file_name

    out = []
    if csv_dir is not None:
        out += [(_scales_path(csv_dir, m), "scales-csv") for m in (scales or {})]
    for folder, ext in ((tum_dir, "tum"), (csv_dir, "csv")):
        if folder is None:
            continue
        for name, est in estimates.items():
            out += [(Path(folder) / robot_file_name(name, rid, ext), ext) for rid in sorted(est.trajectories)]
    return out


def export_run(
    estimates: dict[str, SwarmEstimate],
    tum_dir: str | os.PathLike[str] | None = None,
    csv_dir: str | os.PathLike[str] | None = None,
    scales: dict | None = None,
) -> list[Path]:
    """Write every estimate's per-robot TUM files into ``tum_dir`` and CSV files into ``csv_dir``
    (with the ``scales`` of :func:`run_scales` as ``<method>_scales.csv``); returns the paths written."""
    from ..io.export import robot_file_name, write_robot_csvs, write_scales_csv, write_tum

    out: list[Path] = []
    if csv_dir is not None:
        out += [write_scales_csv(v, _scales_path(csv_dir, m)) for m, v in (scales or {}).items()]
    for name, est in estimates.items():
        prefix = Path(robot_file_name(name, 0, "x")).name[: -len("_robot0.x")]
        if tum_dir is not None:
            out += write_tum(est, tum_dir, prefix)
        if csv_dir is not None:
            out += write_robot_csvs(est, csv_dir, prefix)
    return out
