"""Sensor sigmas learned from a run's own residuals (issue 26 item 2): batch and live, learned vs the paper's.

Per seed and duration (simulated flock, 5 robots): batch LM and the live iSAM2 tracker with the
paper's sigmas throughout (0.15 m, 0.15 rad; ``learn_sigmas=False``, ``learn_sigmas_every_s=0``)
and with the defaults (batch re-solves with the sigmas fitted to its first solution's residuals;
live re-fits them every 30 s); mean and RMS aligned position error and gauge-frame NEES. Beside
them, the model fitted to the residuals at the *true* trajectory (what the data holds) and the
simulator's own noise (relative range sigma 0.113, bearing 0.0202 rad): the learned sigmas are
judged against both. No ground truth reaches an estimator.

Writes ``benchmarks/results/learn_sigmas.json`` and ``learn_sigmas.md``.

    python benchmarks/bench_learn_sigmas.py [--seeds 1,...,8] [--durations 60,120] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _truth_estimate(run):
    from swarm_fg.core.estimate import RobotTrajectory, SwarmEstimate

    trajs = {}
    for rid in run.config.robot_ids:
        gt = [g for g in run.ground_truth if g.robot == rid]
        t = np.array([g.t for g in gt])
        keep = np.concatenate(([True], np.diff(np.floor(t)) > 0))
        trajs[rid] = RobotTrajectory(rid, t[keep], np.array([(g.x_m, g.y_m, g.theta_rad) for g in gt])[keep])
    return SwarmEstimate("truth", trajs)


def _model(d: dict) -> str:
    return f"{d['sigma_range_m']:.3f} + {d['sigma_range_per_m']:.3f} r, {d['sigma_bearing_rad']:.4f}"


def one(seed: int, duration: float) -> dict:
    from swarm_fg.core.run import RunLog
    from swarm_fg.metrics import evaluate
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live
    from swarm_fg.solvers.sigma_learning import detection_residuals, fit_sigmas

    sim = simulate(SimSettings("flock", 5, duration, seed=seed))
    run = RunLog.from_events(sim.config, sim.events)
    learned = EstimatorSettings(initializer="direct")
    paper = learned.with_overrides(learn_sigmas=False, learn_sigmas_every_s=0.0)
    row: dict = {"seed": seed, "duration_s": duration,
                 "truth_fit": fit_sigmas(detection_residuals(run, _truth_estimate(run))).summary()}
    for name, st in (("paper", paper), ("learned", learned)):
        for solver, fn in (("batch", estimate_batch), ("live", estimate_live)):
            c0 = time.process_time()
            est = fn(run, st)
            cpu = time.process_time() - c0
            m = evaluate(est, run.ground_truth)
            fits = est.info.get("learned_sigmas") or []
            row[f"{solver}_{name}"] = {"mean_m": m.mean_position_error_m, "rmse_m": m.rmse_position_error_m,
                                       "nees": m.nees_mean, "cpu_s": cpu, "fit": fits[-1] if fits else None,
                                       "fits": len(fits)}
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1,2,3,4,5,6,7,8")
    ap.add_argument("--durations", default="60,120")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()
    t_wall = time.perf_counter()
    rows = []
    for dur in [float(x) for x in args.durations.split(",") if x]:
        for seed in [int(x) for x in args.seeds.split(",") if x]:
            r = one(seed, dur)
            rows.append(r)
            print(f"{dur:.0f} s seed {seed}: batch {r['batch_paper']['mean_m']:.4f} -> {r['batch_learned']['mean_m']:.4f}, "
                  f"live {r['live_paper']['mean_m']:.4f} -> {r['live_learned']['mean_m']:.4f}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    (out / "learn_sigmas.json").write_text(json.dumps({"rows": rows, "measured": stamp,
                                                        "wall_s": time.perf_counter() - t_wall}, indent=1))
    lines = [
        "# Sensor sigmas learned from the run's own residuals (5 robots, simulated flock)",
        "",
        ("Mean aligned position error (m) and gauge-frame NEES (dim 2) with the paper's sigmas throughout and "
        "with the defaults (batch: re-solved with the sigmas fitted to its first solution's residuals; live: "
        "re-fitted every 30 s). Models: range sigma a + b r (m), bearing sigma (rad); `truth fit` is the same "
        "fit at the true trajectory; the simulator's noise is 0.113 r (log-normal) and 0.0202 rad."),
        "",
        "| s | seed | batch paper | batch learned | ratio | live paper | live learned | ratio | NEES batch paper / learned | NEES live paper / learned | batch model | live model (last) | truth fit |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|---|---|",
    ]
    for r in rows:
        bp, bl, lp, ll = (r[k] for k in ("batch_paper", "batch_learned", "live_paper", "live_learned"))
        lines.append(
            f"| {r['duration_s']:.0f} | {r['seed']} | {bp['mean_m']:.4f} | {bl['mean_m']:.4f} | {bl['mean_m'] / bp['mean_m']:.2f} | "
            f"{lp['mean_m']:.4f} | {ll['mean_m']:.4f} | {ll['mean_m'] / lp['mean_m']:.2f} | {bp['nees']:.2f} / {bl['nees']:.2f} | "
            f"{lp['nees']:.2f} / {ll['nees']:.2f} | {_model(bl['fit']) if bl['fit'] else '-'} | "
            f"{_model(ll['fit']) if ll['fit'] else '-'} | {_model(r['truth_fit'])} |")
    for dur in sorted({r["duration_s"] for r in rows}):
        sel = [r for r in rows if r["duration_s"] == dur]
        for solver in ("batch", "live"):
            ratios = [r[f"{solver}_learned"]["mean_m"] / r[f"{solver}_paper"]["mean_m"] for r in sel]
            better = sum(x < 1 for x in ratios)
            lines.append("")
            lines.append(f"{dur:.0f} s, {solver}: learned / paper {min(ratios):.2f}-{max(ratios):.2f} "
                         f"(mean {np.mean(ratios):.2f}), better on {better} of {len(sel)} seeds.")
    lines += ["", (f"Wall time {time.perf_counter() - t_wall:.0f} s; measured {stamp}. "
              "`python benchmarks/bench_learn_sigmas.py`.")]
    (out / "learn_sigmas.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
