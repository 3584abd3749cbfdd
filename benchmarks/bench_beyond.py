"""Beyond the paper (issue 9): self-calibration, frequency reuse, sweep timing, outlier kernels.

Every number is simulated and seeded (or MRCLAM dataset 6), each method side by side on the same
run. Writes benchmarks/results/beyond.json and beyond.md. Sections can be run alone:

    python benchmarks/bench_beyond.py [--only selfcal_range,selfcal_duration,selfcal,reuse,timing,outliers,mrclam,cost] [--quick]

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
    from swarm_fg.core.run import RunLog

    ev = sim.events
    return RunLog.from_events(sim.config, ev)


def _err(est, run) -> float:
    from swarm_fg.metrics import evaluate

    return float(evaluate(est, run.ground_truth).mean_position_error_m)


# ------------------------------------------------------------------ 1 range self-calibration
#: settings the range self-calibration is measured with, applied alike with and without it.
#: "paper": the paper's sigmas (15 cm, 0.15 rad); "measured": the simulated sensor's own noise
#: (log-normal 11.3 % of ~0.75 m mean range = 0.085 m; bearing residual RMS 1.4 deg with
#: per-detection timing, section 3). Cauchy in both: Huber lets the standoff outliers (range
#: 1.5-3x, up to 18 % of one pair's readings) pull every scale ~2.5 % high.
RANGE_CAL_SETTINGS = {
    "paper": {"robust": "cauchy"},
    "measured": {"robust": "cauchy", "sigma_range_m": 0.085, "sigma_bearing_rad": 0.03},
}


def _range_truth(sim) -> dict[str, Any]:
    """What the simulator knows about its ranges: per receiver the host calibration error, per
    (receiver, beacon) pair the effective scale ``s_i * tx_j**(1/b_i)`` (beacon brightness
    spread), its good-reading count, outlier share; the odometry's length error from slip."""
    from swarm_fg.core.events import GroundTruth, Odometry

    hw, tr, ids = sim.truth["hardware"], sim.truth["detections"], list(sim.config.robot_ids)
    good = ~tr["outlier"] & ~tr["saturated"] & ~tr["self"]
    pairs: dict[str, dict[str, float]] = {}
    for i, o in enumerate(ids):
        for j, t in enumerate(ids):
            sel = (tr["observer"] == o) & (tr["target"] == t) & ~tr["self"]
            n = int(np.count_nonzero(sel & good))
            if n == 0:
                continue
            pairs[f"{o}-{t}"] = {"effective_scale": float(hw.range_scale[i] * hw.tx_gain[j] ** (1.0 / hw.range_b[i])),
                                 "good_readings": n, "outlier_share": float(np.mean(tr["outlier"][sel]))}
    receivers = {}
    for i, o in enumerate(ids):
        mine = [(p["good_readings"], p["effective_scale"]) for k, p in pairs.items() if k.startswith(f"{o}-")]
        n = sum(c for c, _ in mine)
        eff = math.exp(sum(c * math.log(e) for c, e in mine) / n) if n else math.nan
        receivers[o] = {"receiver_scale": float(hw.range_scale[i]), "effective_scale": eff, "good_readings": n}
    slip = {}
    for o in ids:
        od = [e for e in sim.events if isinstance(e, Odometry) and e.robot == o]
        gt = np.array([[e.x_m, e.y_m] for e in sim.events if isinstance(e, GroundTruth) and e.robot == o])
        t = np.array([e.t for e in od])
        odo_len = float(np.sum(np.abs([e.v_mps for e in od[:-1]]) * np.diff(t)))
        gt_len = float(np.sum(np.hypot(*np.diff(gt, axis=0).T)))
        slip[o] = odo_len / gt_len if gt_len > 0 else math.nan
    return {"receivers": receivers, "pairs": pairs, "odometry_length_ratio": slip}


