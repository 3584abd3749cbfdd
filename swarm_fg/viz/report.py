"""Comparison report: summary.json, report.md and matplotlib figures (Agg, no window).

Files written into the report folder:

* ``summary.json``: :meth:`swarm_fg.app.compare.Comparison.summary` (per method: the headline
  errors, the NEES kinds and NIS, runtime, status and the method's own figures);
* ``report.md``: a markdown table of the methods plus notes (initialisation, divergence,
  failures, dropped detections);
* ``error_vs_time.png``: mean aligned position error of every method against time on one axis
  (the paper's Fig. 5), plus the absolute error in landmark mode;
* ``trajectories.png``: truth (grey) and each method's estimate, one panel per method, each
  estimate sample aligned with that time's best fit (unaligned in landmark mode);
* ``error_distribution.png``: empirical CDF of the per-(time, robot) aligned position errors.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..core.atomic import render_figure, write_files
from ..core.errors import InputError
from ..metrics import interpolate_trajectory, truth_arrays
from ..metrics.alignment import apply_se2

__all__ = [
    "write_report",
    "report_paths",
    "REPORT_KINDS",
    "markdown_table",
    "markdown_report",
    "decentral_section",
    "FIGURES",
]

#: Figure files written by :func:`write_report`.
FIGURES = ("error_vs_time.png", "trajectories.png", "error_distribution.png")

_COLUMNS = (
    ("mean_position_error_m", "mean err [m]", 3),
    ("rmse_position_error_m", "RMSE [m]", 3),
    ("p95_position_error_m", "p95 [m]", 3),
    ("mean_heading_error_rad", "heading [rad]", 3),
    ("nees_mean", "NEES (dim 2)", 2),
    ("nees_alignment_corrected", "NEES align-corr", 2),
    ("nis_mean", "NIS / dof", 2),
    ("runtime_s", "runtime [s]", 2),
)


def _fmt(v: Any, digits: int) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


def markdown_table(summary: dict[str, Any]) -> str:
    """The methods of a comparison ``summary`` (Comparison.summary()) as a markdown table."""
    cols = list(_COLUMNS)
    if summary.get("mode") == "landmark":
        cols.insert(1, ("mean_absolute_position_error_m", "mean abs err [m]", 3))
        cols.insert(cols.index(("nees_mean", "NEES (dim 2)", 2)), ("nees_absolute_mean", "NEES abs", 2))
    head = "| method | status | " + " | ".join(c[1] for c in cols) + " |"
    sep = "|---|---|" + "---:|" * len(cols)
    lines = [head, sep]
    for name, d in summary["methods"].items():
        lines.append(f"| {name} | {d['status']} | " + " | ".join(_fmt(d.get(k), n) for k, _, n in cols) + " |")
    return "\n".join(lines)


def markdown_report(summary: dict[str, Any], title: str = "Comparison") -> str:
    """The whole report.md text for a comparison ``summary``."""
    out = [f"# {title}", ""]
    mode = summary.get("mode", "relative")
    out.append(
        f"Run: source `{summary.get('source')}`, scenario `{summary.get('scenario')}`, seed {summary.get('seed')}, "
        f"robots {summary.get('robots')}. Mode: **{mode}** "
        + (
            "(anchors used; absolute error beside the aligned one)."
            if mode == "landmark"
            else "(robot-to-robot only; errors after a best-fit SE(2) alignment per time)."
        )
    )
    out.append(
        f"Errors are evaluated every {summary.get('evaluation_interval_s')} s over all (time, robot) samples; "
        "NEES is the position NEES (dimension 2; 2 when the covariances are right): in the estimate's gauge frame "
        "when it names one (a relative-mode smoother), else in the aligned frame; NEES align-corr is the aligned "
        "NEES per degree of freedom left after alignment (scaled to dimension 2)"
        + ("; NEES abs the unaligned one in the anchors' frame" if mode == "landmark" else "")
        + ". NIS / dof is the estimator's own check, without truth: the mean normalized residual squared of its "
        "inlier detection factors per degree of freedom (about 0.95 when the measurement sigmas are right; "
        "docs/evaluation.md)."
    )
    out += ["", markdown_table(summary), "", "## Notes", ""]
    init = summary.get("initialisation") or {}
    if init:
        t = init.get("t_ref_s")
        out.append(
            f"- Initialisation (direct estimation): {init.get('status')} at t = {_fmt(t, 2)} s: {init.get('message', '')}"
        )
    for name, d in summary["methods"].items():
        if d["status"] == "failed":
            out.append(f"- **{name} failed**: {d.get('message')}")
        elif d["status"] == "diverged":
            out.append(f"- **{name} diverged**: {d.get('message')}")
        info = d.get("info") or {}
        dropped = info.get("dropped")
        if isinstance(dropped, dict) and any(v for v in dropped.values()):
            out.append(f"- {name} dropped detections: " + ", ".join(f"{k} {v}" for k, v in dropped.items() if v))
        counts = info.get("counts")
        if isinstance(counts, dict):
            drops = {k[len("dropped_") :]: v for k, v in counts.items() if k.startswith("dropped_") and v}
            if drops:
                out.append(f"- {name} dropped detections: " + ", ".join(f"{k} {v}" for k, v in drops.items()))
        for key in ("rejected_updates", "covariance_resets", "joined_late", "never_initialised", "robots_not_placed"):
            v = info.get(key)
            if v:
                out.append(f"- {name} {key.replace('_', ' ')}: {v}")
        fits = info.get("learned_sigmas")
        if isinstance(fits, list) and fits:
            f = fits[-1]
            when = f" (the last of {len(fits)} online fits, at {_fmt(f.get('t_s'), 0)} s)" if "t_s" in f else ""
            out.append(
                f"- {name} sensor sigmas learned from its own residuals{when}: range "
                f"{_fmt(f.get('sigma_range_m'), 4)} m + {_fmt(f.get('sigma_range_per_m'), 4)} x range, bearing "
                f"{_fmt(f.get('sigma_bearing_rad'), 4)} rad ({f.get('n_detections')} detections)"
            )
        if name == "direct" and info:
            out.append(
                f"- direct: {info.get('rounds')} rounds of {_fmt(info.get('round_s'), 2)} s: {info.get('ok')} ok, "
                f"{info.get('under_determined')} under-determined, {info.get('failed')} failed, {info.get('empty')} empty"
            )
    det = summary.get("detections") or {}
    if det:
        out.append("- Detections in the log: " + ", ".join(f"{k} {v}" for k, v in det.items()))
    out += decentral_section(summary)
    out += ["", "## Figures", ""]
    out += [f"![{f}]({f})" for f in FIGURES]
    return "\n".join(out) + "\n"


def decentral_section(summary: dict[str, Any]) -> list[str]:
    """report.md lines for the decentralized methods of ``summary`` (those whose info has the
    view figures of :func:`swarm_fg.decentral.from_log.view_figures`): per robot, the RMS error
    of its aligned view of its neighbourhood (m) and its bit rate on air (bit/s), then the
    neighbours' agreement and the bandwidth budget; no lines without such a method."""
    out: list[str] = []
    for name, d in summary["methods"].items():
        info = d.get("info") or {}
        views, bits = info.get("view_rms_m"), info.get("bits_per_s") or {}
        if not isinstance(views, dict):
            continue
        out += [
            "",
            f"## {name}: each robot's own view",
            "",
            (
                "Each robot's view of its neighbourhood (itself and the robots it has heard of), aligned to the truth "
                "at every view instant: RMS error over the view's robots, mean over the views; its bit rate on air "
                "(framing included)."
            ),
            "",
            "| robot | view RMS [m] | on air [bit/s] |",
            "|---|---:|---:|",
        ]
        for rid in sorted(set(views) | set(bits), key=lambda r: int(r)):
            out.append(f"| {rid} | {_fmt(views.get(rid), 4)} | {_fmt(bits.get(rid), 0)} |")
        out += [
            "",
            (
                f"Neighbours' agreement {_fmt(info.get('agreement_rms_m'), 4)} m RMS over {info.get('agreement_pairs', 0)} "
                f"pairs of views; at most {_fmt(info.get('bits_per_s_max'), 0)} bit/s per robot against a budget of "
                f"{_fmt(info.get('budget_bps'), 0)} bit/s (the channel / robots). Who hears whom: "
                f"{info.get('radio_positions', 'the log ground truth')}."
            ),
        ]
    return out


