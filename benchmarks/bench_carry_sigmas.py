"""Sensor sigmas carried from one run to the next (issue 26 item 2): what a later run gains by
starting from the sigmas an earlier run learned (``batch --write-calibration``, then
``--settings``) instead of the paper's 0.15 m / 0.15 rad.

A calibration run (flock, 5 robots, 120 s, seed ``--from-seed``) is solved by batch, which learns
its sigmas; the scored runs (seeds ``--seeds``, never the calibration run) are tracked live and
solved by batch twice: from the defaults (the paper's sigmas, learned on from there) and from the
carried sigmas (learned on from there too). RMSE of the aligned position error and gauge-frame
NEES (dimension 2). No ground truth reaches an estimator.

Writes ``benchmarks/results/carry_sigmas.json`` and ``carry_sigmas.md``.

    python benchmarks/bench_carry_sigmas.py [--seeds 1,2,3,4,5] [--from-seed 100] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--from-seed", type=int, default=100, help="the calibration run's seed")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()

    from swarm_fg.core.run import RunLog
    from swarm_fg.metrics import evaluate
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live

    t_wall = time.perf_counter()
    defaults = EstimatorSettings(initializer="direct")
    cal_sim = simulate(SimSettings("flock", 5, 120.0, seed=args.from_seed))
    fit = estimate_batch(RunLog.from_events(cal_sim.config, cal_sim.events), defaults).info["learned_sigmas"][-1]
    carried = defaults.with_overrides(**{k: fit[k] for k in ("sigma_range_m", "sigma_range_per_m", "sigma_bearing_rad")})
    rows = []
    for seed in [int(s) for s in args.seeds.split(",") if s]:
        sim = simulate(SimSettings("flock", 5, 120.0, seed=seed))
        run = RunLog.from_events(sim.config, sim.events)
        row: dict = {"seed": seed}
        for name, st in (("defaults", defaults), ("carried", carried)):
            for solver, fn in (("live", estimate_live), ("batch", estimate_batch)):
                m = evaluate(fn(run, st), run.ground_truth)
                row[f"{solver}_{name}"] = {"rmse_m": m.rmse_position_error_m, "nees": m.nees_mean}
        rows.append(row)
        print(seed, json.dumps(row), flush=True)
    result = {"from_seed": args.from_seed, "carried_fit": fit, "rows": rows, "wall_s": time.perf_counter() - t_wall,
              "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "carry_sigmas.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = ["# Sensor sigmas carried from an earlier run (bench_carry_sigmas.py)", "",
             f"Calibration run: flock, 5 robots, 120 s, seed {args.from_seed}; batch learned "
             f"{fit['sigma_range_m']:.4f} m + {fit['sigma_range_per_m']:.4f} x range, bearing "
             f"{fit['sigma_bearing_rad']:.4f} rad. Scored runs: flock, 5 robots, 120 s. RMSE of the aligned position "
             "error (m) / gauge-frame NEES (dimension 2); both settings learn on during the run.", "",
             "| seed | live, defaults | live, carried | live carried / defaults | batch, defaults | batch, carried | batch carried / defaults |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        cells = [str(r["seed"])]
        for solver in ("live", "batch"):
            d, c = r[f"{solver}_defaults"], r[f"{solver}_carried"]
            cells += [f"{d['rmse_m']:.4f} / {d['nees']:.2f}", f"{c['rmse_m']:.4f} / {c['nees']:.2f}",
                      f"{c['rmse_m'] / d['rmse_m']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"Wall time {result['wall_s']:.0f} s; measured {result['measured_utc']}. "
              "`python benchmarks/bench_carry_sigmas.py`.", ""]
    (out / "carry_sigmas.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