def _scale_rows(est, truth: dict[str, Any]) -> dict[str, Any]:
    rs = est.info.get("range_scale", {})
    bs = est.info.get("beacon_scale", {})
    per_robot, per_pair = {}, {}
    for rid, (c, sig) in rs.items():
        tr = truth["receivers"][rid]
        per_robot[int(rid)] = {"value": c, "sigma": sig, "receiver_truth": tr["receiver_scale"],
                               "effective_truth": tr["effective_scale"], "error_vs_receiver": c / tr["receiver_scale"] - 1.0,
                               "error_vs_effective": c / tr["effective_scale"] - 1.0}
        if rid in bs:
            per_robot[int(rid)]["beacon"] = list(bs[rid])
    for key, p in truth["pairs"].items():
        o, t = map(int, key.split("-"))
        if o in rs and p["good_readings"] >= 20:
            product = rs[o][0] * (bs[t][0] if t in bs else 1.0)
            per_pair[key] = product / p["effective_scale"] - 1.0
    out = {"per_robot": per_robot, "per_pair_error": per_pair, "beacon_model": bool(bs)}
    if per_robot:
        out["max_error_vs_receiver"] = max(abs(v["error_vs_receiver"]) for v in per_robot.values())
        out["max_error_vs_effective"] = max(abs(v["error_vs_effective"]) for v in per_robot.values())
        out["max_sigma"] = max(v["sigma"] for v in per_robot.values())
    if per_pair:
        out["max_pair_error"] = max(abs(v) for v in per_pair.values())
    return out


def _err_halves(est, run) -> tuple[float, float]:
    """Mean aligned position error over the whole run and over its second half, m."""
    from swarm_fg.metrics import evaluate

    m = evaluate(est, run.ground_truth)
    late = m.times_s >= 0.5 * (m.times_s[0] + m.times_s[-1])
    return float(m.mean_position_error_m), float(np.nanmean(m.position_error_m[late]))


def _builder_hands_detections_to_selfcal() -> bool:
    # the receiver x beacon model and the saturation test need the target id and the magnitude,
    # which the graph builder passes only through selfcal.range_detection_factor (its detection forms)
    import inspect

    from swarm_fg.graph import detection_forms

    return "range_detection_factor" in inspect.getsource(detection_forms)