def _new_figure(w: float, h: float, ncols: int = 1, nrows: int = 1) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _legend(ax: Any, **kw: Any) -> None:
    """A legend, if anything on ``ax`` is labelled (a method without a scored time draws nothing)."""
    if ax.get_legend_handles_labels()[1]:
        ax.legend(**kw)


def _scored(comparison: Any) -> list[tuple[str, Any]]:
    return [(n, r) for n, r in comparison.results.items() if r.metrics is not None]


def _error_vs_time(comparison: Any, path: Path) -> bytes:
    scored = _scored(comparison)
    absolute = comparison.landmarks
    fig, axes = _new_figure(9, 4.5 if not absolute else 7, 1, 2 if absolute else 1)
    ax = axes[0, 0]
    for name, r in scored:
        m = r.metrics
        label = name + ("" if r.status == "ok" else f" ({r.status})")
        ax.plot(m.times_s, m.mean_error_per_time_m, label=f"{label}: mean {m.mean_position_error_m:.3f} m", lw=1.3)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("mean aligned position error [m]")
    ax.set_title("Average error between estimated and true relative positions")
    ax.grid(alpha=0.3)
    ax.set_ylim(bottom=0)
    _legend(ax, fontsize=8)
    if absolute:
        ax2 = axes[1, 0]
        for name, r in scored:
            m = r.metrics
            if m.absolute_position_error_m is not None:
                ax2.plot(m.times_s, np.nanmean(m.absolute_position_error_m, axis=1), label=name, lw=1.3)
        ax2.set_xlabel("time [s]")
        ax2.set_ylabel("mean absolute position error [m]")
        ax2.grid(alpha=0.3)
        ax2.set_ylim(bottom=0)
        _legend(ax2, fontsize=8)
    fig.tight_layout()
    return render_figure(fig, path)


