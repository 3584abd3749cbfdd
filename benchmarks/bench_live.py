"""Live iSAM2 update latency vs swarm size, full smoother vs fixed lag, and memory growth.

For each swarm size (default 5, 20, 100, 200 robots; the simulator's 1 m sensing range, so
large swarms see only their neighbours) a simulated ``flock`` run is replayed through the live
tracker twice, full smoother and fixed lag, each case in its own process (so peak memory is the
case's own). Per keyframe update: median, p95 and max latency; per case: CPU time, factors,
resident memory at the end. ``--long S`` adds a long run (``--long-robots``, default 20) to show
memory growth with and without the fixed lag (issue 10): RSS is sampled every 60 simulated s and
the growth rate after the first two minutes is reported per simulated hour.

Writes ``benchmarks/results/live.json`` and ``live.md``.

    python benchmarks/bench_live.py [--sizes 5 20 100 200] [--duration 30] [--lags 3 5]
        [--factors auto auxiliary] [--long 0] [--long-full] [--no-full]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def factor_settings(factor: str) -> dict:
    """EstimatorSettings fields of a detection-form name: a ``detection_factor`` value (with the
    default target-pose grid), or ``keyframe-grid<S>`` for the keyframe form with
    ``target_pose_grid_s=S`` (``keyframe-grid0``: the exact form); a trailing ``@tick`` builds
    every detection's factor at the tick (``build_on_arrival=False``, the behaviour before
    2026-12-14 19:30 UTC) instead of as its scan arrives."""
    out = {}
    if factor.endswith("@tick"):
        factor = factor[: -len("@tick")]
        out["build_on_arrival"] = False
    if "-grid" in factor:
        name, spacing = factor.split("-grid", 1)
        return {**out, "detection_factor": name, "target_pose_grid_s": float(spacing)}
    return {**out, "detection_factor": factor}


def one_case(robots: int, duration_s: float, lag: float | None, seed: int, factor: str = "keyframe") -> dict:
    """Simulate and replay one case in this process; returns its figures."""
    import numpy as np

    from swarm_fg.core.events import GroundTruth, Odometry, Scan
    from swarm_fg.metrics import evaluate
    from swarm_fg.solvers.tracker import LiveTracker
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings

    from _machine import reference_loop_s

    machine_ref_s = reference_loop_s()  # the shared machine's speed at this case (see _machine)
    res = simulate(SimSettings("flock", robots, duration_s, seed=seed))
    events = [e for e in res.events if isinstance(e, (Odometry, Scan))]
    import swarm_fg.solvers.live  # noqa: F401 - gtsam's import is not the tracker's memory growth

    rss0 = _rss_mb()
    settings = EstimatorSettings(fixed_lag_s=lag, live_covariance=False, **factor_settings(factor))
    tracker = LiveTracker(res.config, settings)
    c0, w0 = time.process_time(), time.perf_counter()
    t_start = events[0].t if events else 0.0
    rss_series = []  # (simulated s, RSS growth MB) every 60 simulated s: memory growth over a long run
    t_next = 60.0
    for e in events:
        tracker.feed(e)
        if e.t - t_start >= t_next:
            rss_series.append((t_next, _rss_mb() - rss0))
            t_next += 60.0
    est = tracker.finish()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    lat = np.array(est.info["latency_s"]) * 1e3
    lat_cpu = np.array(est.info["latency_cpu_s"]) * 1e3
    upd_cpu = np.array(est.info.get("update_cpu_s", [])) * 1e3
    return {
        "robots": robots, "duration_s": duration_s, "mode": "full" if lag is None else f"lag {lag:g} s",
        "detection_factor": factor, "machine_ref_s": machine_ref_s,
        "updates": int(len(lat)), "latency_median_ms": float(np.median(lat)) if len(lat) else None,
        "latency_p95_ms": float(np.percentile(lat, 95)) if len(lat) else None,
        "latency_max_ms": float(lat.max()) if len(lat) else None,
        "cpu_latency_median_ms": float(np.median(lat_cpu)) if len(lat) else None,
        "cpu_latency_p95_ms": float(np.percentile(lat_cpu, 95)) if len(lat) else None,
        "cpu_latency_max_ms": float(lat_cpu.max()) if len(lat) else None,
        "cpu_update_median_ms": float(np.median(upd_cpu)) if len(upd_cpu) else None,
        "cpu_update_p95_ms": float(np.percentile(upd_cpu, 95)) if len(upd_cpu) else None,
        "cpu_s": cpu, "wall_s": wall, "factors_added": tracker.factors_added, "factors_held": tracker.factor_count,
        # building scans' factors as they arrive, between ticks (in cpu_s, not in the latencies)
        "arrival_build_cpu_s": tracker.smoother.arrival_build_cpu_s,
        "robots_estimated": len(est.trajectories), "rss_growth_mb": _rss_mb() - rss0,
        # the live (causal) estimate's mean aligned position error: what a faster form costs
        "live_error_m": float(evaluate(est, [e for e in res.events if isinstance(e, GroundTruth)]).mean_position_error_m),
        "rss_series_mb": rss_series,
        # steady-state growth rate after the first 2 simulated minutes (warm-up: allocator pools,
        # the first lag window), per simulated hour; measured, not extrapolated beyond the rate
        "rss_growth_mb_per_h_after_2min": (
            (rss_series[-1][1] - rss_series[1][1]) / (rss_series[-1][0] - rss_series[1][0]) * 3600.0
            if len(rss_series) >= 4 else None),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 20, 100, 200])
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds per case")
    ap.add_argument("--lags", type=float, nargs="+", default=[3.0, 5.0], help="fixed-lag windows, s")
    ap.add_argument("--factors", nargs="+", default=["keyframe", "compact", "auxiliary"],
                    help="detection factors to compare (first = the default, also with the full smoother; the others "
                         "with fixed lag only)")
    ap.add_argument("--long", type=float, default=0.0, help="also a long run this long (memory growth), s")
    ap.add_argument("--long-robots", type=int, default=20, help="swarm size of the long run")
    ap.add_argument("--long-full", action="store_true", help="the long run also with the full smoother (slow)")
    ap.add_argument("--no-full", action="store_true", help="skip the full-smoother cases (200 robots: tens of CPU minutes)")
    ap.add_argument("--full-sizes", type=int, nargs="+", default=None,
                    help="run the full-smoother case only for these sizes (default: every size, unless --no-full)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--one", nargs=4, metavar=("ROBOTS", "DURATION", "LAG", "FACTOR"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        n, d, lag = int(args.one[0]), float(args.one[1]), None if args.one[2] == "none" else float(args.one[2])
        print(json.dumps(one_case(n, d, lag, args.seed, args.one[3])))
        return
    main_factor, others = args.factors[0], args.factors[1:]
    cases = []
    for n in args.sizes:
        full = not args.no_full and (args.full_sizes is None or n in args.full_sizes)
        cases += [(n, args.duration, lag, main_factor) for lag in (((None,) if full else ()) + tuple(args.lags))]
        cases += [(n, args.duration, lag, f) for f in others for lag in args.lags]
    if args.long > 0:
        if args.long_full:
            cases.append((args.long_robots, args.long, None, main_factor))
        cases.append((args.long_robots, args.long, max(args.lags), main_factor))
    rows = []
    for n, d, lag, factor in cases:
        cmd = [sys.executable, __file__, "--seed", str(args.seed), "--one", str(n), str(d), "none" if lag is None else str(lag), factor]
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            rows.append({"robots": n, "duration_s": d, "mode": "full" if lag is None else f"lag {lag:g} s",
                         "detection_factor": factor,
                         "error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else "failed"})
        else:
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(rows[-1], flush=True)
    write_results(rows, Path(args.out))


def write_results(rows: list[dict], out_dir: Path) -> None:
    """Write ``live.json`` and the markdown table ``live.md`` of these cases into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    measured = dt.datetime.now(dt.UTC).isoformat(timespec="minutes")
    (out_dir / "live.json").write_text(json.dumps({"cases": rows, "cpu_count": os.cpu_count(), "measured_utc": measured},
                                                  indent=2))
    lines = ["Latency per keyframe update, from the keyframe tick until the sinks can draw: building the factors",
             "the tick still has to build (since 2026-12-14 19:30 UTC the live tracker builds a scan's factors as",
             "the scan arrives wherever the tick cannot change them, `build_on_arrival`, and since 2026-12-15",
             "01:00 UTC each robot's keyframe at its last odometry sample before the tick; `@tick` rows build",
             "everything at the tick, as before), the iSAM2 update and reading the estimates (the outlier flags",
             "only with a view attached; none here). Wall clock, and CPU time of the process (on a shared",
             "machine the wall clock includes waiting for a core). CPU s is the whole run, arrival building",
             "included (its share in the next column).", "",
             "| robots | sim s | mode | detections | updates | median ms | p95 ms | max ms | CPU median/p95/max ms | iSAM2 update alone, CPU median/p95 ms | CPU s | of which built on arrival, s | real-time factor (CPU) | live error m | factors held/added | RSS growth MB | MB per h after 2 min | machine reference loop s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['robots']} | {r['duration_s']:g} | {r['mode']} | {r.get('detection_factor', '')} | error: {r['error']} | | | | | | | | | | | | | |")
            continue
        lines.append(f"| {r['robots']} | {r['duration_s']:g} | {r['mode']} | {r.get('detection_factor', 'auxiliary')} | {r['updates']} | {r['latency_median_ms']:.1f} | "
                     f"{r['latency_p95_ms']:.1f} | {r['latency_max_ms']:.1f} | {r['cpu_latency_median_ms']:.1f}/"
                     f"{r['cpu_latency_p95_ms']:.1f}/{r['cpu_latency_max_ms']:.1f} | "
                     f"{'-' if r.get('cpu_update_median_ms') is None else format(r['cpu_update_median_ms'], '.1f')}/"
                     f"{'-' if r.get('cpu_update_p95_ms') is None else format(r['cpu_update_p95_ms'], '.1f')} | "
                     f"{r['cpu_s']:.1f} | {'-' if r.get('arrival_build_cpu_s') is None else format(r['arrival_build_cpu_s'], '.2f')} | "
                     f"{r['duration_s'] / r['cpu_s']:.1f}x | "
                     f"{'' if r.get('live_error_m') is None else format(r['live_error_m'], '.4f')} | "
                     f"{r['factors_held']}/{r['factors_added']} | {r['rss_growth_mb']:.1f} | "
                     f"{'' if r.get('rss_growth_mb_per_h_after_2min') is None else format(r['rss_growth_mb_per_h_after_2min'], '.1f')} | "
                     f"{'' if r.get('machine_ref_s') is None else format(r['machine_ref_s'], '.2f')} |")
    lines += ["", "Detections (`EstimatorSettings.detection_factor`), side by side on the same runs: `keyframe` (the",
              "default: the observer's offset folded into the measurement; the target's pose variables on the",
              "live tracker's default grid, `target_pose_grid_s`: since 2026-12-14 22:00 UTC the keyframe",
              "interval, i.e. the target's keyframe with its motion since folded in, once a pair has been in the",
              "graph for `compact_settle_s`; 0.5 s before), `keyframe-grid<S>` (an S-second grid, one pose per",
              "robot and slot; `keyframe-grid0`: a target pose at each detection's own time, the exact form and",
              "the default before 2026-12-14 17:00 UTC), `compact` (no",
              "variable per detection; opt-in, see its caveat in the settings) and `auxiliary` (the previous",
              "formulation: two auxiliary poses per detection); `<form>@tick`: that form with every factor built",
              "at the tick (`build_on_arrival=False`). Live error: the causal estimate's mean aligned",
              "position error against the truth.", "",
              "RSS growth of a short run is mostly the tracker's peak working set (iSAM2's Bayes tree over the",
              "whole swarm and the lag window), not retained state; retention shows in a long run (`--long S`) as",
              "the growth rate after the first two simulated minutes (RSS sampled every 60 simulated s), per",
              "simulated hour. The live covariances are off here (`live_covariance=False`); bench_realtime.py",
              "measures them.",
              "",
              "Machine reference loop: the CPU seconds of a fixed pure-Python loop, measured just before each",
              "case (`benchmarks/_machine.py`). This shared machine's speed drifts by up to 2x within an hour",
              "(the loop takes 0.14-0.28 s), and every figure of a row moves with it.",
              "",
              "The long run's live error is not comparable to the short runs': the simulated flock splits into",
              "2-3 groups out of each other's 1 m sensing range after ~10 simulated minutes (seed 1: one",
              "connected detection graph per minute up to 10 min, then 2-3), and where the groups are relative",
              "to each other is then unobservable; the error over all robots grows from 0.02 m (first 10 min)",
              "to ~1 m (last 5 min) (measured 2026-12-14 with the fixed lag of 3 s)."]
    (out_dir / "live.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
