"""Does the live view slow the estimator? Update latency with the views on vs off, side by side.

Runs the live tracker (iSAM2) over one simulated run several times, rotating through the modes
in every round so that machine noise hits all of them alike:

* ``off`` — no sinks;
* ``foxglove`` — :class:`FoxgloveSink` as ``track --foxglove`` makes it (scenes built on the
  sink's own thread from the latest snapshot) with a real WebSocket client subscribed (a
  separate process, like the Foxglove app) and the scene recorded into an MCAP log;
  ``foxglove_sync`` the same with ``threaded=False`` (every scene built inside ``on_update``);
* ``plot`` — :class:`LivePlotSink` drawing in its own process (headless: Agg to a PNG; with a
  window the drawing process differs only in its canvas);
* ``both`` — ``foxglove`` and ``plot`` together (defaults, as ``track --foxglove --plot``).

Per update it measures the smoother's own latency (``latency_s``: the iSAM2 update and the
marginals) and the caller's latency: the wall time of the ``feed()`` call that produced the
update, sinks included — what an operator waits for. Writes ``benchmarks/results/view.json`` and
``view.md``. Target (issue 8): the median caller latency with a view on within 10 % of off.

    python benchmarks/bench_view.py [--robots 5 --duration 120 --rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CLIENT = r"""
import asyncio, json, sys
import websockets
async def main(port):
    n = 0
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        chans = []
        while not chans:
            m = json.loads(await ws.recv())
            if m["op"] == "advertise":
                chans = m["channels"]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": c["id"]} for i, c in enumerate(chans)]}))
        try:
            async for m in ws:
                n += isinstance(m, bytes)
        except websockets.ConnectionClosed:
            pass
    print(n)
