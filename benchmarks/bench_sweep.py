"""`swarm-fg sweep` of 40 short runs: a 4-worker Dask LocalCluster vs the same runs done serially.

The grid (default: flock and line x 3 and 4 robots x seeds 1-10 = 40 runs of 10 simulated
seconds, each compared with ukf, isam2 and batch) is run three times through the real command
(``python -m swarm_fg.cli.main sweep``), each into its own fresh folder: ``--serial``, then
``--workers 4``; then the cluster command again on its folder, which must redo nothing. Checks
that every run finished on both and that the two give the same summaries (every metric of
every method, timings excepted: :func:`swarm_fg.app.sweep.comparable`), and records the wall times
(the whole command, and the execution part the command reports) and the speed-up. This machine
has 2 cores, so 4 workers cannot give more than ~2x, less when other jobs share it.

Writes benchmarks/results/sweep.json and sweep.md.

    python benchmarks/bench_sweep.py [--workers 4] [--seeds 1-10] [--duration 10]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _sweep(out: Path, grid: list[str], mode: list[str]) -> dict:
    cmd = [sys.executable, "-m", "swarm_fg.cli.main", "sweep", "--out", str(out), "--no-progress", *grid, *mode]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)  # the command and its worker processes
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr.strip()[-2000:]}")
    info = json.loads((out / "sweep.json").read_text())
    return {"command": " ".join(["swarm-fg", *cmd[3:]]), "command_wall_s": wall, "command_cpu_s": cpu, "stdout": p.stdout.strip(), **info["last_invocation"],
            "runs_stored": info["runs"], "errors": info["errors"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=4)
    ap.add_argument("--scenarios", default="flock,line")
    ap.add_argument("--robots", default="3,4")
    ap.add_argument("--seeds", default="1-10")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--methods", default="ukf,isam2,batch")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"), help="results folder")
    args = ap.parse_args()

    from swarm_fg.app.sweep import ResultStore, SweepGrid, comparable, parse_int_list, parse_seeds

    grid_args = ["--scenarios", args.scenarios, "--robots", args.robots, "--seeds", args.seeds,
                 "--duration", f"{args.duration:g}", "--methods", args.methods]
    grid = SweepGrid(tuple(args.scenarios.split(",")), parse_int_list(args.robots), parse_seeds(args.seeds),
                     args.duration, tuple(args.methods.split(",")))
    specs = grid.expand()
    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="swarm-fg-bench-sweep-") as tmp:
        serial_dir, dask_dir = Path(tmp) / "serial", Path(tmp) / "dask"
        serial = _sweep(serial_dir, grid_args, ["--serial"])
        print("serial:", serial["stdout"], flush=True)
        dask = _sweep(dask_dir, grid_args, ["--workers", str(args.workers)])
        print("dask:", dask["stdout"], flush=True)
        rerun = _sweep(dask_dir, grid_args, ["--workers", str(args.workers)])
        print("rerun:", rerun["stdout"], flush=True)
        a, b = ResultStore(serial_dir).records(specs), ResultStore(dask_dir).records(specs)
        ok = [r for r in b if r["status"] == "ok"]
        mismatched = [ra["key"] for ra, rb in zip(a, b) if comparable(ra) != comparable(rb)]
        matches = len(a) == len(b) == len(specs) and not mismatched
        pids = sorted({r["pid"] for r in b})
        per_run = [r["wall_time_s"] for r in a if r.get("wall_time_s") is not None]
        sweep_md = (dask_dir / "sweep.md").read_text()
    speedup_exec = serial["wall_time_s"] / dask["wall_time_s"]
    speedup_cmd = serial["command_wall_s"] / dask["command_wall_s"]
    load = os.getloadavg()
    result = {"load_average_start": list(load_start),
        "runs": len(specs), "workers": args.workers, "cpu_count": os.cpu_count(), "load_average": list(load),
        "grid": {"scenarios": args.scenarios, "robots": args.robots, "seeds": args.seeds, "duration_s": args.duration,
                 "methods": args.methods},
        "serial": serial, "dask": dask, "rerun": rerun,
        "all_runs_finished": len(ok) == len(specs), "matches_serial": matches, "mismatched_keys": mismatched,
        "worker_processes_seen": len(pids), "serial_mean_run_wall_s": sum(per_run) / len(per_run) if per_run else None,
        "speedup_execution": speedup_exec, "speedup_command": speedup_cmd,
        "rerun_redid": rerun["ran"],
        "target": "a 4-worker local-cluster sweep of 40 short runs finishes and matches the same runs done serially",
        "met": bool(matches and len(ok) == len(specs) and rerun["ran"] == 0 and len(specs) >= 40 and args.workers >= 4),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(result, indent=2))
    lines = [
        "# Sweep on a Dask local cluster vs serial", "",
        f"{len(specs)} runs: {args.scenarios} x robots {args.robots} x seeds {args.seeds}, {args.duration:g} s simulated each, "
        f"methods {args.methods}. {os.cpu_count()} CPUs; 1-min load average {load_start[0]:.1f} at the start, {load[0]:.1f} at the end "
        "(other jobs share the machine).", "",
        "| invocation | runs done | wall s (execution) | wall s (whole command) | CPU s (command + workers) | speed-up vs serial (execution / command) |",
        "|---|---:|---:|---:|---:|---|",
        f"| serial (`--serial`) | {serial['ran']} | {serial['wall_time_s']:.1f} | {serial['command_wall_s']:.1f} | {serial['command_cpu_s']:.1f} | 1 |",
        f"| local cluster (`--workers {args.workers}`) | {dask['ran']} | {dask['wall_time_s']:.1f} | {dask['command_wall_s']:.1f} | "
        f"{dask['command_cpu_s']:.1f} | {speedup_exec:.2f}x / {speedup_cmd:.2f}x |",
        f"| rerun of the cluster sweep | {rerun['ran']} | {rerun['wall_time_s']:.1f} | {rerun['command_wall_s']:.1f} | {rerun['command_cpu_s']:.1f} | - |",
        "",
        f"- All runs finished on the cluster: {'yes' if len(ok) == len(specs) else 'NO'} ({len(ok)}/{len(specs)}), "
        f"in {len(pids)} worker processes.",
        f"- Cluster summaries identical to the serial ones (every metric of every method; timings excluded): "
        f"{'yes' if matches else 'NO: ' + ', '.join(mismatched)}.",
        f"- Rerun redid {rerun['ran']} runs (resumable: {'yes' if rerun['ran'] == 0 else 'NO'}).",
        f"- Target met: {'yes' if result['met'] else 'NO'}. With 2 cores at most ~2x is possible, and only when the cores "
        "are otherwise idle: with a load average above the core count (other jobs), the 4 workers share the same busy cores "
        "and little or no speed-up shows. The cluster's execution time includes starting its 4 worker processes (each imports "
        "gtsam, scipy and filterpy once: the extra CPU seconds in the table).",
        "", "## The sweep's own table (cluster run)", "", *sweep_md.splitlines()[2:],
    ]
    (out / "sweep.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:14]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
