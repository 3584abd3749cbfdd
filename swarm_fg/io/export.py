"""Trajectory export: one CSV of every robot's poses, and TUM files (one per robot) for evo.

Each file is written atomically (:mod:`swarm_fg.core.atomic`): an existing file is replaced only
if it is a CSV / TUM file of the kind written here (or with ``--force``).

CSV columns: ``t_s, robot, x_m, y_m, theta_rad`` then the world-frame covariance row-major
``cov_xx .. cov_tt`` (empty when the method gives none). TUM: ``t x y z qx qy qz qw`` per line,
planar (z = 0, rotation about z by theta), which ``evo_traj tum`` / ``evo_ape tum`` read directly
(evo's reader: space-separated, 8 columns, ``#`` comments, increasing times). Positions are
written to 1e-9 m, times to 1e-6 s.

The readers (:func:`read_trajectory_file`) take back what the writers wrote and also files of
other tools: TUM files (robot id from a ``..._robot<id>.tum`` / ``..._<id>.tum`` name) and CSV
files with a header naming ``t_s`` (or ``t``/``timestamp``), ``x_m``, ``y_m``, ``theta_rad``
(or ``x``, ``y``, ``theta``/``yaw``), optionally ``robot`` and the nine ``cov_..`` columns.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from pathlib import Path

from ..core.atomic import write_file
from ..core.errors import InputError
from ..core.estimate import SwarmEstimate

__all__ = [
    "write_csv",
    "write_tum",
    "write_robot_csvs",
    "read_tum",
    "tum_paths",
    "robot_file_name",
    "read_trajectory_file",
    "ROBOT_FILE",
    "write_scales_csv",
    "SCALE_QUANTITIES",
]

_COV_NAMES = ("cov_xx", "cov_xy", "cov_xt", "cov_yx", "cov_yy", "cov_yt", "cov_tx", "cov_ty", "cov_tt")


def _dir(path: str | os.PathLike[str]) -> Path:
    d = Path(path)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create output folder {d}: {exc.strerror}") from None
    return d


def write_csv(estimate: SwarmEstimate, folder: str | os.PathLike[str], name: str | None = None) -> Path:
    """Write ``<folder>/<name or method>.csv`` with all robots' poses in time order; returns its path."""
    path = _dir(folder) / f"{name or estimate.method}.csv"
    rows = []
    for rid, tr in estimate.trajectories.items():
        for k in range(len(tr.t)):
            cov = [f"{c:.9g}" for c in tr.cov[k].ravel()] if tr.cov is not None else [""] * 9
            rows.append(
                (
                    float(tr.t[k]),
                    rid,
                    [
                        f"{tr.t[k]:.6f}",
                        str(rid),
                        f"{tr.poses[k, 0]:.6f}",
                        f"{tr.poses[k, 1]:.6f}",
                        f"{tr.poses[k, 2]:.6f}",
                        *cov,
                    ],
                )
            )
    rows.sort(key=lambda r: (r[0], r[1]))
    text = io.StringIO(newline="")
    w = csv.writer(text)
    w.writerow(["t_s", "robot", "x_m", "y_m", "theta_rad", *_COV_NAMES])
    for _, _, row in rows:
        w.writerow(row)
    return write_file(path, text.getvalue(), "csv")


def write_tum(estimate: SwarmEstimate, folder: str | os.PathLike[str], prefix: str | None = None) -> list[Path]:
    """Write one TUM trajectory per robot, ``<folder>/<prefix or method>_robot<id>.tum``; returns the paths."""
    d = _dir(folder)
    out = []
    for rid in sorted(estimate.trajectories):
        tr = estimate.trajectories[rid]
        path = d / f"{prefix or estimate.method}_robot{rid}.tum"
        lines = []
        for k in range(len(tr.t)):
            x, y, th = tr.poses[k]
            lines.append(f"{tr.t[k]:.6f} {x:.9f} {y:.9f} 0.0 0.0 0.0 {math.sin(th / 2):.12f} {math.cos(th / 2):.12f}\n")
        out.append(write_file(path, "".join(lines), "tum"))
    return out