asyncio.run(main(int(sys.argv[1])))
"""


def run_once(mode: str, config, events, tmp: Path) -> dict:
    from swarm_fg.io.log import LogWriter
    from swarm_fg.solvers.tracker import LiveTracker
    from swarm_fg.viz.foxglove_stream import FoxgloveSink
    from swarm_fg.viz.live_plot import LivePlotSink

    sinks = []
    client = writer = None
    if mode in ("foxglove", "foxglove_sync", "both"):
        writer = LogWriter(tmp / f"{mode}.mcap", config)
        fox = FoxgloveSink(config, port=0, log_writer=writer, close_grace_s=0.2, threaded=mode != "foxglove_sync")
        client = subprocess.Popen([sys.executable, "-c", CLIENT, str(fox.port)], stdout=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        while fox.clients_subscribed == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        sinks.append(fox)
    if mode in ("plot", "both"):
        sinks.append(LivePlotSink(config, window=False, png_path=tmp / f"{mode}.png", interval_s=0.1))
    tracker = LiveTracker(config, sinks=sinks)
    caller, caller_cpu = [], []
    t_start = time.perf_counter()
    cpu_start = time.process_time()
    for e in events:
        n0 = tracker.updates_sent
        t0 = time.perf_counter()
        c0 = time.thread_time()
        tracker.feed(e)
        if tracker.updates_sent > n0:
            caller.append(time.perf_counter() - t0)
            caller_cpu.append(time.thread_time() - c0)
    estimate = tracker.finish()
    wall = time.perf_counter() - t_start
    process_cpu = time.process_time() - cpu_start
    tracker.close()
    if writer is not None:
        writer.close()
    received = int(client.communicate(timeout=60)[0].strip() or 0) if client is not None else None
    sink_caller = sum(getattr(s, "caller_time_s", 0.0) for s in sinks)
    sink_cpu = sum(getattr(s, "caller_cpu_s", 0.0) for s in sinks)
    return {"mode": mode, "latency_s": list(estimate.info["latency_s"]), "caller_s": caller, "caller_cpu_s": caller_cpu,
            "wall_s": wall, "process_cpu_s": process_cpu,
            "updates": tracker.updates_sent, "sink_caller_s": sink_caller, "sink_cpu_s": sink_cpu,
            "client_messages": received}


def summarise(runs: list[dict]) -> dict:
    lat = np.concatenate([r["latency_s"] for r in runs])
    cal = np.concatenate([r["caller_s"] for r in runs])
    cpu = np.concatenate([r["caller_cpu_s"] for r in runs])
    updates = sum(r["updates"] for r in runs)
    return {
        "updates": int(updates),
        "latency_median_ms": 1e3 * float(np.median(lat)), "latency_mean_ms": 1e3 * float(np.mean(lat)),
        "caller_median_ms": 1e3 * float(np.median(cal)), "caller_mean_ms": 1e3 * float(np.mean(cal)),
        "caller_p95_ms": 1e3 * float(np.percentile(cal, 95)),
        "caller_cpu_median_ms": 1e3 * float(np.median(cpu)), "caller_cpu_mean_ms": 1e3 * float(np.mean(cpu)),
        "wall_s_mean": float(np.mean([r["wall_s"] for r in runs])),
        "process_cpu_s_mean": float(np.mean([r["process_cpu_s"] for r in runs])),
        "sink_on_update_us": 1e6 * sum(r["sink_caller_s"] for r in runs) / max(updates, 1),
        "sink_on_update_cpu_us": 1e6 * sum(r["sink_cpu_s"] for r in runs) / max(updates, 1),
        "client_messages": [r["client_messages"] for r in runs],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=5)
    ap.add_argument("--duration", type=float, default=120.0, help="simulated seconds")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    args = ap.parse_args(argv)

    from swarm_fg.sim import SimSettings, simulate

    load_start = [round(x, 2) for x in os.getloadavg()]
    sim = simulate(SimSettings(scenario=args.scenario, robots=args.robots, duration_s=args.duration, seed=1))
    modes = ["off", "foxglove", "foxglove_sync", "plot", "both"]
    runs: dict[str, list[dict]] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory() as d:
        for k in range(args.rounds):
            for m in modes[k % len(modes):] + modes[:k % len(modes)]:  # rotate the order each round
                runs[m].append(run_once(m, sim.config, sim.events, Path(d)))
                print(f"round {k + 1} {m:<9} {runs[m][-1]['wall_s']:.2f} s", file=sys.stderr)
    res = {m: summarise(r) for m, r in runs.items()}
    base = res["off"]
    for m in modes:
        # paired per round (the machine's load drifts between rounds): ratio of that round's medians
        per_round = [float(np.median(a["caller_s"]) / np.median(o["caller_s"])) for a, o in zip(runs[m], runs["off"])]
        res[m]["caller_median_ratio_per_round"] = per_round
        res[m]["caller_median_ratio_round_median"] = float(np.median(per_round))
        res[m]["caller_median_ratio"] = res[m]["caller_median_ms"] / base["caller_median_ms"]
        res[m]["caller_mean_ratio"] = res[m]["caller_mean_ms"] / base["caller_mean_ms"]
        res[m]["caller_cpu_mean_ratio"] = res[m]["caller_cpu_mean_ms"] / base["caller_cpu_mean_ms"]
        res[m]["process_cpu_ratio"] = res[m]["process_cpu_s_mean"] / base["process_cpu_s_mean"]
        res[m]["sink_cost_share"] = res[m]["sink_on_update_cpu_us"] * 1e-3 / base["caller_cpu_mean_ms"]
        res[m]["within_10_percent"] = bool(res[m]["caller_median_ratio_round_median"] <= 1.10)
    out = {"benchmark": "view", "scenario": args.scenario, "robots": args.robots, "duration_s": args.duration,
           "rounds": args.rounds, "python": platform.python_version(), "machine": platform.machine(),
           "cpus": os.cpu_count(), "niceness": os.nice(0), "loadavg_start": load_start,
           "loadavg_end": [round(x, 2) for x in os.getloadavg()], "results": res}
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "view.json").write_text(json.dumps(out, indent=2) + "\n")
    lines = [
        f"# Live view overhead ({args.scenario}, {args.robots} robots, {args.duration:.0f} s simulated, "
        f"{args.rounds} rounds, {out['cpus']} CPUs)",
        "",
        "Caller latency = wall time of the `feed()` call that produced an update, sinks included "
        "(what an operator waits for); caller CPU = the main thread's CPU time in those calls (robust "
        "to other load on the machine); process CPU = the whole tracker process (all its threads) over "
        "the run; iSAM2 = the smoother's own `latency_s`; sink CPU = the calling thread's CPU time inside the "
        "sinks' `on_update` (the direct cost), also as a share of an `off` update's CPU time. Ratios against "
        "`off`; 'round ratio' is the median over rounds of that round's median-caller-latency ratio (paired, "
        "so slow drifts in machine load cancel), and 'within 10 %' judges it.",
        "",
        f"Load average (1, 5, 15 min) at start {out['loadavg_start']}, at end {out['loadavg_end']}; "
        f"benchmark process niceness {out['niceness']}. On a machine shared with other work the wall-clock "
        "columns carry that work's noise; the CPU columns do not.",
        "",
        "| mode | updates | caller median ms | caller p95 ms | median ratio | round ratio | mean ratio | "
        "caller CPU mean ratio | process CPU ratio | iSAM2 median ms | sink CPU µs/update | sink CPU share | within 10 % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in modes:
        r = res[m]
        lines.append(f"| {m} | {r['updates']} | {r['caller_median_ms']:.2f} | {r['caller_p95_ms']:.2f} | "
                     f"{r['caller_median_ratio']:.3f} | {r['caller_median_ratio_round_median']:.3f} | "
                     f"{r['caller_mean_ratio']:.3f} | {r['caller_cpu_mean_ratio']:.3f} | "
                     f"{r['process_cpu_ratio']:.3f} | {r['latency_median_ms']:.2f} | "
                     f"{r['sink_on_update_cpu_us']:.0f} | {100 * r['sink_cost_share']:.1f} % | "
                     f"{'yes' if r['within_10_percent'] else 'NO'} |")
    (out_dir / "view.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
