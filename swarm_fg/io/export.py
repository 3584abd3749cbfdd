"""Trajectory export: one CSV of every robot's poses, and TUM files (one per robot) for evo.

Each file is written atomically (:mod:`swarm_fg.core.atomic`): an existing file is replaced only
if it is a CSV / TUM file of the kind written here (or with ``--force``).

CSV columns: ``t_s, robot, x_m, y_m, theta_rad`` then the world-frame covariance row-major
``cov_xx .. cov_tt`` (empty when the method gives none). TUM: ``t x y z qx qy qz qw`` per line,
planar (z = 0, rotation about z by theta), which ``evo_traj tum`` reads directly.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

from ..core.atomic import write_file
from ..core.errors import InputError
from ..core.estimate import SwarmEstimate

__all__ = ["write_csv", "write_tum", "read_tum", "tum_paths"]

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
            lines.append(f"{tr.t[k]:.6f} {x:.6f} {y:.6f} 0.0 0.0 0.0 {math.sin(th / 2):.9f} {math.cos(th / 2):.9f}\n")
        out.append(write_file(path, "".join(lines), "tum"))
    return out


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