def _csv_rows(tr) -> list[list[str]]:
    rows = []
    for k in range(len(tr.t)):
        cov = [f"{c:.12g}" for c in tr.cov[k].ravel()] if tr.cov is not None else [""] * 9
        rows.append(
            [
                f"{tr.t[k]:.6f}",
                str(tr.robot),
                f"{tr.poses[k, 0]:.9f}",
                f"{tr.poses[k, 1]:.9f}",
                f"{tr.poses[k, 2]:.12f}",
                *cov,
            ]
        )
    return rows


def write_robot_csvs(estimate: SwarmEstimate, folder: str | os.PathLike[str], prefix: str | None = None) -> list[Path]:
    """Write one CSV per robot, ``<folder>/<prefix or method>_robot<id>.csv`` (the columns of
    :func:`write_csv`, covariance included when the method gives one); returns the paths."""
    d = _dir(folder)
    out = []
    for rid in sorted(estimate.trajectories):
        text = io.StringIO(newline="")
        w = csv.writer(text)
        w.writerow(["t_s", "robot", "x_m", "y_m", "theta_rad", *_COV_NAMES])
        w.writerows(_csv_rows(estimate.trajectories[rid]))
        out.append(write_file(d / robot_file_name(prefix or estimate.method, rid, "csv"), text.getvalue(), "csv"))
    return out


#: a per-robot file name: ``<method>_robot<id>.<ext>`` (also ``<method>_<id>``, ``robot<id>``)
ROBOT_FILE = re.compile(r"^(?:(?P<method>.*?)_)?(?:robot)?(?P<robot>\d+)\.(?P<ext>tum|txt|csv)$", re.IGNORECASE)


