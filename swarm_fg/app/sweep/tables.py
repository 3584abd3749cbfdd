"""Sweep results as numbers: the comparable part of a record, the per-cell aggregate over seeds,
and the ``sweep.csv`` / ``sweep.md`` tables."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...core.errors import InputError
from .spec import RunSpec

__all__ = ["METRICS", "comparable", "aggregate", "write_tables", "made_dir"]

#: Per-method numbers of a comparison summary that are averaged over seeds (m, rad, -, s).
METRICS: tuple[str, ...] = (
    "mean_position_error_m",
    "rmse_position_error_m",
    "p95_position_error_m",
    "max_position_error_m",
    "mean_heading_error_rad",
    "mean_pairwise_distance_error_m",
    "nees_mean",
    "runtime_s",
)


def comparable(record: Mapping[str, Any]) -> dict[str, Any]:
    """The part of a record that must not depend on where or when it ran (no timings, hosts)."""
    out: dict[str, Any] = {"key": record["key"], "status": record["status"], "error": record.get("error", "")}
    summary = record.get("summary") or {}
    methods = {}
    for name, m in (summary.get("methods") or {}).items():
        methods[name] = {
            k: m.get(k)
            for k in (
                "status",
                *[x for x in METRICS if x != "runtime_s"],
                "nees_alignment_corrected",
                "evaluated_samples",
                "per_robot_mean_position_error_m",
            )
        }
    out["methods"] = methods
    out["detections"] = summary.get("detections")
    return out


def _cell_label(params: Iterable[tuple[str, Any]]) -> str:
    return " ".join(f"{k}={v}" for k, v in params) or "defaults"


def aggregate(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per (scenario, robots, duration, parameters, method): counts and mean/std over seeds.

    Row keys: ``scenario``, ``robots``, ``duration_s``, ``params`` (label), every parameter
    name, ``method``, ``runs`` (seeds), ``ok``, ``diverged``, ``failed`` (method failed or the
    whole run errored), ``seeds``, and ``<metric>_mean`` / ``<metric>_std`` for each of
    :data:`METRICS` over the runs where the metric is known (std with ddof=1, NaN for one run).
    """
    cells: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    specs: dict[tuple[Any, ...], RunSpec] = {}
    for rec in records:
        spec = RunSpec.from_dict(rec["spec"])
        cells.setdefault(spec.cell, []).append(rec)
        specs.setdefault(spec.cell, spec)
    param_names = sorted({k for s in specs.values() for k, _ in s.params})
    rows = []
    for cell, recs in cells.items():
        spec = specs[cell]
        for method in spec.methods:
            row: dict[str, Any] = {
                "scenario": spec.scenario,
                "robots": spec.robots,
                "duration_s": spec.duration_s,
                "params": _cell_label(spec.params),
            }
            pd = dict(spec.params)
            for name in param_names:
                row[name] = pd.get(name, "")
            row["method"] = method
            counts = {"ok": 0, "diverged": 0, "failed": 0}
            values: dict[str, list[float]] = {m: [] for m in METRICS}
            for rec in recs:
                m = ((rec.get("summary") or {}).get("methods") or {}).get(method) if rec.get("status") == "ok" else None
                if m is None:
                    counts["failed"] += 1
                    continue
                status = m.get("status")
                counts[status if status in counts else "failed"] += 1
                if status == "failed":
                    continue
                for k in METRICS:
                    v = m.get(k)
                    if isinstance(v, (int, float)) and math.isfinite(v):
                        values[k].append(float(v))
            row.update({"runs": len(recs), **counts, "seeds": " ".join(str(r["spec"]["seed"]) for r in recs)})
            for k, vals in values.items():
                a = np.asarray(vals)
                row[f"{k}_mean"] = float(a.mean()) if len(a) else float("nan")
                row[f"{k}_std"] = float(a.std(ddof=1)) if len(a) > 1 else float("nan")
            rows.append(row)
    rows.sort(key=lambda r: (r["scenario"], r["robots"], r["params"], r["method"]))
    return rows


def _fmt(v: Any, digits: int = 3) -> str:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


def write_tables(
    rows: Sequence[Mapping[str, Any]], out_dir: str | os.PathLike[str], header: str = ""
) -> dict[str, Path]:
    """Write ``sweep.csv`` (every column) and ``sweep.md`` (headline columns) into ``out_dir``."""
    import io

    from ...core.atomic import write_files

    out = made_dir(out_dir)
    csv_path, md_path = out / "sweep.csv", out / "sweep.md"
    cols = list(rows[0].keys()) if rows else ["scenario", "robots", "method"]
    fh = io.StringIO(newline="")
    w = csv.DictWriter(fh, fieldnames=cols)
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})
    md = ["# Sweep results", ""]
    if header:
        md += [header, ""]
    md += [
        (
            "Mean ± std over seeds; errors are relative (aligned) position/heading errors; runtime is the "
            "method's own compute time per run."
        ),
        "",
        (
            "| scenario | robots | parameters | method | runs | ok | diverged | failed | mean pos err (m) | "
            "p95 pos err (m) | heading err (rad) | NEES | runtime (s) |"
        ),
        "|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def pm(r: Mapping[str, Any], k: str, digits: int = 3) -> str:
        m, s = r[f"{k}_mean"], r[f"{k}_std"]
        if not math.isfinite(m):
            return "-"
        return f"{m:.{digits}f}" + (f" ± {s:.{digits}f}" if math.isfinite(s) else "")

    for r in rows:
        md.append(
            f"| {r['scenario']} | {r['robots']} | {r['params']} | {r['method']} | {r['runs']} | {r['ok']} | "
            f"{r['diverged']} | {r['failed']} | {pm(r, 'mean_position_error_m')} | {pm(r, 'p95_position_error_m')} | "
            f"{pm(r, 'mean_heading_error_rad')} | {pm(r, 'nees_mean', 2)} | {pm(r, 'runtime_s', 2)} |"
        )
    write_files([(csv_path, fh.getvalue(), "sweep-csv"), (md_path, "\n".join(md) + "\n", "sweep-md")])
    return {"csv": csv_path, "md": md_path}


def made_dir(out_dir: str | os.PathLike[str]) -> Path:
    """``out_dir``, created if missing; InputError if it cannot be."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create folder {out}: {exc.strerror}") from None
    return out
