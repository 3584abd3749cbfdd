"""Beyond the paper (issue 9): self-calibration, frequency reuse, sweep timing, outlier kernels.

Every number is simulated and seeded (or MRCLAM dataset 6), each method side by side on the same
run. Writes benchmarks/results/beyond.json and beyond.md. Sections can be run alone:

    python benchmarks/bench_beyond.py [--only selfcal,reuse,timing,outliers,mrclam,cost] [--quick]

Correctness of association is judged with the simulator's truth (SimResult.truth) here only.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"
MRCLAM = ROOT.parent / "shared" / "data" / "mrclam" / "MRCLAM_Dataset6"


def _run(sim):
    from swarm_fg.io.log import RunLog
    from swarm_fg.events import GroundTruth, Odometry, Scan

    ev = sim.events
    return RunLog(config=sim.config, odometry=[e for e in ev if isinstance(e, Odometry)],
                  scans=[e for e in ev if isinstance(e, Scan)], ground_truth=[e for e in ev if isinstance(e, GroundTruth)])


def _err(est, run) -> float:
    from swarm_fg.metrics import evaluate

    return float(evaluate(est, run.ground_truth).mean_position_error_m)


# ------------------------------------------------------------------ 1 self-calibration
def bench_selfcal(quick: bool) -> dict[str, Any]:
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live

    dur = 60.0 if quick else 120.0
    rows = []
    for scen in ("line", "waypoints"):
        sim = simulate(SimSettings(scen, 5, dur, seed=1, range_scale_error=0.05))
        run = _run(sim)
        truth = dict(zip(sim.config.robot_ids, map(float, sim.truth["hardware"].range_scale)))
        for mode in ("live", "batch"):
            fn = estimate_live if mode == "live" else estimate_batch
            t0 = time.perf_counter()
            base = fn(run, EstimatorSettings())
            t_base = time.perf_counter() - t0
            t0 = time.perf_counter()
            cal = fn(run, EstimatorSettings(self_calibrate_range=True))
            t_cal = time.perf_counter() - t0
            sc = cal.info.get("range_scale", {})
            dev = [abs(sc[r][0] / truth[r] - 1.0) for r in sc]
            rows.append({"scenario": scen, "robots": 5, "duration_s": dur, "estimator": mode,
                         "error_without_m": _err(base, run), "error_with_m": _err(cal, run),
                         "max_scale_error_rel": max(dev) if dev else None,
                         "scales": {int(r): [sc[r][0], sc[r][1], truth[r]] for r in sc},
                         "runtime_without_s": t_base, "runtime_with_s": t_cal})
    # odometry scale: per-wheel scale errors in the simulator
    sim = simulate(SimSettings("waypoints", 5, dur, seed=2, wheel_scale_error=0.05))
    run = _run(sim)
    base = estimate_live(run, EstimatorSettings())
    cal = estimate_live(run, EstimatorSettings(self_calibrate_odometry=True))
    ws = sim.truth["hardware"].wheel_scale
    odo = {"scenario": "waypoints", "robots": 5, "duration_s": dur, "estimator": "live",
           "error_without_m": _err(base, run), "error_with_m": _err(cal, run),
           "scales": {int(r): list(v) for r, v in cal.info.get("odometry_scale", {}).items()},
           "true_wheel_scale_lr": {int(r): list(map(float, ws[i])) for i, r in enumerate(sim.config.robot_ids)}}
    return {"range": rows, "odometry": odo}


# ------------------------------------------------------------------ 2 frequency reuse
def bench_reuse(quick: bool, modes: tuple[str, ...] = ("gated", "max_mixture")) -> dict[str, Any]:
    from swarm_fg.events import Scan
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_live
    from swarm_fg.solvers.live import IncrementalSmoother

    n, dur = (12, 60.0) if quick else (12, 120.0)
    uniq_sim = simulate(SimSettings("waypoints", n, dur, seed=1))
    uniq_run = _run(uniq_sim)
    e_uniq = _err(estimate_live(uniq_run, EstimatorSettings()), uniq_run)
    sim = simulate(SimSettings("waypoints", n, dur, seed=1, n_bins=5))
    run = _run(sim)
    truth_of: dict[int, Any] = {}
    rows_iter = iter(sim.truth["detections"])
    for e in sim.events:
        if isinstance(e, Scan):
            for d in e.detections:
                truth_of[id(d)] = next(rows_iter)
    out = {"robots": n, "bins": 5, "duration_s": dur, "error_unique_bins_m": e_uniq, "modes": {}}
    for mode in modes:
        t0 = time.perf_counter()
        sm = IncrementalSmoother(run.config, EstimatorSettings(association=mode))
        sm.feed_all(run.sensor_events())
        sm.finish()
        est = sm.causal_estimate()
        runtime = time.perf_counter() - t0
        ok = wrong = wrong_self = mix_ok = mix_n = 0
        for dec in sm.builder.associator.decisions:
            tr = truth_of[id(dec.item.det)]
            if dec.status in ("assigned", "placed"):
                if dec.target == int(tr["target"]) and not tr["self"]:
                    ok += 1
                else:
                    wrong += 1
                    wrong_self += int(bool(tr["self"]))
            elif dec.status == "mixture":
                mix_n += 1
                mix_ok += int(int(tr["target"]) in dec.targets and not tr["self"])
        summ = sm.builder.associator.summary()
        out["modes"][mode] = {"error_m": _err(est, run), "correct": ok, "wrong": wrong, "wrong_self_detections": wrong_self,
                              "correct_share": ok / max(1, ok + wrong), "mixtures": mix_n,
                              "mixtures_containing_truth": mix_ok, "summary": summ, "runtime_s": runtime,
                              "robots_not_placed": est.info["robots_not_placed"]}
    return out


# ------------------------------------------------------------------ 3 sweep timing
def _bearing_residuals(run, settings) -> tuple[np.ndarray, float]:
    import gtsam

    from swarm_fg.solvers.batch import build_graph, solve_lm

    _, graph, initial = build_graph(run, settings)
    result, _ = solve_lm(graph, initial, settings.batch_max_iterations)
    res = []
    for i in range(graph.size()):
        f = graph.at(i)
        if isinstance(f, gtsam.BearingRangeFactorPose2):
            res.append(float(f.unwhitenedError(result)[0]))
    return np.abs(np.array(res)), float(graph.error(result))


def bench_timing(quick: bool) -> dict[str, Any]:
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live

    dur = 40.0 if quick else 60.0
    rows = []
    for noise in (False, True):
        sim = simulate(SimSettings("rotating", 5, dur, seed=3, noise=noise))
        run = _run(sim)
        for timing in ("per_detection", "snap"):
            s = EstimatorSettings(timing=timing)
            b = estimate_batch(run, s)
            lv = estimate_live(run, s)
            res, _ = _bearing_residuals(run, s)
            rows.append({"noise": noise, "timing": timing, "batch_error_m": _err(b, run), "live_error_m": _err(lv, run),
                         "bearing_residual_median_deg": float(np.degrees(np.median(res))),
                         "bearing_residual_rms_deg": float(np.degrees(np.sqrt(np.mean(res ** 2)))),
                         "detections": int(len(res))})
    return {"scenario": "rotating", "robots": 5, "duration_s": dur, "rows": rows}


# ------------------------------------------------------------------ 4 outlier kernels
def _gnc(run, settings, loss: str) -> tuple[Any, float]:
    import gtsam

    from swarm_fg.estimate import RobotTrajectory, SwarmEstimate
    from swarm_fg.solvers.batch import build_graph

    t0 = time.perf_counter()
    builder, graph, initial = build_graph(run, settings)
    params = gtsam.GncLMParams(gtsam.LevenbergMarquardtParams())
    params.setLossType(gtsam.GncLossType.TLS if loss == "tls" else gtsam.GncLossType.GM)
    known = [i for i in range(graph.size()) if not isinstance(graph.at(i), gtsam.BearingRangeFactorPose2)]
    params.setKnownInliers(known)
    opt = gtsam.GncLMOptimizer(graph, initial, params)
    result = opt.optimize()
    trajs = {}
    for rid in builder.connected_robots():
        kfs = builder.keyframes_of(rid)
        poses = np.array([[result.atPose2(k.key).x(), result.atPose2(k.key).y(), result.atPose2(k.key).theta()] for k in kfs])
        trajs[rid] = RobotTrajectory(rid, np.array([k.t for k in kfs]), poses, None)
    return SwarmEstimate(f"gnc_{loss}", trajs, time.perf_counter() - t0, {}), time.perf_counter() - t0


def bench_outliers(quick: bool) -> dict[str, Any]:
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch

    dur = 40.0 if quick else 60.0
    rows = []
    for rate in (0.1, 0.2, 0.3):
        sim = simulate(SimSettings("waypoints", 5, dur, seed=4, outlier_rate=rate))
        run = _run(sim)
        row: dict[str, Any] = {"outlier_rate": rate}
        for name, s in (("huber", EstimatorSettings(robust="huber", batch_covariance=False)),
                        ("cauchy", EstimatorSettings(robust="cauchy", batch_covariance=False)),
                        ("none", EstimatorSettings(robust="none", batch_covariance=False))):
            t0 = time.perf_counter()
            row[f"{name}_error_m"] = _err(estimate_batch(run, s), run)
            row[f"{name}_runtime_s"] = time.perf_counter() - t0
        for loss in ("tls", "gm"):
            try:
                est, rt = _gnc(run, EstimatorSettings(robust="none", batch_covariance=False), loss)
                row[f"gnc_{loss}_error_m"] = _err(est, run)
                row[f"gnc_{loss}_runtime_s"] = rt
            except RuntimeError as exc:
                row[f"gnc_{loss}_error_m"] = None
                row[f"gnc_{loss}_note"] = str(exc).splitlines()[0]
        rows.append(row)
    return {"scenario": "waypoints", "robots": 5, "duration_s": dur, "rows": rows}


# ------------------------------------------------------------------ 5 MRCLAM odometry scale
def bench_mrclam(quick: bool) -> dict[str, Any]:
    from swarm_fg.io.log import RunLog
    from swarm_fg.io.mrclam import import_mrclam
    from swarm_fg.events import GroundTruth, Odometry, Scan
    from swarm_fg.solvers import EstimatorSettings, estimate_live

    if not MRCLAM.exists():
        return {"skipped": f"{MRCLAM} not found"}
    dur = 120.0 if quick else 300.0
    out = {"dataset": "MRCLAM_Dataset6", "window_s": [0.0, dur], "mode": "relative (use_landmarks=False), live iSAM2"}
    config, events, _ = import_mrclam(MRCLAM, start_s=0.0, duration_s=dur)
    run = RunLog(config=config, odometry=[e for e in events if isinstance(e, Odometry)],
                 scans=[e for e in events if isinstance(e, Scan)],
                 ground_truth=[e for e in events if isinstance(e, GroundTruth)])
    base = EstimatorSettings().with_overrides(**config.params.get("estimator_defaults", {}), use_landmarks=False)
    for name, s in (("without", base), ("with", base.with_overrides(self_calibrate_odometry=True))):
        t0 = time.perf_counter()
        est = estimate_live(run, s)
        out[f"error_{name}_m"] = _err(est, run)
        out[f"runtime_{name}_s"] = time.perf_counter() - t0
        if name == "with":
            out["odometry_scale"] = {int(r): list(v) for r, v in est.info.get("odometry_scale", {}).items()}
    return out


# ------------------------------------------------------------------ 6 factor cost
def bench_cost(quick: bool) -> dict[str, Any]:
    import gtsam

    from swarm_fg.graph.association import max_mixture_factor
    from swarm_fg.graph.selfcal import range_scale_key, scaled_between_factor, scaled_range_bearing_factor

    n = 2000 if quick else 5000
    rng = np.random.default_rng(0)
    v = gtsam.Values()
    for i in range(3):
        v.insert(gtsam.symbol("x", i), gtsam.Pose2(*rng.normal(size=3)))
    v.insert(range_scale_key(0), np.ones(1))
    v.insert(gtsam.symbol("o", 0), np.ones(2))
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.15, 0.15]))
    x0, x1, x2 = (gtsam.symbol("x", i) for i in range(3))
    graphs = {
        "BearingRangeFactorPose2 (built-in)": lambda: gtsam.BearingRangeFactorPose2(x0, x1, gtsam.Rot2(0.3), 0.5, noise),
        "scaled range/bearing (CustomFactor)": lambda: scaled_range_bearing_factor(x0, x1, range_scale_key(0), 0.5, 0.3, 0.15, 0.15, "huber", 1.345),
        "max-mixture of 2 (CustomFactor)": lambda: max_mixture_factor(x0, [x1, x2], 0.5, 0.3, 0.15, 0.15, "huber", 1.345),
        "BetweenFactorPose2 (built-in)": lambda: gtsam.BetweenFactorPose2(x0, x1, gtsam.Pose2(0.1, 0, 0.1), gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 0.01))),
        "scaled odometry (CustomFactor)": lambda: scaled_between_factor(x0, x1, gtsam.symbol("o", 0), np.array([0.1, 0, 0.1]), np.eye(3)[:, :2] * 0.1, np.eye(3) * 1e-4),
    }
    out = {}
    for name, make in graphs.items():
        g = gtsam.NonlinearFactorGraph()
        for _ in range(n):
            g.push_back(make())
        t0 = time.perf_counter()
        g.linearize(v)
        out[name] = (time.perf_counter() - t0) / n * 1e6
    ref = out["BearingRangeFactorPose2 (built-in)"]
    return {"factors": n, "us_per_linearization": out, "ratio_to_builtin_bearing_range": {k: x / ref for k, x in out.items()}}


# ------------------------------------------------------------------ report
def _fmt(x, nd=4) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def markdown(res: dict[str, Any]) -> str:
    lines = ["# Beyond the paper (issue 9)", "", "Simulated, seeded; generated by `benchmarks/bench_beyond.py`.", ""]
    if "selfcal" in res:
        r = res["selfcal"]
        lines += ["## 1 Range self-calibration (5 robots, +-5 % per-robot range scale)", "",
                  "| scenario | estimator | error without (m) | error with (m) | ratio | max scale error | runtime without / with (s) |",
                  "|---|---|---|---|---|---|---|"]
        for row in r["range"]:
            lines.append(f"| {row['scenario']} | {row['estimator']} | {_fmt(row['error_without_m'])} | {_fmt(row['error_with_m'])} | "
                         f"{_fmt(row['error_with_m'] / row['error_without_m'], 2)} | {_fmt(row['max_scale_error_rel'] and 100 * row['max_scale_error_rel'], 2)} % | "
                         f"{_fmt(row['runtime_without_s'], 1)} / {_fmt(row['runtime_with_s'], 1)} |")
        lines += ["", "Scale estimates (value, sigma, truth) per robot:", ""]
        for row in r["range"]:
            sc = ", ".join(f"{rid}: {v[0]:.4f}+-{v[1]:.4f} (true {v[2]:.4f})" for rid, v in row["scales"].items())
            lines.append(f"- {row['scenario']} {row['estimator']}: {sc}")
        o = r["odometry"]
        lines += ["", "### Odometry scale (waypoints, 5 robots, +-5 % per-wheel scale, live)", "",
                  f"error without {_fmt(o['error_without_m'])} m, with {_fmt(o['error_with_m'])} m.", "",
                  "| robot | forward scale | angular scale | true wheel scale (left, right) |", "|---|---|---|---|"]
        for rid, v in o["scales"].items():
            tw = o["true_wheel_scale_lr"].get(rid, [math.nan, math.nan])
            lines.append(f"| {rid} | {v[0]:.4f} +- {v[1]:.4f} | {v[2]:.4f} +- {v[3]:.4f} | {tw[0]:.4f}, {tw[1]:.4f} |")
        lines.append("")
    if "reuse" in res:
        r = res["reuse"]
        lines += [f"## 2 Frequency reuse ({r['robots']} robots, {r['bins']} bins, waypoints, {r['duration_s']:.0f} s, live)", "",
                  f"Unique bins (same run geometry): error {_fmt(r['error_unique_bins_m'])} m.", "",
                  "| mode | error (m) | ratio to unique | correct | wrong (of which self-detections) | correct share | mixtures (truth inside) | rejected | ambiguous | unresolved | mean confidence |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for mode, m in r["modes"].items():
            s = m["summary"]
            lines.append(f"| {mode} | {_fmt(m['error_m'])} | {_fmt(m['error_m'] / r['error_unique_bins_m'], 2)} | {m['correct']} | "
                         f"{m['wrong']} ({m['wrong_self_detections']}) | {100 * m['correct_share']:.1f} % | {m['mixtures']} ({m['mixtures_containing_truth']}) | "
                         f"{s['rejected']} | {s['ambiguous']} | {s['unresolved']} | {_fmt(s['mean_confidence'], 3)} |")
        lines.append("")
    if "timing" in res:
        r = res["timing"]
        lines += [f"## 3 Sweep timing (rotating at 20 deg/s, {r['robots']} robots, {r['duration_s']:.0f} s)", "",
                  "| sim noise | timing | batch error (m) | live error (m) | bearing residual median (deg) | RMS (deg) |",
                  "|---|---|---|---|---|---|"]
        for row in r["rows"]:
            lines.append(f"| {row['noise']} | {row['timing']} | {_fmt(row['batch_error_m'])} | {_fmt(row['live_error_m'])} | "
                         f"{_fmt(row['bearing_residual_median_deg'], 2)} | {_fmt(row['bearing_residual_rms_deg'], 2)} |")
        lines.append("")
    if "outliers" in res:
        r = res["outliers"]
        lines += [f"## 4 Outlier kernels (batch, waypoints, {r['robots']} robots, {r['duration_s']:.0f} s)", "",
                  "| outlier rate | none (m) | Huber (m) | Cauchy (m) | GNC TLS (m) | GNC Geman-McClure (m) | runtime Huber / Cauchy / GNC-TLS (s) |",
                  "|---|---|---|---|---|---|---|"]
        for row in r["rows"]:
            lines.append(f"| {row['outlier_rate']:.0%} | {_fmt(row['none_error_m'])} | {_fmt(row['huber_error_m'])} | {_fmt(row['cauchy_error_m'])} | "
                         f"{_fmt(row.get('gnc_tls_error_m'))} | {_fmt(row.get('gnc_gm_error_m'))} | "
                         f"{_fmt(row['huber_runtime_s'], 1)} / {_fmt(row['cauchy_runtime_s'], 1)} / {_fmt(row.get('gnc_tls_runtime_s'), 1)} |")
        lines.append("")
    if "mrclam" in res:
        r = res["mrclam"]
        lines += ["## 5 MRCLAM dataset 6: online odometry-scale calibration", ""]
        if "skipped" in r:
            lines.append(f"skipped: {r['skipped']}")
        else:
            lines += [f"Window {r['window_s'][0]:.0f}-{r['window_s'][1]:.0f} s, {r['mode']}.", "",
                      f"| | error (m) | runtime (s) |", "|---|---|---|",
                      f"| without | {_fmt(r['error_without_m'])} | {_fmt(r['runtime_without_s'], 1)} |",
                      f"| with odometry-scale calibration | {_fmt(r['error_with_m'])} | {_fmt(r['runtime_with_s'], 1)} |", "",
                      "Estimated (forward, sigma, angular, sigma): " + ", ".join(f"{k}: {', '.join(f'{x:.3f}' for x in v)}" for k, v in r.get("odometry_scale", {}).items())]
        lines.append("")
    if "cost" in res:
        r = res["cost"]
        lines += [f"## 6 Cost per linearization ({r['factors']} factors each)", "", "| factor | us / linearization | x built-in BearingRange |", "|---|---|---|"]
        for k, x in r["us_per_linearization"].items():
            lines.append(f"| {k} | {x:.2f} | {r['ratio_to_builtin_bearing_range'][k]:.1f} |")
        lines.append("")
    return "\n".join(lines)


SECTIONS = {"selfcal": bench_selfcal, "reuse": bench_reuse, "timing": bench_timing, "outliers": bench_outliers,
            "mrclam": bench_mrclam, "cost": bench_cost}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections: " + ", ".join(SECTIONS))
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--out", default=str(OUT), help="output folder")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "beyond.json"
    res: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
    for name in args.only.split(","):
        t0 = time.perf_counter()
        res[name] = SECTIONS[name](args.quick)
        res[name]["bench_runtime_s"] = time.perf_counter() - t0
        path.write_text(json.dumps(res, indent=1, default=float))  # merge: sections run separately
        (out / "beyond.md").write_text(markdown(res))
        print(f"{name}: done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
