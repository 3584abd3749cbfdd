"""Ready-made estimates to score (``swarm-fg compare --estimates``): the ``/estimates/<method>``
channels of estimate logs, checked to be of the run scored; and trajectory files of any tool:
TUM folders or files and CSV files (:func:`swarm_fg.io.export.read_trajectory_file`).

Files carry no run identity: their robots must be robots of the run, and their times are the
run's (``time_base="run"``, s from the run's start) or Unix times (``"unix"``, shifted by the run's
``params["epoch_unix_s"]``). Rows of robots the run does not have, and rows outside the run's time
span (its first to last event), cannot be matched: they are dropped and counted in the
estimate's ``info["unmatched"]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = [
    "load_estimates",
    "check_same_run",
    "fed_by",
    "session_time_offset",
    "unmatched_lines",
    "TIME_BASES",
    "FILE_SUFFIXES",
]

#: how the times of trajectory files are read
TIME_BASES = ("run", "unix")
#: the suffixes read as trajectory files (TUM: .tum, .txt; CSV: .csv)
FILE_SUFFIXES = (".tum", ".txt", ".csv")


def fed_by(config, run_config) -> bool:
    """Whether ``config`` is of a live session (source serial) fed by the run ``run_config``: its
    registry, written by the run's pty gateway, named the run (``params["fed_by"]``: source,
    scenario, seed, duration) and every field it names matches."""
    ident = (config.params or {}).get("fed_by")
    if config.source != "serial" or run_config.source == "serial" or not isinstance(ident, dict) or not ident:
        return False
    if ident.get("source") != run_config.source:
        return False
    for key in ("scenario", "seed"):
        if key in ident and getattr(run_config, key) is not None and ident[key] != getattr(run_config, key):
            return False
    d = ident.get("duration_s")
    return d is None or run_config.duration_s is None or abs(float(d) - float(run_config.duration_s)) < 1e-6


def check_same_run(path: str, config, run_config) -> None:
    """InputError when the estimate log's stored run configuration ``config`` is not of the run
    scored (``run_config``): other robots, or a different source, scenario or seed where both say.
    A live session over a serial port is of the run only when its registry named the run
    (:func:`fed_by`)."""
    from ..core.errors import InputError

    ids, run_ids = sorted(config.robot_ids), sorted(run_config.robot_ids)
    if ids != run_ids:
        raise InputError(f"{path} estimates robots {ids}, the run has robots {run_ids}: not an estimate of this run")
    if fed_by(config, run_config):
        return
    ident = (config.params or {}).get("fed_by")
    if config.source == "serial" and isinstance(ident, dict) and ident:
        named = ", ".join(f"{k} {v!r}" for k, v in ident.items())
        raise InputError(
            f"{path} is a live session fed by a run with {named}; this run has source "
            f"{run_config.source!r}, scenario {run_config.scenario!r}, seed {run_config.seed!r}, "
            f"duration {run_config.duration_s!r}: not an estimate of this run"
        )
    for name, unset in (("source", "unknown"), ("scenario", None), ("seed", None)):
        mine, theirs = getattr(config, name), getattr(run_config, name)
        if mine != unset and theirs != unset and mine != theirs:
            raise InputError(
                f"{path} was estimated on a run with {name} {mine!r}, this run has {name} {theirs!r}: "
                "not an estimate of this run"
            )


def _run_span(run) -> tuple[float, float] | None:
    """First and last event time of the run (odometry, scans, ground truth), s."""
    ts = [s[k].t for s in (run.odometry, run.scans, run.ground_truth) if s for k in (0, -1)]
    return (min(ts), max(ts)) if ts else None


def _file_groups(path: Path) -> dict[str, list[Path]]:
    """method -> files: a folder's trajectory files grouped by their ``<method>_robot<id>`` prefix
    (the exported ground truth, ``truth_robot<id>``, left out), or one file as its own method."""
    from ..core.errors import InputError
    from ..io.export import ROBOT_FILE

    if not path.is_dir():
        m = ROBOT_FILE.match(path.name)
        return {(m.group("method") if m and m.group("method") else path.stem): [path]}
    groups: dict[tuple[str, str], list[Path]] = {}
    for f in sorted(path.iterdir()):
        if f.suffix.lower() not in FILE_SUFFIXES or not f.is_file() or f.name.endswith("_scales.csv"):
            continue  # (export's self-calibration scales are no trajectory)
        m = ROBOT_FILE.match(f.name)
        method = (m.group("method") or "estimate") if m else f.stem
        if method == "truth":
            continue
        kind = "csv" if f.suffix.lower() == ".csv" else "tum"
        groups.setdefault((method, kind), []).append(f)
    if not groups:
        raise InputError(f"--estimates {path} holds no trajectory files (.tum, .txt, .csv other than truth_robot<id>)")
    kinds: dict[str, int] = {}
    for method, _kind in groups:
        kinds[method] = kinds.get(method, 0) + 1
    return {(method if kinds[method] == 1 else f"{method}_{kind}"): files for (method, kind), files in groups.items()}


def _load_files(label: str, files: list[Path], run, time_base: str):
    """One SwarmEstimate named ``label`` from trajectory files, unmatched rows dropped and counted."""
    import numpy as np

    from ..core.errors import InputError
    from ..core.estimate import RobotTrajectory, SwarmEstimate
    from ..io.export import read_trajectory_file

    offset = 0.0
    if time_base == "unix":
        epoch = (run.config.params or {}).get("epoch_unix_s")
        if epoch is None:
            raise InputError(
                "--estimate-time unix: the run states no Unix time of its start (params epoch_unix_s); "
                "give the files' times from the run's start with --estimate-time run"
            )
        offset = float(epoch)
    robots = set(run.config.robot_ids)
    span = _run_span(run)
    rows: dict[int, dict[float, tuple]] = {}
    unmatched: dict[str, Any] = {"rows": 0, "other_robot": {}, "outside_run_time": {}}
    total = 0
    for f in files:
        for rid, t, x, y, th, cov in read_trajectory_file(f):
            total += 1
            t = t - offset
            if rid not in robots:
                unmatched["other_robot"][rid] = unmatched["other_robot"].get(rid, 0) + 1
            elif span is None or not (span[0] - 1e-6 <= t <= span[1] + 1e-6):
                d = unmatched["outside_run_time"].setdefault(rid, {"count": 0, "first_t_s": t, "last_t_s": t})
                d["count"] += 1
                d["first_t_s"], d["last_t_s"] = min(d["first_t_s"], t), max(d["last_t_s"], t)
            else:
                rows.setdefault(rid, {})[t] = (x, y, th, cov)  # a repeated time keeps the last row
                continue
            unmatched["rows"] += 1
    if not rows:
        hint = (
            " (are the times Unix times? --estimate-time unix)"
            if time_base == "run" and unmatched["outside_run_time"]
            else ""
        )
        raise InputError(
            f"--estimates {label}: none of its {total} rows matches the run's robots "
            f"{sorted(robots)} and time span{hint}"
        )
    trajs = {}
    for rid, by_t in rows.items():
        t = np.array(sorted(by_t))
        vals = [by_t[k] for k in t]
        poses = np.array([v[:3] for v in vals], dtype=float).reshape(-1, 3)
        cov = np.array([np.reshape(v[3], (3, 3)) for v in vals]) if all(v[3] is not None for v in vals) else None
        trajs[rid] = RobotTrajectory(rid, t, poses, cov)
    info = {"source": label, "rows": total, "time_base": time_base, "unmatched": unmatched}
    return SwarmEstimate(label, trajs, info=info)


def unmatched_lines(estimates: dict) -> list[str]:
    """One line per estimate with rows that could not be matched to the run (robot or time)."""
    out = []
    for name, est in estimates.items():
        u = est.info.get("unmatched") if isinstance(est.info, dict) else None
        if not u or not u["rows"]:
            continue
        parts = [f"robot {r}: {n} rows (not a robot of the run)" for r, n in sorted(u["other_robot"].items())]
        parts += [
            f"robot {r}: {d['count']} rows at {d['first_t_s']:.3f}..{d['last_t_s']:.3f} s (outside the run's time)"
            for r, d in sorted(u["outside_run_time"].items())
        ]
        out.append(f"{name}: {u['rows']} of {est.info['rows']} rows not matched, left out: " + "; ".join(parts))
    return out


def load_estimates(paths: list[str], taken: set[str], run_config=None, *, run=None, time_base: str = "run") -> dict:
    """Read every ``/estimates/<method>`` of the given logs, and the trajectories of TUM / CSV
    files and folders (needs ``run``, the RunLog scored, and ``time_base``), as SwarmEstimates named
    uniquely; with ``run_config``, refuse a log whose stored configuration is of another run."""
    from ..core.errors import InputError
    from ..core.estimate import SwarmEstimate
    from ..io.log import read_log

    if time_base not in TIME_BASES:
        raise InputError(f"unknown time base {time_base!r}; choose from {', '.join(TIME_BASES)}")
    if run is not None and run_config is None:
        run_config = run.config
    out = {}

    def unique(name: str, path: str) -> str:
        if name in taken or name in out:
            name = f"{name}@{path.rstrip('/').rsplit('/', 1)[-1]}"
        k, base = 2, name
        while name in taken or name in out:
            name, k = f"{base}#{k}", k + 1
        return name

    for path in paths:
        p = Path(path)
        if p.is_dir() or p.suffix.lower() in FILE_SUFFIXES:
            if run is None:
                raise InputError(f"--estimates {path}: trajectory files need the run they are scored on")
            for method, files in _file_groups(p).items():
                name = unique(method, path)
                out[name] = _load_files(name, files, run, time_base)
            continue
        log = read_log(path)
        if not log.estimates:
            raise InputError(f"{path} holds no estimates (/estimates/<method> channels)")
        if run_config is not None:
            check_same_run(path, log.config, run_config)
        time_map = None
        if run is not None and fed_by(log.config, run.config):
            time_map = session_time_offset(log, run)
        for method, events in log.estimates.items():
            name = unique(method, path)
            est = SwarmEstimate.from_pose_events(method, events)
            if time_map is not None:
                est = _shifted(est, time_map["offset_s"])
                est.info["time_map"] = dict(time_map)
            out[name] = est
    return out


def _shifted(est, offset_s: float):
    """``est`` with every time minus ``offset_s``."""
    from ..core.estimate import RobotTrajectory, SwarmEstimate

    return SwarmEstimate(
        est.method,
        {r: RobotTrajectory(r, tr.t - offset_s, tr.poses, tr.cov) for r, tr in est.trajectories.items()},
        est.runtime_s,
        dict(est.info),
    )


def session_time_offset(session, run) -> dict:
    """The host clock of a live session minus the run's time, s: how its times map onto the run's.

    With the session's decoded scans (a ``track --record`` log): the median over scans of host
    time minus run time, the i-th scan of each robot on both sides paired (a scan's time is its
    sweep's report, on the robot's clock in the run and on the host's clock in the session).
    Without them (``track --out`` only): 0, since the pty gateway starts its playback when the
    host opens the port and the host's clock starts there too."""
    import numpy as np

    host: dict[int, list[float]] = {}
    for s in session.scans:
        host.setdefault(s.robot, []).append(s.t)
    count: dict[int, int] = {}
    gaps = []
    for s in run.scans:
        i = count.get(s.robot, 0)
        count[s.robot] = i + 1
        if i < len(host.get(s.robot, ())):
            gaps.append(host[s.robot][i] - s.t)
    if gaps:
        return {"offset_s": float(np.median(gaps)), "from": f"{len(gaps)} scans paired"}
    return {"offset_s": 0.0, "from": "playback started when the port opened"}