def bench_selfcal_range(quick: bool) -> dict[str, Any]:
    """Range self-calibration with vs without, live and batch (see RANGE_CAL_SETTINGS)."""
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live

    dur = 60.0 if quick else 120.0
    # (scenario, seed, settings, estimator, extra options, label)
    plan = [
        ("line", 1, "paper", "live", {}, "receiver"),
        ("line", 1, "paper", "batch", {}, "receiver"),
        ("accordion", 1, "paper", "live", {}, "receiver"),
        ("accordion", 1, "paper", "batch", {}, "receiver"),
        ("accordion", 1, "measured", "live", {}, "receiver"),
        ("accordion", 1, "measured", "batch", {}, "receiver"),
        ("accordion", 1, "measured", "live", {"fixed_lag_s": 20.0}, "receiver, fixed lag 20 s"),
        ("accordion", 1, "measured", "batch", {"range_scale_log": False}, "receiver, linear residual"),
        ("accordion", 1, "measured", "batch", {"range_scale_model": "receiver_beacon"}, "receiver x beacon"),
        ("accordion", 1, "measured", "batch", {"robust": "huber"}, "receiver, Huber"),
        ("accordion", 2, "measured", "batch", {}, "receiver"),
        ("accordion", 3, "measured", "batch", {}, "receiver"),
        ("waypoints", 1, "measured", "batch", {"saturation_magnitude": None}, "receiver, saturated ranges kept"),
        ("waypoints", 1, "measured", "batch", {"saturation_magnitude": 2.8}, "receiver, saturated ranges bearing-only"),
    ]
    wired = _builder_hands_detections_to_selfcal()
    sims: dict[tuple[str, int], Any] = {}
    base_cache: dict[tuple, tuple[float, float, float]] = {}
    rows = []
    for scen, seed, sname, mode, extra, label in plan:
        if (scen, seed) not in sims:
            sim = simulate(SimSettings(scen, 5, dur, seed=seed, range_scale_error=0.05))
            sims[(scen, seed)] = (sim, _run(sim), _range_truth(sim))
        sim, run, truth = sims[(scen, seed)]
        fn = estimate_live if mode == "live" else estimate_batch
        common = dict(RANGE_CAL_SETTINGS[sname])
        common.update({k: v for k, v in extra.items() if k in ("fixed_lag_s", "robust")})
        cal_only = {k: v for k, v in extra.items() if k not in common}
        bkey = (scen, seed, mode, tuple(sorted(common.items())))
        if bkey not in base_cache:
            t0 = time.perf_counter()
            base = fn(run, EstimatorSettings(**common))
            base_cache[bkey] = (*_err_halves(base, run), time.perf_counter() - t0)
        e_base, e_base_late, t_base = base_cache[bkey]
        t0 = time.perf_counter()
        cal = fn(run, EstimatorSettings(self_calibrate_range=True, **common, **cal_only))
        t_cal = time.perf_counter() - t0
        e_cal, e_cal_late = _err_halves(cal, run)
        row = {"scenario": scen, "seed": seed, "settings": sname, "estimator": mode, "variant": label,
               "options": {**common, **cal_only}, "robots": 5, "duration_s": dur,
               "error_without_m": e_base, "error_with_m": e_cal,
               "error_without_second_half_m": e_base_late, "error_with_second_half_m": e_cal_late,
               "runtime_without_s": t_base, "runtime_with_s": t_cal, **_scale_rows(cal, truth)}
        if not wired and ("range_scale_model" in cal_only or "saturation_magnitude" in cal_only):
            row["note"] = "no effect yet: the graph builder does not pass target and magnitude to selfcal"
        rows.append(row)
    truth_out = {f"{scen} seed {seed}": {"receivers": {int(k): v for k, v in t["receivers"].items()}, "pairs": t["pairs"],
                                         "odometry_length_ratio": {int(k): v for k, v in t["odometry_length_ratio"].items()}}
                 for (scen, seed), (_, _, t) in sims.items()}
    return {"rows": rows, "truth": truth_out, "sigma_range_rel_sim": 0.113, "builder_passes_detections": wired}


