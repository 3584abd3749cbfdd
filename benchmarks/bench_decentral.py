"""Decentralized GBP and the covariance-intersection baseline (each robot on its own data plus
radio messages) vs the centralized live iSAM2.

For each swarm size and seed one ``flock`` run is simulated (the simulator's 1 m sensing
range). Then, on that same run:

* ``gbp``: ``swarm_fg.decentral.runner.run_decentral`` — every robot its own
  :class:`~swarm_fg.decentral.robot.RobotEstimator`, messages only over the simulated RFM69 link
  (``swarm_fg.sim.radio``, default 2 m range, collisions, and the extra packet loss of the case);
* ``ci``: the same runner with :class:`~swarm_fg.decentral.ci.CIRobot` (own EKF, covariance
  intersection of detections and of neighbours' CI_ESTIMATE messages), same radio and seed;
* ``isam2``: ``swarm_fg.solvers.estimate_live`` (the centralized live smoother on every robot's
  data, causal).

Every second each robot's view (itself at its latest keyframe and the robots it has heard a
belief from, at the keyframes heard) is aligned to the truth by the best-fit SE(2) and scored
(RMS position error over the view's robots); the iSAM2 view is the live iSAM2 poses of the same
robots at the same instants, aligned and scored the same way. Views before ``--warmup`` s are
left out. NEES is the 2-D position NEES / 2 (1 = consistent) of each method's views' entries.
Bandwidth: each robot's on-air bit rate (framing included) against the radio's 300 kbit/s / N.

Agreement between neighbours: for every pair of robots within radio range at a view instant,
the RMS difference of their views of the robots both know, after aligning one onto the other.

Writes benchmarks/results/NAME.json and NAME.md (``--name``, default decentral).

    python benchmarks/bench_decentral.py [--sizes 5 20] [--duration 120] [--seeds 1 2 3] [--losses 0 0.2]
        [--methods gbp ci] [--name decentral]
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


def _isam2_view(est, entries):
    from swarm_fg.metrics.scoring import interpolate_trajectory

    out = {}
    for j, (t, _, _) in entries.items():
        tr = est.trajectories.get(j)
        got = None if tr is None else interpolate_trajectory(tr, t)
        if got is not None:
            out[j] = (t, got[0], got[1])
    return out


def _same_model_settings(overrides: dict | None):
    """The centralized live smoother with the gbp robots' own fixed sensor sigmas (not learned):
    the reference that differs from them in the estimator only."""
    from swarm_fg.decentral.robot import DecentralSettings
    from swarm_fg.solvers import EstimatorSettings

    d = DecentralSettings(**(overrides or {}))
    return EstimatorSettings(use_landmarks=False).with_overrides(
        sigma_range_m=max(d.sigma_range_m, 1e-3), sigma_range_per_m=d.sigma_range_rel,
        sigma_bearing_rad=d.sigma_bearing_rad, learn_sigmas_every_s=0.0)


def _method(sim, est_isam2, method: str, loss: float, seed: int, warmup: float, overrides: dict | None = None,
            est_same=None):
    from collections import defaultdict

    from swarm_fg.core.events import GroundTruth
    from swarm_fg.decentral.robot import DecentralSettings
    from swarm_fg.decentral.runner import run_decentral
    from swarm_fg.decentral.scoring import neighbour_agreement, score_view, truth_lookup
    from swarm_fg.sim.radio import RadioSettings

    c0 = time.process_time()
    settings = DecentralSettings(**(overrides or {}))
    run = run_decentral(sim, settings=settings, radio=RadioSettings(loss_rate=loss), seed=seed, method=method)
    cpu = time.process_time() - c0
    at = truth_lookup([e for e in sim.events if isinstance(e, GroundTruth)])
    g_err, i_err, s_err, gs_err, nees, sizes = [], [], [], [], [], []
    by_t = defaultdict(list)
    for v in run.views:
        if v.t < warmup:
            continue
        by_t[v.t].append((v.observer, v.entries))
        g = score_view(v.entries, at)
        i = score_view(_isam2_view(est_isam2, v.entries), at)
        if g is None or i is None or len(i.errors_m) != len(g.errors_m):
            continue
        g_err.append(float(np.sqrt(np.mean(g.errors_m**2))))
        i_err.append(float(np.sqrt(np.mean(i.errors_m**2))))
        if est_same is not None:  # scored on the views it covers too, beside the default reference
            i2 = score_view(_isam2_view(est_same, v.entries), at)
            if i2 is not None and len(i2.errors_m) == len(g.errors_m):
                s_err.append(float(np.sqrt(np.mean(i2.errors_m**2))))
                gs_err.append(g_err[-1])
        nees += [float(x) for x in g.nees if np.isfinite(x)]
        sizes.append(len(g.errors_m))
    agree = []
    for t, views in by_t.items():
        pos = {j: p for j in (o for o, _ in views) if (p := at(j, t)) is not None}
        agree += neighbour_agreement(views, pos, run.info["range_m"])
    n = len(sim.config.robots)
    bits = list(run.bits_per_s.values())
    return {
        "views": len(g_err),
        "view_robots_mean": float(np.mean(sizes)) if sizes else float("nan"),
        "view_rms_m": float(np.mean(g_err)) if g_err else float("nan"),
        "isam2_view_rms_m": float(np.mean(i_err)) if i_err else float("nan"),
        "ratio": float(np.mean(g_err) / np.mean(i_err)) if g_err else float("nan"),
        "isam2_same_model_view_rms_m": float(np.mean(s_err)) if s_err else float("nan"),
        "ratio_same_model": float(np.mean(gs_err) / np.mean(s_err)) if s_err else float("nan"),
        "views_same_model": len(s_err),
        "nees_median": float(np.median(nees)) if nees else float("nan"),
        "nees_mean": float(np.mean(nees)) if nees else float("nan"),
        "agreement_rms_m": float(np.sqrt(np.mean(np.square(agree)))) if agree else float("nan"),
        "agreement_pairs": len(agree),
        "bits_per_s_max": float(max(bits)) if bits else 0.0,
        "bits_per_s_mean": float(np.mean(bits)) if bits else 0.0,
        "budget_bps": run.info["capacity_bps"] / n,
        "radio": run.radio_stats,
        "cpu_s": cpu,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 20])
    ap.add_argument("--duration", type=float, default=120.0, help="simulated seconds per run")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--losses", type=float, nargs="+", default=[0.0, 0.2], help="extra packet loss rates")
    ap.add_argument("--methods", nargs="+", default=["gbp", "ci"], choices=["gbp", "ci"])
    ap.add_argument("--name", default="decentral", help="results file stem under --out")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a DecentralSettings field for the gbp robots, e.g. damping=0.5 (repeatable)",
    )
    ap.add_argument("--warmup", type=float, default=20.0, help="views before this time (s) are not scored")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    overrides = {}
    for kv in args.set:
        name, _, value = kv.partition("=")
        if not value:
            ap.error(f"--set wants NAME=VALUE, got {kv!r}")
        overrides[name] = json.loads(value)  # numbers, true/false, [a, b] for tuples
        if isinstance(overrides[name], list):
            overrides[name] = tuple(overrides[name])

    from swarm_fg.core.run import RunLog
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_live

    ref_before = reference_loop_s()
    rows = []
    for n in args.sizes:
        for seed in args.seeds:
            sim = simulate(SimSettings("flock", n, args.duration, seed=seed))
            c0 = time.process_time()
            run_log = RunLog.from_events(sim.config, sim.events)
            est = estimate_live(run_log, EstimatorSettings(use_landmarks=False))
            isam2_cpu = time.process_time() - c0
            est_same = estimate_live(run_log, _same_model_settings(overrides))
            for loss in args.losses:
                for method in args.methods:
                    r = _method(sim, est, method, loss, seed, args.warmup, overrides, est_same)
                    r.update(method=method, robots=n, seed=seed, loss=loss, duration_s=args.duration)
                    r["isam2_cpu_s"] = isam2_cpu
                    rows.append(r)
                    print(
                        f"n={n} seed={seed} loss={loss:.0%} {method}: {r['view_rms_m']:.4f} m, isam2 "
                        f"{r['isam2_view_rms_m']:.4f} m, ratio {r['ratio']:.2f} (same sensor model "
                        f"{r['ratio_same_model']:.2f}), NEES median {r['nees_median']:.2f}, "
                        f"agreement {r['agreement_rms_m']:.4f} m, max {r['bits_per_s_max']:.0f} bit/s "
                        f"(budget {r['budget_bps']:.0f}), cpu {r['cpu_s']:.0f} s",
                        flush=True,
                    )
    ref_after = reference_loop_s()
    meta = {
        "command": "python benchmarks/bench_decentral.py "
        + " ".join(
            [
                "--sizes",
                *map(str, args.sizes),
                "--duration",
                f"{args.duration:g}",
                "--seeds",
                *map(str, args.seeds),
                "--losses",
                *(f"{x:g}" for x in args.losses),
                "--methods",
                *args.methods,
                "--warmup",
                f"{args.warmup:g}",
                "--name",
                args.name,
                *(x for kv in args.set for x in ("--set", kv)),
            ]
        ),
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "reference_loop_s": [round(ref_before, 3), round(ref_after, 3)],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    lines = [
        "# Decentralized GBP and covariance intersection vs centralized live iSAM2 (bench_decentral.py)",
        "",
        f"`{meta['command']}` — {meta['date_utc']}, reference loop {meta['reference_loop_s']} s.",
        "",
        (
            "Each robot's view of its neighbourhood, aligned to truth (RMS over the view's robots, mean over "
            f"views after {args.warmup:g} s); iSAM2 = the centralized live estimate of the same robots at the same "
            "instants as that method's views, with its defaults (sensor sigmas learned online); iSAM2 same "
            "model = the same smoother with the gbp robots' own fixed sensor sigmas. NEES = 2-D position "
            "NEES / 2 of the views (1 = consistent). "
            "Agreement = RMS over pairs of robots within radio range (true positions) and view instants of the "
            "difference between their views of the robots both know (>= 3), after the best-fit SE(2) of one view "
            "onto the other (the centralized estimate is one view: 0 by construction). Bit rates on air, framing "
            "included; budget = 300 kbit/s / N."
        ),
        "",
        "| robots | seed | loss | method | views | robots/view | view RMS (m) | iSAM2 (m) | / iSAM2 | iSAM2 same model (m) | / same model | NEES median | NEES mean | agreement (m) | pairs | max bit/s | mean bit/s | budget bit/s | collisions | CPU (s) | iSAM2 CPU (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['robots']} | {r['seed']} | {r['loss']:.0%} | {r['method']} | {r['views']} | "
            f"{r['view_robots_mean']:.1f} | {r['view_rms_m']:.4f} | {r['isam2_view_rms_m']:.4f} | {r['ratio']:.2f} | "
            f"{r['isam2_same_model_view_rms_m']:.4f} | {r['ratio_same_model']:.2f} | {r['nees_median']:.2f} | {r['nees_mean']:.2f} | {r['agreement_rms_m']:.4f} | {r['agreement_pairs']} | "
            f"{r['bits_per_s_max']:.0f} | {r['bits_per_s_mean']:.0f} | {r['budget_bps']:.0f} | "
            f"{r['radio'].get('collision', 0)} | {r['cpu_s']:.0f} | {r['isam2_cpu_s']:.0f} |"
        )
    (args.out / f"{args.name}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
