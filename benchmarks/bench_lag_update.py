"""The fixed-lag update's cost: marginalisation inside every update (gtsam's
IncrementalFixedLagSmoother) against marginalisation as its own step once the estimate is out
(``swarm_fg.solvers.lag_smoother.SplitLagSmoother``, what the live smoother uses), side by side
(``isam2.marginalize_between_updates`` False / True).

Each run: the flock scenario simulated once per seed, fed event by event to a ``LiveTracker`` set
up as ``track --port`` sets it up (3 s fixed lag, live covariances between updates, a sink that
reads no outlier flags; unlike a port session the per-update history is kept, so the live
estimate is scored over the whole run), once with each smoother, in alternating order in this
process. Figures per update after the first 20 s: the tracker's CPU latency (tick to estimate),
the iSAM2 update alone, the marginalisation (outside the latency), and the whole run's CPU and
aligned error. Writes benchmarks/results/lag_update.{json,md}.

    python benchmarks/bench_lag_update.py [--robots 20] [--duration 120] [--seeds 1 2 3]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from _machine import reference_loop_s

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OUT = Path(__file__).with_name("results")
WARMUP_S = 20.0


class _Sink:
    uses_outliers = False

    def on_update(self, update) -> None:
        pass

    def close(self) -> None:
        pass


def _one(res, truth, between_updates: bool) -> dict:
    from swarm_fg.metrics import evaluate
    from swarm_fg.solvers import EstimatorSettings
    from swarm_fg.solvers.tracker import LiveTracker

    s = EstimatorSettings().with_overrides(
        use_landmarks=False,
        fixed_lag_s=3.0,
        live_covariance_between_updates=True,
        marginalize_between_updates=between_updates,
    )
    tr = LiveTracker(res.config, s, [_Sink()])  # the history, so the causal estimate is scored over the run
    c0 = time.process_time()
    for e in res.events:
        tr.feed(e)
    est = tr.finish()
    cpu = time.process_time() - c0
    info = est.info
    t = np.array(info["update_times_s"])
    sel = t >= t[0] + WARMUP_S
    lat = np.array(info["latency_cpu_s"])[sel] * 1e3
    upd = np.array(info["update_cpu_s"])[sel] * 1e3
    return {
        "updates": int(sel.sum()),
        "latency_cpu_p50_ms": float(np.median(lat)),
        "latency_cpu_p95_ms": float(np.percentile(lat, 95)),
        "latency_cpu_max_ms": float(lat.max()),
        "update_cpu_p50_ms": float(np.median(upd)),
        "update_cpu_p95_ms": float(np.percentile(upd, 95)),
        "marginalize_cpu_ms_per_update": 1e3 * info.get("marginalize_cpu_s", 0.0) / max(1, info["updates"]),
        "run_cpu_s": cpu,
        "aligned_error_m": float(evaluate(est, truth).mean_position_error_m),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--duration", type=float, default=120.0, help="simulated s (default 120)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    args = ap.parse_args()

    from swarm_fg.core.run import RunLog
    from swarm_fg.sim import SimSettings, simulate
    kinds = {  # isam2.marginalize_between_updates
        "inline (gtsam IncrementalFixedLagSmoother)": False,
        "split (SplitLagSmoother)": True,
    }
    ref0 = reference_loop_s()
    rows = []
    for seed in args.seeds:
        res = simulate(SimSettings("flock", args.robots, args.duration, seed=seed))
        truth = RunLog.from_events(res.config, res.events).ground_truth
        order = list(kinds) if seed % 2 else list(reversed(kinds))
        for name in order:
            r = _one(res, truth, kinds[name])
            rows.append({"seed": seed, "smoother": name, **r})
            print(seed, name, {k: round(v, 4) for k, v in r.items()}, flush=True)
    out = {
        "robots": args.robots,
        "duration_s": args.duration,
        "seeds": args.seeds,
        "fixed_lag_s": 3.0,
        "warmup_s": WARMUP_S,
        "rows": rows,
        "machine_ref_s": [ref0, reference_loop_s()],
        "load_average": os.getloadavg(),
        "measured_utc": dt.datetime.now(dt.UTC).isoformat(timespec="minutes"),
    }
    OUT.mkdir(exist_ok=True)
    (OUT / "lag_update.json").write_text(json.dumps(out, indent=2))
    lines = [
        "# The fixed-lag update: marginalisation inside it vs after it",
        "",
        f"Flock, {args.robots} robots x {args.duration:g} s, seeds {' '.join(map(str, args.seeds))}; `LiveTracker` "
        "as `track --port` sets it up (3 s lag, live covariances between updates; the history kept for scoring), fed event by event; the two "
        f"smoothers alternate in one process. Per update after the first {WARMUP_S:g} s, CPU ms. Measured "
        f"{out['measured_utc']} UTC, load average {out['load_average'][0]:.1f}, machine reference loop "
        f"{ref0:.2f} / {out['machine_ref_s'][1]:.2f} s.",
        "",
        "| seed | smoother | latency p50 / p95 / max | update alone p50 / p95 | marginalise per update (outside) | run CPU s | aligned error m |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['smoother']} | {r['latency_cpu_p50_ms']:.2f} / {r['latency_cpu_p95_ms']:.2f} / "
            f"{r['latency_cpu_max_ms']:.1f} | {r['update_cpu_p50_ms']:.2f} / {r['update_cpu_p95_ms']:.2f} | "
            f"{r['marginalize_cpu_ms_per_update']:.2f} | {r['run_cpu_s']:.2f} | {r['aligned_error_m']:.4f} |"
        )
    by = {name: [r for r in rows if r["smoother"] == name] for name in kinds}
    a, b = by[list(kinds)[0]], by[list(kinds)[1]]
    ratio95 = [y["latency_cpu_p95_ms"] / x["latency_cpu_p95_ms"] for x, y in zip(a, b)]
    ratio50 = [y["latency_cpu_p50_ms"] / x["latency_cpu_p50_ms"] for x, y in zip(a, b)]
    lines += [
        "",
        f"Split / inline latency p50 ratio per seed: {', '.join(f'{x:.2f}' for x in ratio50)}; "
        f"p95: {', '.join(f'{x:.2f}' for x in ratio95)}.",
    ]
    (OUT / "lag_update.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
