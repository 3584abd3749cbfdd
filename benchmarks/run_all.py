"""Run every benchmarks/bench_*.py in one go and write benchmarks/RESULTS.md.

Each script runs in its own process, one after the other (so they do not slow each other down),
with its own defaults, and writes benchmarks/results/<name>.json and <name>.md. Then
RESULTS.md is built from those files: one table of the figures and targets of issue 10 (which
target is met and which is not, with the numbers and the script that measured them; one row
per target, from the newest kept run that measured it, and the other kept runs linked below
it), the state of every benchmark (ran now, failed, or an older result), and each benchmark's
own table.

    python benchmarks/run_all.py                     # run all, then write RESULTS.md
    python benchmarks/run_all.py --only realtime sweep
    python benchmarks/run_all.py --skip live mrclam
    python benchmarks/run_all.py --no-run            # only rebuild RESULTS.md from results/

A benchmark that fails or times out is recorded as such and the others still run; the exit
code is 1 if any did. Logs go to benchmarks/results/logs/<name>.log.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

#: What each benchmark measures (README and RESULTS.md); scripts not listed are still run.
DESCRIPTIONS = {
    "live": "live iSAM2 update latency per keyframe vs swarm size, full smoother and fixed lag; memory growth",
    "realtime": "compute time per simulated second (real-time factor): live tracker (full, fixed lag) vs UKF",
    "direct": "direct estimation (ours) vs the paper's SLSQP method: success rate and runtime, 5-200 robots",
    "mrclam": "MRCLAM dataset 6 end to end: import, log write/read, live tracking and batch",
    "protocol": "protocol decoding throughput (legacy and v2) vs the link rates",
    "sim": "simulator speed",
    "view": "live view (Foxglove, plot) overhead on the tracker's update latency",
    "mocap": "ArUco motion capture accuracy and time per frame",
    "compare": "estimator accuracy: UKF vs iSAM2 vs batch vs direct; Huber vs Gaussian with outliers",
    "sweep": "swarm-fg sweep of 40 short runs: 4-worker Dask local cluster vs serial, identical results, resumable",
    "blind": "legacy robot driven from elsewhere: error and NEES assumed stopped vs presumed/blind (watch rules, --start-blind)",
    "teleop": "driving a track --port session from a Foxglove client: twist to gateway, release to stop",
    "consistency": "NEES (gauge, aligned, alignment-corrected, absolute) and NIS of live and batch: flock seeds, MRCLAM modes",
    "track_hour": "20 robots for a simulated hour through the default `track --port` session (pty gateway, v2): "
                  "update latency per 5-minute block, RSS growth",
    "session": "commands through a running track session: issue to gateway over the control socket, the send "
               "command line in-process, a new send process",
    "crb": "UKF / iSAM2 / batch aligned RMSE against the Cramér–Rao bound of each simulated run; ablations of the gap",
    "kernel": "robust kernels (Huber, Cauchy, Geman-McClure, Tukey) on the simulated outlier sweep and MRCLAM dataset 6",
    "learn_sigmas": "sensor sigmas learned from each run's own residuals vs the paper's: batch and live, flock seeds",
    "carry_sigmas": "sensor sigmas carried from an earlier run's batch fit (--write-calibration, --settings) vs the "
                    "paper's start: live and batch, flock seeds",
    "colo": "MRCLAM dataset 6 on the CoLo benchmark's protocol (600 s, 1 s bins, absolute error) beside ours",
    "decentral_mrclam": "MRCLAM dataset 6 with every robot a GBP node on its own data plus radio messages, vs the "
                        "centralized live iSAM2, landmark and relative mode",
}


def _load(name: str) -> dict[str, Any] | None:
    p = RESULTS / f"{name}.json"
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def _f(x: Any, fmt: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


Row = dict[str, Any]  # target, measured, met (True/False/None = not measured), source


def _live_rows(d: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    cases = [c for c in d.get("cases", []) if "error" not in c]
    for c in cases:
        if c["robots"] == 20 and c["duration_s"] < 600:
            p95 = c.get("latency_p95_ms")
            ref = c.get("machine_ref_s")
            rows.append({"target": f"20 robots: p95 live update latency <= 5 ms ({c['mode']}, {c.get('detection_factor', 'auxiliary')} detections)",
                         "measured": f"p95 {_f(p95, '.1f')} ms wall (CPU p95 {_f(c.get('cpu_latency_p95_ms'), '.1f')} ms), "
                                     f"median {_f(c.get('latency_median_ms'), '.1f')} ms; the iSAM2 update alone CPU p95 "
                                     f"{_f(c.get('cpu_update_p95_ms'), '.1f')} ms"
                                     + ("" if ref is None else f"; machine reference loop {ref:.2f} s"),
                         # CPU time: on this shared machine the wall clock includes waiting for a core
                         "met": None if c.get("cpu_latency_p95_ms") is None else c["cpu_latency_p95_ms"] <= 5.0,
                         "source": "live"})
    for n, need, label in ((100, 5.0, "100 robots: live tracker >= 5x faster than real time with fixed lag"),
                           (200, 1.0, "200 robots: live tracker still faster than real time")):
        for c in cases:
            if c["robots"] == n and (c["mode"] != "full" or n == 200) and c.get("cpu_s"):
                rtf_cpu, rtf_wall = c["duration_s"] / c["cpu_s"], c["duration_s"] / c["wall_s"]
                rows.append({"target": f"{label} ({c['mode']}, {c.get('detection_factor', 'auxiliary')} detections)",
                             "measured": f"{rtf_cpu:.2f}x on CPU time, {rtf_wall:.2f}x on wall time ({c['duration_s']:g} s simulated)",
                             "met": rtf_cpu >= need, "source": "live"})
    long = [c for c in cases if c["mode"] != "full" and c["duration_s"] >= 600]
    hour20 = [c for c in long if c["robots"] >= 20 and c["duration_s"] >= 3600]
    for c in hour20 or long:
        exact = c in hour20
        g = c.get("rss_growth_mb")
        rows.append({"target": "memory growth with fixed lag <= 50 MB over 1 simulated hour of 20 robots"
                               + ("" if exact else f" (measured on {c['robots']} robots, {c['duration_s']:g} s instead)"),
                     "measured": f"{_f(g, '.1f')} MB", "met": (g <= 50.0) if (g is not None and exact) else None,
                     "source": "live"})
    for c in (c for c in cases if c["mode"] == "full" and c["duration_s"] >= 600):
        rows.append({"target": f"(memory without fixed lag, {c['robots']} robots, {c['duration_s']:g} s)",
                     "measured": f"{_f(c.get('rss_growth_mb'), '.1f')} MB", "met": None, "source": "live"})
    return rows


def _realtime_rows(d: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    for c in d.get("cases", []):
        ms = c["methods"]
        parts = []
        for name, m in ms.items():
            if "error" in m:
                parts.append(f"{name}: error")
            else:
                parts.append(f"{name} {m['realtime_factor_cpu']:.1f}x")
        lag = next((m for k, m in ms.items() if k.startswith("isam2 lag")), {})
        ukf = ms.get("ukf", {})
        ratio = (lag.get("cpu_s") / ukf["cpu_s"]) if lag.get("cpu_s") and ukf.get("cpu_s") else None
        rows.append({"target": f"real-time factor, {c['robots']} robots, {c['duration_s']:g} s simulated (CPU time; lag/UKF ratio)",
                     "measured": ", ".join(parts) + (f"; fixed-lag CPU = {ratio:.2f} x UKF" if ratio else ""),
                     "met": None, "source": "realtime"})
    for t in d.get("targets", []):
        rows.append({"target": t["target"], "measured": f"{_f(t.get('value'), '.1f')}x (CPU time)", "met": t.get("met"),
                     "source": "realtime"})
    return rows


def _direct_rows(d: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    rt = {r["n"]: r for r in d.get("runtime", [])}
    if 20 in rt:
        r = rt[20]
        rows.append({"target": "direct estimation, 20 robots: >= 25x faster than the paper's method",
                     "measured": f"{_f(r.get('speedup_wall'), '.1f')}x wall, {_f(r.get('speedup_cpu'), '.1f')}x CPU "
                                 f"({_f(r.get('fg_wall_s'), '.4f')} s vs {_f(r.get('paper_wall_s'), '.3f')} s)",
                     "met": None if r.get("speedup_wall") is None else r["speedup_wall"] >= 25.0, "source": "direct"})
    if 200 in rt:
        r = rt[200]
        rows.append({"target": "direct estimation, 200 robots: under 1 s",
                     "measured": f"{_f(r.get('fg_wall_s'), '.3f')} s wall ({_f(r.get('fg_cpu_s'), '.3f')} s CPU)",
                     "met": None if r.get("fg_wall_s") is None else r["fg_wall_s"] < 1.0, "source": "direct"})
    s = d.get("success") or {}
    if s:
        rows.append({"target": "(direct estimation success rate, rigid limited-range cases)",
                     "measured": f"ours {_f(100 * s.get('fg_reached_rate', float('nan')), '.1f')} %, paper "
                                 f"{_f(100 * s.get('paper_reached_rate', float('nan')), '.1f')} % of {s.get('cases')}",
                     "met": None, "source": "direct"})
    return rows


def _mrclam_rows(d: dict[str, Any]) -> list[Row]:
    w, c = d.get("wall_s", {}), d.get("cpu_s", {})
    ref = c.get("machine reference (fixed Python loop)")
    speed = "" if ref is None else f"; machine reference loop {ref:.2f} s (0.17 s at its quickest)"
    rows = []
    if "import+batch" in w:
        rows.append({"target": "MRCLAM dataset 6 batch (5 robots, ~900 s), import included: under 10 s",
                     "measured": f"{w['import+batch']:.2f} s wall ({_f(c.get('import+batch'))} s CPU{speed})",
                     "met": w["import+batch"] < 10.0, "source": "mrclam"})
    for key, label in (("import+batch (folder in memory)", "the folder read in memory, no .mcap round trip"),
                       ("cli: swarm-fg batch FOLDER", "`swarm-fg batch FOLDER` in a fresh interpreter, start-up and output included"),
                       ("cli: swarm-fg import + swarm-fg batch RUN.mcap",
                        "`swarm-fg import mrclam` then `swarm-fg batch RUN.mcap`, each in a fresh interpreter")):
        if key in w:
            rows.append({"target": f"MRCLAM dataset 6 batch, import included: under 10 s ({label})",
                         "measured": f"{w[key]:.2f} s wall ({_f(c.get(key))} s CPU{speed})",
                         "met": w[key] < 10.0, "source": "mrclam"})
    if "import+track" in w:
        rows.append({"target": f"(MRCLAM dataset 6 import + live tracking; the run lasts {_f(d.get('duration_s'), '.0f')} s)",
                     "measured": f"{w['import+track']:.2f} s wall ({_f(c.get('import+track'))} s CPU)", "met": None,
                     "source": "mrclam"})
    return rows


def _protocol_rows(d: dict[str, Any]) -> list[Row]:
    rows = []
    for proto in ("v2", "legacy"):
        p = d.get(proto)
        if p:
            need = p.get("stream_bytes_per_s_needed")
            x = p["decode_and_convert_MBps"] * 1e6 / need if need else None
            rows.append({"target": f"protocol decoding throughput, {proto} (decode + convert)",
                         "measured": f"{p['decode_and_convert_MBps']:.2f} MB/s = {_f(x, ',.0f')}x the 5-robot swarm's data rate "
                                     f"(frames only: {p['decode_MBps']:.2f} MB/s)", "met": None, "source": "protocol"})
    return rows


def _sweep_rows(d: dict[str, Any]) -> list[Row]:
    return [{"target": d.get("target", "sweep"),
             "measured": f"{d['runs']} runs: serial {d['serial']['wall_time_s']:.1f} s, {d['workers']} workers "
                         f"{d['dask']['wall_time_s']:.1f} s ({d['speedup_execution']:.2f}x); identical: "
                         f"{'yes' if d['matches_serial'] else 'NO'}; rerun redid {d['rerun_redid']}",
             "met": d.get("met"), "source": "sweep"}]


def _consistency_rows(d: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    for label in ("paper", "calibrated"):
        vals = {m: [r[label][m]["nees_gauge_mean"] for r in d.get("sim", [])] for m in ("isam2", "batch")}
        if not vals["batch"]:
            continue
        ok = all(v is not None and 1.0 <= v <= 4.0 for vs in vals.values() for v in vs)
        rows.append({"target": f"NEES (dim 2, gauge frame) in [1, 4] for live and batch, every seed (flock, "
                               f"{d.get('robots')} robots, seeds {d.get('seeds')}, {label} sigmas)",
                     "measured": "; ".join(f"{m} " + ", ".join(_f(v) for v in vs) for m, vs in vals.items()),
                     "met": ok, "source": "consistency"})
    mr = d.get("mrclam") or {}
    for mode, key, lo, hi in (("landmark", "nees_absolute_mean", 1.0, 4.0), ("relative", "nees_alignment_corrected", 1.0, 4.0),
                              ("relative", "nees_gauge_mean", 0.0, 8.0)):
        w = (mr.get(mode) or {}).get("whole_run")
        if not w:
            continue
        vs = {m: w[m].get(key) for m in ("isam2", "batch") if m in w}
        rows.append({"target": f"MRCLAM {mr.get('data')} {mode} mode: {key} in [{lo:g}, {hi:g}] for live and batch",
                     "measured": ", ".join(f"{m} {_f(v)}" for m, v in vs.items()),
                     "met": all(v is not None and lo <= v <= hi for v in vs.values()), "source": "consistency"})
    return rows


def _track_hour_rows(d: dict[str, Any]) -> list[Row]:
    hour = d.get("minutes", 0) >= 60 and d.get("robots", 0) >= 20
    scope = "" if hour else f" (measured on {d.get('robots')} robots, {d.get('minutes'):g} min instead)"
    g = d.get("rss_growth_after_warmup_mb")
    return [
        {"target": "issue 25: 20 robots, one simulated hour through the default track: p95 update latency <= 5 ms" + scope,
         "measured": f"CPU p95 {_f(d.get('cpu_p95_ms'), '.1f')} ms, wall p95 {_f(d.get('wall_p95_ms'), '.1f')} ms "
                     f"(median CPU {_f(d.get('cpu_p50_ms'), '.1f')} ms; {d.get('speed'):g}x real time)",
         # CPU time: on this shared machine the wall clock includes waiting for a core
         "met": (d["cpu_p95_ms"] <= 5.0) if hour and d.get("cpu_p95_ms") is not None else None, "source": "track_hour"},
        {"target": "issue 25: 20 robots, one simulated hour through the default track: memory growth <= 50 MB" + scope,
         "measured": f"{_f(g, '.1f')} MB after the 2-minute warm-up, {_f(d.get('rss_growth_total_mb'), '.1f')} MB in total",
         "met": (d["rss_growth_total_mb"] <= 50.0) if hour and d.get("rss_growth_total_mb") is not None else None,
         "source": "track_hour"},
    ]


def _session_rows(d: dict[str, Any]) -> list[Row]:
    """Issue 25's send target per protocol: the send command issued (parsed, validated, forwarded) to
    the gateway; a new process's figure beside it (Python's start-up and imports, no target)."""
    rows = []
    for r in d.get("rows", []):
        figure = f"p95 {r['p95_ms']:.1f} ms, median {r['median_ms']:.1f} ms ({r['commands']} commands)"
        if r["issued by"] == "send":
            rows.append({"target": f"issue 25: send to a session ({r['protocol']}): the command reaches the gateway "
                                   "within 20 ms (p95) of being issued",
                         "measured": figure, "met": r["p95_ms"] <= 20.0, "source": "session"})
        elif r["issued by"] == "process":
            rows.append({"target": f"a new `swarm-fg send` process to a session ({r['protocol']}), interpreter "
                                   "start-up and imports included",
                         "measured": figure, "met": None, "source": "session"})
    return rows


def _crb_rows(d: dict[str, Any]) -> list[Row]:
    """Issue 26's accuracy targets on the flock rows with the paper's sigmas (bound: true stepper odometry)."""
    rows = [r for r in d.get("rows", []) if r["scenario"] == "flock"]
    if not rows:
        return []
    e = [r["estimators"]["paper"] for r in rows]
    b_ratio = [x["batch"]["ratio_slip_known"] for x in e]
    l_ratio = [x["isam2"]["ratio_slip_known"] for x in e]
    b_live = [x["batch"]["rmse_m"] / x["isam2"]["rmse_m"] for x in e]
    b_ukf = sum(x["batch"]["rmse_m"] / x["ukf"]["rmse_m"] for x in e) / len(e)
    seeds = ",".join(str(r["seed"]) for r in rows)
    return [
        {"target": f"issue 26: flock seeds {seeds}, paper's sigmas: batch RMSE <= 1.3x the bound (every seed)",
         "measured": f"{min(b_ratio):.1f}-{max(b_ratio):.1f}x", "met": max(b_ratio) <= 1.3, "source": "crb"},
        {"target": "issue 26: live (iSAM2) RMSE <= 1.8x the bound", "measured": f"{min(l_ratio):.1f}-{max(l_ratio):.1f}x",
         "met": max(l_ratio) <= 1.8, "source": "crb"},
        {"target": "issue 26: batch <= 0.8x live on every seed (RMSE)", "measured": f"{min(b_live):.2f}-{max(b_live):.2f}x",
         "met": max(b_live) <= 0.8, "source": "crb"},
        {"target": "issue 26: batch <= 0.35x UKF on average (RMSE)", "measured": f"{b_ukf:.2f}x", "met": b_ukf <= 0.35,
         "source": "crb"},
    ]


EXTRACTORS: dict[str, Callable[[dict[str, Any]], list[Row]]] = {
    "live": _live_rows, "realtime": _realtime_rows, "direct": _direct_rows, "mrclam": _mrclam_rows,
    "protocol": _protocol_rows, "sweep": _sweep_rows, "consistency": _consistency_rows,
    "track_hour": _track_hour_rows, "crb": _crb_rows, "session": _session_rows,
}
#: The targets of issue 10 that must appear (as "not measured" if no result has them).
REQUIRED = [
    ("20 robots: p95 live update latency", "live"),
    ("100 robots: live tracker", "live"),
    ("200 robots: live tracker", "live"),
    ("memory growth with fixed lag", "live"),
    ("direct estimation, 20 robots", "direct"),
    ("direct estimation, 200 robots", "direct"),
    ("MRCLAM dataset 6 batch", "mrclam"),
    ("a 4-worker local-cluster sweep", "sweep"),
]


def _run(script: Path, timeout_s: float) -> dict[str, Any]:
    name = script.stem.removeprefix("bench_")
    logs = RESULTS / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with (logs / f"{name}.log").open("w") as log:
        try:
            p = subprocess.run([sys.executable, str(script)], stdout=log, stderr=subprocess.STDOUT, timeout=timeout_s,
                               cwd=HERE.parent)
            status = "ok" if p.returncode == 0 else f"failed (exit {p.returncode})"
        except subprocess.TimeoutExpired:
            status = f"timed out after {timeout_s:g} s"
    return {"status": status, "wall_s": time.perf_counter() - t0, "finished": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")}


#: Benchmarks whose other runs are kept beside the main result as results/<name>_<label>.json
#: (``--out`` to a folder, the files renamed): a subset re-run after a change to the tracker,
#: other options (``realtime_lag2``, ``live_grid``), the same at another machine speed (``*_slow``).
KEPT_RUNS = ("live", "realtime")


def _measured_utc(path: Path, d: dict[str, Any]) -> str:
    """When a result file was measured: its own record; else the commit that last changed it (a
    checkout's file times are the checkout's), marked "committed"; else the file time."""
    if d.get("measured_utc"):
        return str(d["measured_utc"])
    try:
        out = subprocess.run(["git", "log", "-1", "--format=%ct", "--", path.name], cwd=path.parent,
                             capture_output=True, text=True, timeout=30, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        out = ""
    if out and not subprocess.run(["git", "diff", "--quiet", "HEAD", "--", path.name], cwd=path.parent,
                                  capture_output=True, check=False).returncode:
        return "committed " + dt.datetime.fromtimestamp(int(out), dt.UTC).isoformat(timespec="minutes")
    return dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC).isoformat(timespec="minutes")


def _current_rows(name: str, extract: Callable[[dict[str, Any]], list[Row]],
                  problems: list[str]) -> tuple[list[Row], list[str]]:
    """One row per target of benchmark ``name``: each from the newest kept run that measured it.

    The runs are results/<name>.json and every results/<name>_<label>.json. Returns the rows (in
    the order their targets first appear, the main file first) and one line per kept run other
    than the main file, linking its table and saying how many of its rows are current."""
    runs: list[dict[str, Any]] = []
    for path in [RESULTS / f"{name}.json", *sorted(RESULTS.glob(f"{name}_*.json"))]:
        if not path.exists():
            continue
        label = None if path.stem == name else path.stem.removeprefix(f"{name}_")
        try:
            d = json.loads(path.read_text())
            rows = extract(d)
        except (OSError, KeyError, TypeError, ValueError, ZeroDivisionError) as exc:
            problems.append(f"results/{path.name} could not be read for the table ({type(exc).__name__}: {exc})")
            continue
        if label is not None and name == "realtime":
            rows = [r for r in rows if r["met"] is not None]  # its figure rows: in its own result file
        runs.append({"path": path, "label": label, "when": _measured_utc(path, d), "rows": rows, "current": 0})
    chosen: dict[str, tuple[dict[str, Any], Row]] = {}
    # newest first; on equal times the main file
    for run in sorted(runs, key=lambda r: (r["when"], r["label"] is None), reverse=True):
        for r in run["rows"]:
            if r["target"] not in chosen:
                chosen[r["target"]] = (run, r)
                run["current"] += 1
    out: list[Row] = []
    seen: set[str] = set()
    for run in runs:
        for r in run["rows"]:
            if r["target"] in seen:
                continue
            seen.add(r["target"])
            src_run, row = chosen[r["target"]]
            if src_run["label"] is not None:
                md = src_run["path"].with_suffix(".md").name
                row = {**row, "source": f"{name}: [{src_run['label'].replace('_', ' ')} run](results/{md}), {src_run['when']}"}
            out.append(row)
    notes = []
    for run in runs:
        if run["label"] is None:
            continue
        md = run["path"].with_suffix(".md").name
        n = len(run["rows"])
        state = ("every row measured again by a newer run" if run["current"] == 0
                 else f"all {n} of its rows are current above" if run["current"] == n
                 else f"{run['current']} of its {n} rows are current above, the rest measured again by a newer run")
        notes.append(f"- `{name}` [{run['label'].replace('_', ' ')} run](results/{md}) (measured {run['when']}): {state}")
    return out, notes


def write_results_md(scripts: list[Path], runs: dict[str, dict[str, Any]]) -> Path:
    """Build RESULTS.md from results/*.json|md; ``runs`` = what run_all.py ran (now or before)."""
    rows: list[Row] = []
    kept: list[str] = []
    problems: list[str] = []
    for script in scripts:
        name = script.stem.removeprefix("bench_")
        if name in KEPT_RUNS and name in EXTRACTORS:
            current, notes = _current_rows(name, EXTRACTORS[name], problems)
            rows.extend(current)
            kept.extend(notes)
            continue
        d = _load(name)
        if d is None or name not in EXTRACTORS:
            continue
        try:
            rows.extend(EXTRACTORS[name](d))
        except (KeyError, TypeError, ValueError, ZeroDivisionError) as exc:
            problems.append(f"results/{name}.json could not be read for the table ({type(exc).__name__}: {exc})")
    for prefix, source in REQUIRED:
        if not any(r["target"].startswith(prefix) for r in rows):
            rows.append({"target": prefix + " ...", "measured": f"not measured (no result in results/{source}.json)",
                         "met": None, "source": source})
    verdict = {True: "**met**", False: "**NOT met**", None: "-"}
    lines = ["# Benchmark results", "",
             f"Built {dt.datetime.now(dt.UTC).isoformat(timespec='seconds')} by `python benchmarks/run_all.py` on "
             f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}; load average now "
             f"{' / '.join(f'{x:.1f}' for x in os.getloadavg())}. The machine is shared with other jobs: wall times include "
             "waiting for a core, so CPU times are given beside them where the benchmark measures both.", "",
             "## Targets of issue 10 and other headline figures", "",
             "| figure / target | measured | target met | benchmark |", "|---|---|---|---|"]
    lines += [f"| {r['target']} | {r['measured']} | {verdict[r['met']]} | {r['source']} |" for r in rows]
    met = sum(r["met"] is True for r in rows)
    missed = sum(r["met"] is False for r in rows)
    lines += ["", f"{met} targets met, {missed} not met; rows with '-' are figures without a target or not measured. "
              "One row per target: the newest kept run that measured it.", ""]
    if kept:
        lines += ["Other kept runs (their tables are linked, not repeated above):", "", *kept, ""]
    lines += ["## Benchmarks", "", "| benchmark | measures | last run by run_all.py | result file |", "|---|---|---|---|"]
    for script in scripts:
        name = script.stem.removeprefix("bench_")
        run = runs.get(name)
        state = f"{run['status']} in {run['wall_s']:.0f} s ({run['finished']})" if run else "not run by run_all.py"
        p = RESULTS / f"{name}.json"
        d = _load(name)
        when = _measured_utc(p, d if isinstance(d, dict) else {}) if p.exists() else "none"
        lines.append(f"| {name} | {DESCRIPTIONS.get(name, '-')} | {state} | {f'results/{name}.json ({when})' if p.exists() else 'none'} |")
    if problems:
        lines += ["", *[f"- {p}" for p in problems]]
    for script in scripts:
        name = script.stem.removeprefix("bench_")
        md = RESULTS / f"{name}.md"
        if md.exists():
            body = md.read_text().strip().splitlines()
            if body and body[0].startswith("# "):
                body = body[1:]
            lines += ["", f"## {name}", "", *[("#" + b if b.startswith("#") else b) for b in body]]
    out = HERE / "RESULTS.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run only these (names without bench_ and .py)")
    ap.add_argument("--skip", nargs="+", default=[], metavar="NAME", help="do not run these")
    ap.add_argument("--no-run", action="store_true", help="run nothing, only rebuild RESULTS.md")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per-benchmark time limit, s (default 1800)")
    args = ap.parse_args()
    scripts = sorted(HERE.glob("bench_*.py"))
    names = {s.stem.removeprefix("bench_") for s in scripts}
    unknown = (set(args.only or []) | set(args.skip)) - names
    if unknown:
        ap.error(f"no such benchmark(s): {', '.join(sorted(unknown))}; have {', '.join(sorted(names))}")
    runs: dict[str, dict[str, Any]] = {}
    try:  # what earlier invocations ran, so --no-run and --only keep their state
        runs.update(json.loads((RESULTS / "run_all.json").read_text()))
    except (OSError, ValueError):
        pass
    ran_now: set[str] = set()
    if not args.no_run:
        for script in scripts:
            name = script.stem.removeprefix("bench_")
            if (args.only and name not in args.only) or name in args.skip:
                continue
            print(f"running {script.name} ...", flush=True)
            runs[name] = _run(script, args.timeout)
            ran_now.add(name)
            print(f"  {runs[name]['status']} in {runs[name]['wall_s']:.0f} s", flush=True)
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "run_all.json").write_text(json.dumps(runs, indent=2))
    out = write_results_md(scripts, runs)
    print(f"wrote {out}")
    return 0 if all(runs[n]["status"] == "ok" for n in ran_now) else 1


if __name__ == "__main__":
    raise SystemExit(main())