def robot_file_name(method: str, robot: int, ext: str) -> str:
    """``<method>_robot<id>.<ext>``, the method's characters outside ``[A-Za-z0-9._-]`` made ``_``."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", method) or "estimate"
    return f"{safe}_robot{robot}.{ext}"


_COLUMNS = {
    "t": ("t_s", "t", "time", "timestamp", "stamp", "time_s"),
    "x": ("x_m", "x"),
    "y": ("y_m", "y"),
    "theta": ("theta_rad", "theta", "yaw", "yaw_rad", "heading"),
}


def _robot_from_name(path: Path) -> int | None:
    m = ROBOT_FILE.match(path.name)
    return int(m.group("robot")) if m else None


def read_trajectory_file(path: str | os.PathLike[str], max_rows: int = 10_000_000):
    """Rows of a TUM or CSV trajectory file: a list of (robot, t_s, x_m, y_m, theta_rad, cov or
    None), in file order. The robot comes from a ``robot`` column, else from the file name
    (``..._robot<id>.tum``); InputError (one line, naming the file and row) for a file it cannot read."""
    p = Path(path)
    name_id = _robot_from_name(p)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {p}: {getattr(exc, 'strerror', None) or exc}") from None
    rows: list[tuple[int, float, float, float, float, tuple[float, ...] | None]] = []
    if p.suffix.lower() == ".csv":
        reader = csv.reader(io.StringIO(text))
        header = next(reader, None)
        if header is None:
            raise InputError(f"{p} is empty: a CSV estimate needs a header (t_s, x_m, y_m, theta_rad[, robot])")
        names = [h.strip().lower() for h in header]
        col = {}
        for key, options in _COLUMNS.items():
            found = [names.index(o) for o in options if o in names]
            if not found:
                raise InputError(f"{p}: no {options[0]} column in the header (columns: {', '.join(names)})")
            col[key] = found[0]
        rcol = names.index("robot") if "robot" in names else None
        if rcol is None and name_id is None:
            raise InputError(f"{p}: no robot column and no robot id in the file name (NAME_robot<id>.csv)")
        ccols = [names.index(c) for c in _COV_NAMES] if all(c in names for c in _COV_NAMES) else None
        for lineno, r in enumerate(reader, start=2):
            if not r or not "".join(r).strip():
                continue
            try:
                rid = int(r[rcol]) if rcol is not None else name_id
                vals = [float(r[col[k]]) for k in ("t", "x", "y", "theta")]
                cov = None
                if ccols is not None and all(r[c].strip() for c in ccols):
                    cov = tuple(float(r[c]) for c in ccols)
            except (ValueError, IndexError):
                raise InputError(f"{p} row {lineno}: not a number where one is expected") from None
            assert rid is not None  # (a file with neither robot column nor id in its name was refused above)
            rows.append((rid, vals[0], vals[1], vals[2], vals[3], cov))
            if len(rows) > max_rows:
                raise InputError(f"{p}: more than {max_rows} rows")
    else:
        if name_id is None:
            raise InputError(f"{p}: no robot id in the file name (name TUM files NAME_robot<id>.tum)")
        for lineno, line in enumerate(text.splitlines(), start=1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            parts = line.replace(",", " ").split()
            try:
                if len(parts) != 8:
                    raise ValueError
                t, x, y, _z, _qx, _qy, qz, qw = (float(v) for v in parts)
            except ValueError:
                raise InputError(f"{p} line {lineno}: not a TUM row (t x y z qx qy qz qw)") from None
            rows.append((name_id, t, x, y, 2.0 * math.atan2(qz, qw), None))
            if len(rows) > max_rows:
                raise InputError(f"{p}: more than {max_rows} rows")
    for row in rows:
        if not all(math.isfinite(v) for v in row[1:5]) or (
            row[5] is not None and not all(math.isfinite(v) for v in row[5])
        ):
            raise InputError(f"{p}: a row at t = {row[1]} holds a value that is not finite")
    return rows


#: scale name -> the quantities of its (value, sigma) pairs, in order
SCALE_QUANTITIES = {
    "range_scale": ("range_scale",),
    "beacon_scale": ("beacon_scale",),
    "odometry_scale": ("odometry_scale_forward", "odometry_scale_angular"),
}


def write_scales_csv(scales: dict, path: str | os.PathLike[str]) -> Path:
    """Write self-calibration scales (``{name: {robot: [value, sigma, ...]}}``, as ``batch
    --self-calibrate`` stores them) as ``robot,quantity,value,sigma`` rows; returns the path."""
    p = Path(path)
    _dir(p.parent)
    text = io.StringIO(newline="")
    w = csv.writer(text)
    w.writerow(["robot", "quantity", "value", "sigma"])
    for name, by_robot in scales.items():
        names = SCALE_QUANTITIES.get(name, (name,))
        for rid in sorted(by_robot, key=int):
            v = list(by_robot[rid])
            for i, q in enumerate(names):
                if 2 * i + 1 < len(v):
                    w.writerow([int(rid), q, f"{float(v[2 * i]):.9g}", f"{float(v[2 * i + 1]):.9g}"])
    return write_file(p, text.getvalue(), "scales-csv")


def tum_paths(folder: str | os.PathLike[str], prefix: str, robot_ids) -> list[Path]:
    """The files :func:`write_tum` writes into ``folder`` for these robots (to check them before the work)."""
    return [Path(folder) / f"{prefix}_robot{rid}.tum" for rid in sorted(robot_ids)]


def read_tum(path: str | os.PathLike[str]) -> list[tuple[float, float, float, float]]:
    """Read a planar TUM file back as (t_s, x_m, y_m, theta_rad) rows."""
    rows = []
    with open(path) as f:
        for line in f:
            if not line.strip() or line.startswith("#"):
                continue
            t, x, y, _z, _qx, _qy, qz, qw = (float(v) for v in line.split())
            rows.append((t, x, y, 2.0 * math.atan2(qz, qw)))
    return rows
