"""A large decentralized swarm on Dask: 1 vs 2 workers side by side (issue 27 item 4).

One ``flock`` run of ``--robots`` robots for ``--duration`` simulated seconds is simulated (its
wall time reported on its own), then run by ``swarm_fg.app.decentral_dask.run_partitioned``
once per entry of ``--workers`` (default 1 and 2): a local Dask cluster of that many
single-threaded worker processes, one spatial partition per worker, every robot its own GBP
estimator over the simulated RFM69 radio (default 2 m range, 0.5 m fade zone, no extra loss).

Per run: wall time of the rounds (cluster start and event shipping reported apart as setup),
real-time factor (simulated s / wall s of the rounds), CPU s of each partition's rounds, packets
and payload bytes that crossed between partitions vs all sent, the machine's load average and
reference loop before and after; the speed-up is wall(1 worker) / wall(N workers) from the same
run. The views (every robot's neighbourhood every ``--view-every`` s, after ``--warmup`` s) are
scored as in bench_decentral.py (aligned RMS, NEES, neighbours' agreement) and checked identical
across the worker counts (the partitioned radio's draws do not depend on the split).

Writes benchmarks/results/NAME.json and NAME.md (``--name``, default decentral_scale).

    python benchmarks/bench_decentral_scale.py [--robots 1000] [--duration 30] [--workers 1 2]
        [--seed 1] [--view-every 5] [--warmup 10] [--name decentral_scale]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from _machine import reference_loop_s

ROOT = Path(__file__).resolve().parents[1]


def _views_identical(a, b) -> bool:
    if [(v.t, v.observer) for v in a.views] != [(v.t, v.observer) for v in b.views]:
        return False
    for va, vb in zip(a.views, b.views):
        if set(va.entries) != set(vb.entries):
            return False
        for j in va.entries:
            if not np.allclose(va.entries[j][1], vb.entries[j][1], rtol=0, atol=1e-9):
                return False
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="Dask worker counts, run in this order")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--view-every", type=float, default=5.0, help="view sampling period, s")
    ap.add_argument("--warmup", type=float, default=10.0, help="views before this time (s) are not scored")
    ap.add_argument("--name", default="decentral_scale", help="results file stem under --out")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--render-only", action="store_true", help="only rewrite NAME.md from NAME.json")
    args = ap.parse_args()
    if args.render_only:
        d = json.loads((args.out / f"{args.name}.json").read_text())
        _write_md(d["meta"], d["rows"], args.out / f"{args.name}.md", args.warmup)
        return

    import logging

    from swarm_fg.app.decentral_dask import run_partitioned, scale_summary
    from swarm_fg.sim import SimSettings, simulate

    logging.getLogger("distributed").setLevel(logging.ERROR)
    ref_before = reference_loop_s()
    t0 = time.perf_counter()
    c0 = time.process_time()
    sim = simulate(SimSettings("flock", args.robots, args.duration, seed=args.seed))
    sim_wall, sim_cpu = time.perf_counter() - t0, time.process_time() - c0
    print(
        f"simulated {args.robots} robots x {args.duration:g} s in {sim_wall:.1f} s wall ({sim_cpu:.1f} s CPU)",
        flush=True,
    )
    rows, runs = [], []
    for w in args.workers:
        load0 = os.getloadavg()
        ref0 = reference_loop_s()
        run, counters = run_partitioned(sim, w, workers=w, seed=args.seed, view_every_s=args.view_every)
        load1 = os.getloadavg()
        ref1 = reference_loop_s()
        summ = scale_summary(sim, run, counters, args.warmup, sim_wall)
        c = counters
        row = {
            "workers": w,
            "partitions": c.partitions,
            "rounds_wall_s": c.rounds_wall_s,
            "setup_s": c.setup_s,
            "real_time_factor": args.duration / c.rounds_wall_s if c.rounds_wall_s > 0 else None,
            "sim_s": run.duration_s,
            "cell_cpu_s": c.cell_cpu_s,
            "cross_packets": c.cross_packets,
            "cross_payload_bytes": c.cross_payload_bytes,
            "sent_packets": c.local_packets,
            "sent_payload_bytes": c.local_payload_bytes,
            "radio": dict(run.radio_stats),
            "views": summ["views"],
            "load_avg_before": [round(x, 2) for x in load0],
            "load_avg_after": [round(x, 2) for x in load1],
            "reference_loop_s": [round(ref0, 3), round(ref1, 3)],
        }
        rows.append(row)
        runs.append(run)
        v = row["views"]
        print(
            f"{w} worker(s): rounds {c.rounds_wall_s:.1f} s wall ({row['real_time_factor']:.3f}x real time), setup "
            f"{c.setup_s:.1f} s, partition CPU {[round(x, 1) for x in c.cell_cpu_s]} s, crossed "
            f"{c.cross_payload_bytes} of {c.local_payload_bytes} payload bytes, view RMS "
            f"{v.get('view_rms_mean_m')}, load {load0[0]:.2f}->{load1[0]:.2f}",
            flush=True,
        )
    base = rows[0]["rounds_wall_s"]
    for r in rows:
        r["speedup_vs_first"] = base / r["rounds_wall_s"] if r["rounds_wall_s"] > 0 else None
    identical = all(_views_identical(runs[0], r) for r in runs[1:])
    ref_after = reference_loop_s()
    meta = {
        "command": f"python benchmarks/bench_decentral_scale.py --robots {args.robots} --duration {args.duration:g} "
        f"--workers {' '.join(map(str, args.workers))} --seed {args.seed} --view-every {args.view_every:g} "
        f"--warmup {args.warmup:g} --name {args.name}",
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "reference_loop_s": [round(ref_before, 3), round(ref_after, 3)],
        "simulation_wall_s": sim_wall,
        "simulation_cpu_s": sim_cpu,
        "views_identical_across_workers": identical,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    _write_md(meta, rows, args.out / f"{args.name}.md", args.warmup)


def _write_md(meta: dict, rows: list[dict], path: Path, warmup: float) -> None:
    """The Markdown table of a run (also from its JSON: ``--render-only``)."""
    base_cpu = max(rows[0]["cell_cpu_s"])
    for r in rows:
        r["cpu_real_time_factor"] = r["sim_s"] / max(r["cell_cpu_s"])
        r["cpu_speedup_vs_first"] = base_cpu / max(r["cell_cpu_s"])
    sim_wall, sim_cpu, identical = (
        meta["simulation_wall_s"],
        meta["simulation_cpu_s"],
        meta["views_identical_across_workers"],
    )
    lines = [
        "# A large decentralized swarm on Dask, 1 vs 2 workers (bench_decentral_scale.py)",
        "",
        f"`{meta['command']}` — {meta['date_utc']}, {meta['cpus']} CPUs, reference loop {meta['reference_loop_s']} s.",
        "",
        (
            f"Simulation of the run (not part of the rounds): {sim_wall:.1f} s wall, {sim_cpu:.1f} s CPU. "
            "Rounds = the decentralized simulation's message rounds (wall s; real-time factor = simulated s / that); "
            "setup = starting the local cluster and shipping each partition its events. CPU real-time factor = "
            "simulated s / the busiest partition's CPU s (what the rounds would take with a core per worker and no "
            "other load); CPU speed-up = the first row's busiest partition CPU / this row's. Crossed = packet copies "
            "handed to another partition (payload bytes; Dask's framing not counted) vs every packet sent. View RMS = "
            f"every robot's aligned view after {warmup:g} s (as bench_decentral.py). Views identical across worker "
            f"counts: {identical}."
        ),
        "",
        "| workers | rounds wall (s) | real-time factor | speed-up | CPU real-time factor | CPU speed-up | setup (s) | partition CPU (s) | crossed packets | crossed bytes | sent packets | sent bytes | view RMS (m) | NEES median | agreement (m) | load avg before / after | ref. loop (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def f(x, nd=4):
        return "-" if x is None else f"{x:.{nd}f}"

    for r in rows:
        v = r["views"]
        lines.append(
            f"| {r['workers']} | {r['rounds_wall_s']:.1f} | {f(r['real_time_factor'], 3)} | "
            f"{f(r['speedup_vs_first'], 2)} | {f(r['cpu_real_time_factor'], 3)} | {f(r['cpu_speedup_vs_first'], 2)} | "
            f"{r['setup_s']:.1f} | {' / '.join(f'{x:.1f}' for x in r['cell_cpu_s'])} | "
            f"{r['cross_packets']} | {r['cross_payload_bytes']} | {r['sent_packets']} | {r['sent_payload_bytes']} | "
            f"{f(v.get('view_rms_mean_m'))} | {f(v.get('view_nees_median'), 2)} | {f(v.get('agreement_rms_m'))} | "
            f"{r['load_avg_before'][0]:.2f} / {r['load_avg_after'][0]:.2f} | "
            f"{r['reference_loop_s'][0]:.3f} / {r['reference_loop_s'][1]:.3f} |"
        )
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
