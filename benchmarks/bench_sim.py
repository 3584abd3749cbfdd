"""How fast is the simulator? Wall and CPU time per run, side by side in one process.

Issue 2's target: simulating 100 robots for 60 s takes well under a minute. Besides that case
it times a few smaller ones (the demo's 5 robots for 120 s, the paper's noise test) and the
cost of writing the log, rotating through the cases in every round so that machine noise hits
all of them alike, and reports the median over rounds. CPU time is given too: on a shared
machine wall time can be several times the CPU time.

Writes ``benchmarks/results/sim.json`` and ``sim.md``.

    python benchmarks/bench_sim.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from swarm_fg.io.log import write_log
from swarm_fg.sim import SimSettings, simulate

CASES = [
    ("flock", 100, 60.0),
    ("waypoints", 100, 60.0),
    ("flock", 5, 120.0),
    ("noise_test", 2, 120.0),
    ("flock", 20, 60.0),
]
TARGET_S = 60.0


def _one(scenario: str, robots: int, duration: float, seed: int, write: bool) -> dict:
    w0, c0 = time.perf_counter(), time.process_time()
    result = simulate(SimSettings(scenario, robots, duration, seed))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    out = {"wall_s": wall, "cpu_s": cpu, "events": len(result.events), "detections": result.stats["detections"]}
    if write:
        with tempfile.TemporaryDirectory() as tmp:
            w0 = time.perf_counter()
            write_log(Path(tmp) / "run.mcap", result.config, result.events)
            out["write_wall_s"] = time.perf_counter() - w0
            out["log_bytes"] = (Path(tmp) / "run.mcap").stat().st_size
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3, help="rounds over all cases (median reported)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"), help="output folder")
    args = ap.parse_args()
    samples: dict[str, list[dict]] = {}
    for rnd in range(args.rounds):
        for scenario, robots, duration in CASES:
            key = f"{scenario} x{robots} {duration:g}s"
            samples.setdefault(key, []).append(_one(scenario, robots, duration, seed=rnd, write=(robots <= 20)))
    rows = []
    for (scenario, robots, duration), (key, runs) in zip(CASES, samples.items()):
        med = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
        rows.append({"case": key, "scenario": scenario, "robots": robots, "duration_s": duration, **med,
                     "sim_time_per_wall_s": duration / med["wall_s"], "rounds": len(runs)})
    target = next(r for r in rows if r["robots"] == 100 and r["scenario"] == "flock")
    report = {
        "benchmark": "sim",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                    "load_avg_1min": os.getloadavg()[0]},
        "target": {"case": target["case"], "limit_wall_s": TARGET_S, "wall_s": target["wall_s"],
                   "cpu_s": target["cpu_s"], "met": target["wall_s"] < TARGET_S},
        "cases": rows,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sim.json").write_text(json.dumps(report, indent=2))
    lines = [
        "# Simulator speed",
        "",
        f"Median of {args.rounds} rounds; machine: {report['machine']['cpus']} CPUs, "
        f"1-min load {report['machine']['load_avg_1min']:.1f}, Python {report['machine']['python']}.",
        "",
        "| case | wall s | CPU s | events | detections | sim s per wall s | log write s | log MB |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        wr = f"{r['write_wall_s']:.2f}" if "write_wall_s" in r else "-"
        mb = f"{r['log_bytes'] / 1e6:.2f}" if "log_bytes" in r else "-"
        lines.append(f"| {r['case']} | {r['wall_s']:.2f} | {r['cpu_s']:.2f} | {int(r['events'])} | "
                     f"{int(r['detections'])} | {r['sim_time_per_wall_s']:.1f} | {wr} | {mb} |")
    t = report["target"]
    lines += ["", f"Target: {t['case']} in under {TARGET_S:.0f} s wall: **{'met' if t['met'] else 'NOT met'}** "
                  f"({t['wall_s']:.1f} s wall, {t['cpu_s']:.1f} s CPU)."]
    (out / "sim.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