def _md_selfcal_range(r: dict[str, Any]) -> list[str]:
    lines = [f"## 1 Range self-calibration (5 robots, +-5 % per-robot range scale, {r['rows'][0]['duration_s']:.0f} s)", "",
             "`accordion` is a line formation whose members move relative to each other (even robots drive forward "
             "and back, odd ones back and forward, neighbours 0.5-0.8 m apart): in `line` all robots make the same "
             "motion, so the formation's size, i.e. the common range scale, is not observable (sigma ~4.5 % = the "
             "prior 0.1 / sqrt(5)). Settings, the same with and without: `paper` = robust Cauchy, sigmas 0.15 m / "
             "0.15 rad; `measured` = Cauchy, 0.085 m / 0.03 rad (the simulated sensor's noise). Self-calibration "
             "defaults unless the variant says otherwise: one scale per receiver, log range residual, saturated "
             "readings (peak >= 2.8) bearing-only.", "",
             "Truth: *receiver* = the host calibration error the simulator draws; *effective* = what the ranges carry, "
             "receiver x beacon brightness (`tx_gain ** (1/b)`, +-2.6 % per target), geometric mean over the targets "
             "the receiver saw, weighted by good readings; *pair* = receiver x beacon for each (receiver, target).", "",
             *([] if r.get("builder_passes_detections", True) else [
                 "**The graph builder of this tree still calls `selfcal.scaled_range_bearing_factor` itself** (not "
                 "`selfcal.range_detection_factor`): every row has one scale per receiver, the linear residual and the "
                 "saturated readings, whatever its variant says; the rows marked *no effect yet* and the "
                 "`linear residual` row equal their base row.", ""]),
             "| scenario | seed | settings | estimator | variant | error without / with (m) | ratio | ratio, 2nd half | max scale error vs receiver / effective | max pair error | max sigma | runtime without / with (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in r["rows"]:
        pct = lambda k: "-" if row.get(k) is None else f"{100 * row[k]:.2f} %"
        lines.append(f"| {row['scenario']} | {row['seed']} | {row['settings']} | {row['estimator']} | {row['variant']} | "
                     f"{_fmt(row['error_without_m'])} / {_fmt(row['error_with_m'])} | {_fmt(row['error_with_m'] / row['error_without_m'], 2)} | "
                     f"{_fmt(row['error_with_second_half_m'] / row['error_without_second_half_m'], 2)} | "
                     f"{pct('max_error_vs_receiver')} / {pct('max_error_vs_effective')} | {pct('max_pair_error')} | {pct('max_sigma')} | "
                     f"{_fmt(row['runtime_without_s'], 1)} / {_fmt(row['runtime_with_s'], 1)} |")
    lines += ["", "Per robot: estimate +- sigma (error vs receiver truth, vs effective truth):", ""]
    for row in r["rows"]:
        sc = ", ".join(f"{rid}: {v['value']:.4f}+-{v['sigma']:.4f} ({100 * v['error_vs_receiver']:+.1f} %, {100 * v['error_vs_effective']:+.1f} %)"
                       for rid, v in row["per_robot"].items())
        note = f" *{row['note']}*" if row.get("note") else ""
        lines.append(f"- {row['scenario']} seed {row['seed']} {row['settings']} {row['estimator']} {row['variant']}: {sc}{note}")
    lines += ["", "What the simulated runs hold (per receiver: receiver scale, effective scale, good readings and the noise "
              "floor 11.3 %/sqrt(n) of a scale from them; odometry length / true path length, > 1 from wheel slip):", ""]
    for scen, t in r["truth"].items():
        rec = ", ".join(f"{rid}: {v['receiver_scale']:.4f} / {v['effective_scale']:.4f} / {v['good_readings']} / "
                        f"{100 * r['sigma_range_rel_sim'] / math.sqrt(max(1, v['good_readings'])):.2f} %"
                        for rid, v in t["receivers"].items())
        slip = ", ".join(f"{rid}: {v:.4f}" for rid, v in t["odometry_length_ratio"].items())
        worst = max(t["pairs"].items(), key=lambda kv: kv[1]["outlier_share"])
        lines += [f"- {scen}: receivers {rec}", f"  odometry length ratio {slip}; most outliers: pair {worst[0]} "
                  f"{100 * worst[1]['outlier_share']:.0f} %"]
    lines.append("")
    return lines


def bench_selfcal_duration(quick: bool) -> dict[str, Any]:
    """How long the accordion runs must be for every receiver's scale to come within 1 % (issue 9
    asks for it after 2 minutes): batch self-calibration, measured settings, seeds 1-3, at
    growing run lengths; the scale errors against the truths of section 1 and the estimator's
    own sigma, which says how much the run's detections can tell."""
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch

    rows = []
    for dur in ((60.0, 120.0) if quick else (120.0, 240.0, 480.0)):
        for seed in (1, 2, 3):
            sim = simulate(SimSettings("accordion", 5, dur, seed=seed, range_scale_error=0.05))
            run, truth = _run(sim), _range_truth(sim)
            t0 = time.process_time()
            est = estimate_batch(run, EstimatorSettings(self_calibrate_range=True, **RANGE_CAL_SETTINGS["measured"]))
            cpu = time.process_time() - t0
            sc = _scale_rows(est, truth)
            rows.append({"duration_s": dur, "seed": seed, "cpu_s": cpu, "error_with_m": _err(est, run),
                         **{k: sc[k] for k in ("max_error_vs_receiver", "max_error_vs_effective", "max_pair_error", "max_sigma")
                            if k in sc}})
            print(rows[-1], flush=True)
    return {"scenario": "accordion", "robots": 5, "settings": "measured", "estimator": "batch", "rows": rows}


def _md_selfcal_duration(r: dict[str, Any]) -> list[str]:
    lines = ["## 1c Range self-calibration vs run length (accordion, 5 robots, measured settings, batch)", "",
             "Issue 9 asks for every scale within 1 % after 2 minutes. The estimator's own sigma of the worst "
             "receiver (last column) is what the run's detections can tell; while it is above 1 %, errors above "
             "1 % are expected. Truths as in section 1.", "",
             "| run s | seed | max error vs receiver | vs effective | max pair error | max sigma | position error m | CPU s |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in r["rows"]:
        pct = lambda k: "-" if row.get(k) is None else f"{100 * row[k]:.2f} %"
        lines.append(f"| {row['duration_s']:.0f} | {row['seed']} | {pct('max_error_vs_receiver')} | {pct('max_error_vs_effective')} | "
                     f"{pct('max_pair_error')} | {pct('max_sigma')} | {_fmt(row['error_with_m'])} | {row['cpu_s']:.1f} |")
    lines.append("")
    return lines


# ------------------------------------------------------------------ 1b odometry self-calibration
def bench_selfcal(quick: bool) -> dict[str, Any]:
    """Odometry self-calibration (the range part is section ``selfcal_range``)."""
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_live

    dur = 60.0 if quick else 120.0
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
    return {"odometry": odo}


# ------------------------------------------------------------------ 2 frequency reuse
def bench_reuse(quick: bool, modes: tuple[str, ...] = ("gated", "max_mixture")) -> dict[str, Any]:
    from swarm_fg.core.events import Scan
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
    result, _ = solve_lm(graph, initial, settings.batch.batch_max_iterations)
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

    from swarm_fg.core.estimate import RobotTrajectory, SwarmEstimate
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
    from swarm_fg.core.run import RunLog
    from swarm_fg.io.mrclam import import_mrclam
    from swarm_fg.solvers import EstimatorSettings, estimate_live

    if not MRCLAM.exists():
        return {"skipped": f"{MRCLAM} not found"}
    dur = 120.0 if quick else 300.0
    out = {"dataset": "MRCLAM_Dataset6", "window_s": [0.0, dur], "mode": "relative (use_landmarks=False), live iSAM2"}
    config, events, _ = import_mrclam(MRCLAM, start_s=0.0, duration_s=dur)
    run = RunLog.from_events(config, events)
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
    if "selfcal_range" in res:
        lines += _md_selfcal_range(res["selfcal_range"])
    if "selfcal_duration" in res:
        lines += _md_selfcal_duration(res["selfcal_duration"])
    if "selfcal" in res:
        r = res["selfcal"]
        o = r["odometry"]
        lines += ["## 1b Odometry self-calibration (waypoints, 5 robots, +-5 % per-wheel scale, live)", "",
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
    if res.get("notes_md"):  # hand-written notes on earlier variants, kept across regenerations
        lines += [res["notes_md"]]
    return "\n".join(lines)


SECTIONS = {"selfcal_range": bench_selfcal_range, "selfcal_duration": bench_selfcal_duration, "selfcal": bench_selfcal, "reuse": bench_reuse, "timing": bench_timing, "outliers": bench_outliers,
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
    for name in args.only.split(","):
        t0 = time.perf_counter()
        section = SECTIONS[name](args.quick)
        section["bench_runtime_s"] = time.perf_counter() - t0
        # re-read before merging: another section may have been written meanwhile (parallel runs)
        res: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
        res[name] = section
        if name == "selfcal_range":
            res.get("selfcal", {}).pop("range", None)  # the range rows' old home (now this section)
        path.write_text(json.dumps(res, indent=1, default=float))  # merge: sections run separately
        (out / "beyond.md").write_text(markdown(res))
        print(f"{name}: done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
