"""Real-time factor: compute time per simulated second of the live tracker and the UKF, side by side.

For each swarm size (default 5, 20 and 100 robots, ``flock`` scenario, the simulator's 1 m
sensing range, so a large swarm sees only its neighbours) one run is simulated, and the same
run is then estimated, one after the other in this process, by

* ``isam2 full``: ``swarm_fg.solvers.estimate_live`` with the default settings (full iSAM2, live
  covariances on);
* ``isam2 lag``: the same with ``EstimatorSettings(fixed_lag_s=LAG)``;
* ``isam2 lag, cov every LAG s``: fixed lag, each robot's marginal covariance recomputed at most
  every LAG s (``live_covariance_interval_s``; carried, rotated, in between);
* ``isam2 lag, no live cov``: fixed lag and ``live_covariance=False`` (no marginal covariances
  at every update: the fastest live configuration);
* ``ukf``: ``swarm_fg.baseline.ukf.estimate_ukf`` (the paper's baseline, its direct-estimation
  initialisation included).

Figures per (size, method): CPU seconds (``time.process_time``, all threads: the honest number
on a shared, loaded machine) and wall seconds per simulated second, the real-time factor
(simulated s / CPU s; > 1 = faster than real time), the ratio against the UKF measured in the
same run, and the mean aligned position error (a check that each run estimated something).
Runs are short (default 60 / 30 / 20 s simulated) so the whole benchmark stays within ~10
minutes; nothing is extrapolated: the table reports what ran. The imports and a tiny warm-up
run happen before anything is timed.

Writes benchmarks/results/realtime.json and realtime.md.

    python benchmarks/bench_realtime.py [--sizes 5 20 100] [--durations 60 30 20] [--lag 5] [--seed 1]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import time
from pathlib import Path

from _machine import reference_loop_s

ROOT = Path(__file__).resolve().parents[1]


def _run_log(res):
    from swarm_fg.core.run import RunLog

    ev = res.events
    return RunLog.from_events(res.config, ev)


def _methods(lag: float):
    from swarm_fg.baseline.ukf import estimate_ukf
    from swarm_fg.solvers import EstimatorSettings, estimate_live

    return {
        "isam2 full": lambda run: estimate_live(run, EstimatorSettings(use_landmarks=False)),
        f"isam2 lag {lag:g} s": lambda run: estimate_live(run, EstimatorSettings(use_landmarks=False, fixed_lag_s=lag)),
        f"isam2 lag {lag:g} s, cov every {lag:g} s": lambda run: estimate_live(
            run, EstimatorSettings(use_landmarks=False, fixed_lag_s=lag, live_covariance_interval_s=lag)),
        f"isam2 lag {lag:g} s, no live cov": lambda run: estimate_live(
            run, EstimatorSettings(use_landmarks=False, fixed_lag_s=lag, live_covariance=False)),
        "ukf": lambda run: estimate_ukf(run),
    }


def _measure(fn, run, duration_s: float) -> dict:
    from swarm_fg.core.errors import SwarmFGError
    from swarm_fg.metrics import evaluate

    c0, w0 = time.process_time(), time.perf_counter()
    try:
        est = fn(run)
    except (SwarmFGError, RuntimeError, ValueError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}", "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - w0}
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    try:
        err = float(evaluate(est, run.ground_truth).mean_position_error_m)
    except SwarmFGError:
        err = float("nan")
    return {"cpu_s": cpu, "wall_s": wall, "cpu_s_per_sim_s": cpu / duration_s, "wall_s_per_sim_s": wall / duration_s,
            "realtime_factor_cpu": duration_s / cpu, "realtime_factor_wall": duration_s / wall,
            "robots_estimated": len(est.trajectories), "mean_position_error_m": err if err == err else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 20, 100], help="swarm sizes")
    ap.add_argument("--durations", type=float, nargs="+", default=[60.0, 30.0, 20.0],
                    help="simulated seconds per size (one value, or one per size)")
    ap.add_argument("--lag", type=float, default=3.0, help="fixed-lag window of the lagged live tracker, s (default 3)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"), help="results folder")
    args = ap.parse_args()
    durations = args.durations * len(args.sizes) if len(args.durations) == 1 else args.durations
    if len(durations) != len(args.sizes):
        ap.error("give one duration, or one per size")

    from swarm_fg.sim import SimSettings, simulate

    methods = _methods(args.lag)
    warm = _run_log(simulate(SimSettings("flock", 3, 4.0, seed=99)))
    for fn in methods.values():  # imports, first-call caches
        _measure(fn, warm, 4.0)

    cases = []
    t_all = time.perf_counter()
    for n, d in zip(args.sizes, durations):
        t0 = time.perf_counter()
        res = simulate(SimSettings("flock", n, d, seed=args.seed))
        run = _run_log(res)
        case = {"robots": n, "duration_s": d, "sim_wall_s": time.perf_counter() - t0,
                "detections": sum(len(s.detections) for s in run.scans), "methods": {},
                "machine_ref_s": reference_loop_s()}  # the shared machine's speed at this case (see _machine)
        for name, fn in methods.items():
            case["methods"][name] = m = _measure(fn, run, d)
            print(f"{n} robots, {d:g} s: {name}: {json.dumps(m)}", flush=True)
        ukf_cpu = case["methods"]["ukf"].get("cpu_s")
        for name, m in case["methods"].items():
            m["cpu_ratio_vs_ukf"] = (m["cpu_s"] / ukf_cpu) if (ukf_cpu and "error" not in m and "error" not in case["methods"]["ukf"]) else None
        cases.append(case)
    lag_names = (f"isam2 lag {args.lag:g} s", f"isam2 lag {args.lag:g} s, cov every {args.lag:g} s",
                 f"isam2 lag {args.lag:g} s, no live cov")
    targets = []
    for c in cases:
        for lag_name in lag_names:
            if c["robots"] not in (100, 200):
                continue
            m = c["methods"][lag_name]
            if c["robots"] == 100:
                targets.append({"target": f"100 robots: live tracker with fixed-lag at least 5x faster than real time ({lag_name})",
                                "value": m.get("realtime_factor_cpu"), "threshold": 5.0,
                                "met": bool(m.get("realtime_factor_cpu") and m["realtime_factor_cpu"] >= 5.0)})
            else:
                targets.append({"target": f"200 robots: live tracker still faster than real time ({lag_name})",
                                "value": m.get("realtime_factor_cpu"), "threshold": 1.0,
                                "met": bool(m.get("realtime_factor_cpu") and m["realtime_factor_cpu"] >= 1.0)})
    load = os.getloadavg()
    result = {"cases": cases, "lag_s": args.lag, "seed": args.seed, "targets": targets, "cpu_count": os.cpu_count(),
              "load_average": list(load), "python": platform.python_version(), "total_wall_s": time.perf_counter() - t_all,
              "measured_utc": dt.datetime.now(dt.UTC).isoformat(timespec="minutes")}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "realtime.json").write_text(json.dumps(result, indent=2))

    lines = ["# Real-time factor: live tracker vs UKF", "",
             f"flock scenario, 1 m sensing range, seed {args.seed}; each size simulated once and estimated by every "
             f"method in turn in one process. RTF = simulated s / compute s (> 1: faster than real time); CPU = "
             f"process CPU time (all threads), wall = elapsed. {os.cpu_count()} CPUs, load average at the end "
             f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (other jobs share the machine: wall times include waiting for a core).", "",
             "Machine reference loop: CPU s of a fixed pure-Python loop before each size (`benchmarks/_machine.py`; "
             "this shared machine's speed drifts by up to 2x within an hour, and the absolute figures with it; the ratio "
             "to the UKF, measured in the same process minutes apart, moves much less).", "",
             "| robots | sim s | detections | method | CPU s | CPU s per sim s | RTF (CPU) | RTF (wall) | CPU vs UKF | mean pos err (m) | machine reference loop s |",
             "|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for c in cases:
        for name, m in c["methods"].items():
            if "error" in m:
                lines.append(f"| {c['robots']} | {c['duration_s']:g} | {c['detections']} | {name} | error: {m['error']} | | | | | | |")
                continue
            ratio = f"{m['cpu_ratio_vs_ukf']:.3f}" if m["cpu_ratio_vs_ukf"] is not None else "-"
            err = f"{m['mean_position_error_m']:.3f}" if m["mean_position_error_m"] is not None else "-"
            lines.append(f"| {c['robots']} | {c['duration_s']:g} | {c['detections']} | {name} | {m['cpu_s']:.2f} | "
                         f"{m['cpu_s_per_sim_s']:.4f} | {m['realtime_factor_cpu']:.1f} | {m['realtime_factor_wall']:.1f} | {ratio} | {err} | "
                         f"{'' if c.get('machine_ref_s') is None else format(c['machine_ref_s'], '.2f')} |")
    if targets:
        lines += ["", "| target (issue 10) | measured RTF (CPU) | met |", "|---|---:|---|"]
        for t in targets:
            v = f"{t['value']:.1f}" if t["value"] is not None else "-"
            lines.append(f"| {t['target']} | {v} | {'yes' if t['met'] else 'NO'} |")
    (out / "realtime.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