def _trajectories(comparison: Any, path: Path) -> bytes:
    scored = _scored(comparison)
    n = max(len(scored), 1)
    ncols = min(n, 3)
    nrows = int(math.ceil(n / ncols))
    fig, axes = _new_figure(4.2 * ncols, 4.2 * nrows, ncols, nrows)
    truth = truth_arrays(comparison.truth)
    robot_ids = sorted(truth)
    colors = {rid: f"C{i % 10}" for i, rid in enumerate(robot_ids)}
    for idx, (name, r) in enumerate(scored):
        ax = axes[idx // ncols, idx % ncols]
        for _, p in truth.values():
            ax.plot(p[:, 0], p[:, 1], color="0.6", lw=2.5, alpha=0.6)
        m = r.metrics
        for rid, tr in r.estimate.trajectories.items():
            pts = []
            for k, tk in enumerate(m.times_s):
                got = interpolate_trajectory(tr, float(tk))
                if got is None or not np.all(np.isfinite(m.alignments[k])):
                    continue
                if comparison.landmarks:
                    pts.append(got[0][:2])
                else:
                    a, tx, ty = m.alignments[k]
                    pts.append(apply_se2(a, np.array([tx, ty]), got[0][None, :2])[0])
            if pts:
                q = np.array(pts)
                ax.plot(q[:, 0], q[:, 1], ".-", color=colors.get(rid, "k"), ms=2.5, lw=0.8, label=f"robot {rid}")
        ax.set_title(
            f"{name}"
            + ("" if r.status == "ok" else f" ({r.status})")
            + (" (absolute)" if comparison.landmarks else " (aligned)")
        )
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
        if idx == 0:
            _legend(ax, fontsize=7, loc="best")
    for idx in range(len(scored), nrows * ncols):
        axes[idx // ncols, idx % ncols].set_visible(False)
    fig.suptitle("Trajectories: truth (grey) and estimates")
    fig.tight_layout()
    return render_figure(fig, path)


def _error_distribution(comparison: Any, path: Path) -> bytes:
    fig, axes = _new_figure(7, 4.5)
    ax = axes[0, 0]
    for name, r in _scored(comparison):
        e = r.metrics.position_error_m
        e = np.sort(e[np.isfinite(e)])
        if len(e):
            ax.plot(e, np.arange(1, len(e) + 1) / len(e), label=f"{name} (p95 {r.metrics.p95_position_error_m:.3f} m)")
    ax.set_xlabel("aligned position error [m]")
    ax.set_ylabel("fraction of (time, robot) samples")
    ax.set_title("Error distribution (empirical CDF)")
    ax.set_xscale("log")
    ax.grid(alpha=0.3, which="both")
    _legend(ax, fontsize=8)
    fig.tight_layout()
    return render_figure(fig, path)


def write_report(comparison: Any, out_dir: str | Path, title: str | None = None) -> dict[str, Path]:
    """Write summary.json, report.md and the figures of ``comparison`` into ``out_dir``.

    Creates the folder if needed; returns ``{"summary": ..., "report": ..., figure name: ...}``
    paths. The files are written together (:func:`swarm_fg.core.atomic.write_files`): all replaced
    or, on a failure, none; an existing file that is not the report's own kind is refused unless
    overwriting is allowed. Raises InputError when the folder cannot be created or written.
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create report folder {out}: {exc.strerror}") from None
    summary = comparison.summary()
    paths = report_paths(out)
    title = title or f"Comparison: {comparison.config.scenario or comparison.config.source}"
    files = [
        (paths["summary"], json.dumps(summary, indent=2) + "\n", "summary-json"),
        (paths["report"], markdown_report(summary, title), "report-md"),
    ]
    for fname, fn in zip(FIGURES, (_error_vs_time, _trajectories, _error_distribution)):
        files.append((paths[fname], fn(comparison, paths[fname]), "figure"))
    write_files(files)
    return paths


def report_paths(out_dir: str | Path) -> dict[str, Path]:
    """The files :func:`write_report` writes into ``out_dir``: ``{"summary", "report", figure name: path}``."""
    out = Path(out_dir)
    return {"summary": out / "summary.json", "report": out / "report.md", **{f: out / f for f in FIGURES}}


#: the kind (swarm_fg.core.atomic.KINDS) of each file of :func:`report_paths`
REPORT_KINDS = {"summary": "summary-json", "report": "report-md", **{f: "figure" for f in FIGURES}}
