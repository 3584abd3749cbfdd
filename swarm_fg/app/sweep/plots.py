"""Sweep figures: error and runtime against robot count per scenario, error against a swept parameter."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .tables import made_dir

__all__ = ["write_plots"]


def write_plots(rows: Sequence[Mapping[str, Any]], out_dir: str | os.PathLike[str]) -> list[Path]:
    """PNG figures (matplotlib, Agg) in ``out_dir``: per scenario, error and runtime vs robots.

    ``error_<scenario>.png`` / ``runtime_<scenario>.png``: mean position error and runtime vs
    robot count, one line per method and parameter point, error bars = std over seeds. With one
    swept numeric parameter also ``error_vs_<param>.png`` (one line per scenario/robots/method).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ...core.atomic import save_figure

    out = made_dir(out_dir)
    paths: list[Path] = []
    ok_rows = [r for r in rows if math.isfinite(r["mean_position_error_m_mean"]) or math.isfinite(r["runtime_s_mean"])]
    for scenario in sorted({r["scenario"] for r in ok_rows}):
        for metric, ylabel, name, logy in (
            ("mean_position_error_m", "mean position error (m)", "error", False),
            ("runtime_s", "runtime per run (s)", "runtime", True),
        ):
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            series: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
            for r in ok_rows:
                if r["scenario"] == scenario:
                    series.setdefault((r["method"], r["params"]), []).append(r)
            counts = sorted({r["robots"] for rs in series.values() for r in rs})
            step = min((b - a for a, b in zip(counts, counts[1:])), default=1.0)
            for i, ((method, label), rs) in enumerate(sorted(series.items())):
                rs = sorted(rs, key=lambda r: r["robots"])
                dodge = (i - (len(series) - 1) / 2) * 0.3 * step / max(len(series), 1)  # keep error bars apart
                x = [r["robots"] + dodge for r in rs]
                y = [r[f"{metric}_mean"] for r in rs]
                e = [0.0 if not math.isfinite(r[f"{metric}_std"]) else r[f"{metric}_std"] for r in rs]
                ax.errorbar(
                    x, y, yerr=e, marker="o", capsize=3, label=method if label == "defaults" else f"{method} {label}"
                )
            ax.set_xticks(counts)
            ax.set_xlabel("robots")
            ax.set_ylabel(ylabel)
            if logy:
                ax.set_yscale("log")
            ax.set_title(f"{scenario}: {ylabel} (mean ± std over seeds)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
            fig.tight_layout()
            p = out / f"{name}_{scenario}.png"
            try:
                save_figure(fig, p, dpi=100)
            finally:
                plt.close(fig)
            paths.append(p)
    varying = [
        k
        for k in {k for r in ok_rows for k in r}
        if k
        not in ("scenario", "robots", "duration_s", "params", "method", "runs", "ok", "diverged", "failed", "seeds")
        and not k.endswith(("_mean", "_std"))
    ]
    if len(varying) == 1:
        pname = varying[0]
        pts = [r for r in ok_rows if isinstance(r[pname], (int, float)) and not isinstance(r[pname], bool)]
        if len({r[pname] for r in pts}) > 1:
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
            for r in pts:
                groups.setdefault((r["scenario"], r["robots"], r["method"]), []).append(r)
            for (sc, n, method), rs in sorted(groups.items()):
                rs = sorted(rs, key=lambda r: r[pname])
                ax.errorbar(
                    [r[pname] for r in rs],
                    [r["mean_position_error_m_mean"] for r in rs],
                    yerr=[
                        0.0 if not math.isfinite(r["mean_position_error_m_std"]) else r["mean_position_error_m_std"]
                        for r in rs
                    ],
                    marker="o",
                    capsize=3,
                    label=f"{sc} x{n} {method}",
                )
            ax.set_xlabel(pname)
            ax.set_ylabel("mean position error (m)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
            fig.tight_layout()
            p = out / f"error_vs_{pname.replace('.', '_')}.png"
            try:
                save_figure(fig, p, dpi=100)
            finally:
                plt.close(fig)
            paths.append(p)
    return paths
