"""Direct estimation: ours ("fg") vs the paper's SLSQP from zeros, side by side in one run.

Two parts (issue 3's done-means, issue 10's targets):

1. **Success rate** on seeded random noise-free *rigid* configurations of 5-50 robots with a
   limited sensing range (1 m, field sized for ~6 neighbours, 10 % of detections missed per
   direction, so some are one-way; rigidity judged by the independent full-Jacobian oracle
   :func:`swarm_fg.init.cases.reference_free_robots`). "Reached" = status ok and every robot
   within 1e-6 m and 1e-6 rad of the truth after the gauge (target: >= 99 % for fg). The paper's
   method is also scored at 1 cm (right basin, SLSQP's loose default tolerance) and on the
   10-30-robot subset, next to the rates in the original's ``MinimizationPerformance.csv``.
2. **Runtime** with all robots visible, noise free, N = 5, 10, 20, 50, 100, 200: median of
   ``--repeats`` runs of fg and of the paper's method, alternating (targets: >= 25x faster at
   20 robots, 200 robots in < 1 s), plus fg with a limited range.

Both methods run with BLAS on one thread (see swarm_fg/core/blas.py). The machine is shared:
CPU time is reported next to wall time.

Writes ``benchmarks/results/direct.json`` and ``direct.md``.

    python benchmarks/bench_direct.py [--cases 200] [--repeats 5] [--max-paper-n 200]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from swarm_fg.init import direct_estimate
from swarm_fg.init.cases import observe, random_poses, random_rigid_cases
from swarm_fg.init.se2 import compose, inverse

SIZES = (5, 10, 20, 50, 100, 200)
MINPERF = Path(__file__).resolve().parents[2] / "shared" / "data" / "swarm-thesis" / "MinimizationPerformance.csv"


def _max_errors(res, ids, truth) -> tuple[float, float]:
    if len(res.poses) != len(ids):
        return math.inf, math.inf
    ref = compose(inverse(truth[ids.index(res.gauge_robot)]), truth)
    est = np.array([res.poses[i] for i in ids])
    pos = float(np.max(np.hypot(est[:, 0] - ref[:, 0], est[:, 1] - ref[:, 1])))
    head = float(np.max(np.abs(np.remainder(est[:, 2] - ref[:, 2] + math.pi, 2 * math.pi) - math.pi)))
    return pos, head


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def success_rates(n_cases: int, seed: int) -> dict:
    cases = random_rigid_cases(n_cases, seed=seed, n_min=5, n_max=50)
    rows = []
    for k, case in enumerate(cases):
        ids = case.robot_ids
        fg, fg_wall, _ = _timed(lambda: direct_estimate(ids, case.observations))
        pp, pp_wall, _ = _timed(lambda: direct_estimate(ids, case.observations, method="paper"))
        fpos, fhead = _max_errors(fg, ids, case.true_poses)
        ppos, phead = _max_errors(pp, ids, case.true_poses)
        rows.append(
            {
                "n": len(ids),
                "observations": len(case.observations),
                "fg_status": fg.status,
                "fg_max_pos_err_m": fpos,
                "fg_max_head_err_rad": fhead,
                "fg_wall_s": fg_wall,
                "paper_status": pp.status,
                "paper_max_pos_err_m": ppos,
                "paper_max_head_err_rad": phead,
                "paper_wall_s": pp_wall,
            }
        )
        print(f"case {k + 1}/{len(cases)} n={len(ids)}: fg {fg.status} {fpos:.1e} m; paper {pp.status} {ppos:.1e} m {pp_wall:.2f} s", flush=True)

    return summarise(rows, seed)


def summarise(rows: list[dict], seed: int) -> dict:
    """Rates over the per-case rows. The paper's method is scored on its error alone (SLSQP
    often stops at its iteration limit, reporting failure, sometimes at the right answer)."""

    def rate(sel, method: str, tol_pos: float, tol_head: float | None = None, need_ok: bool = False):
        chosen = [r for r in rows if sel(r)]
        if not chosen:
            return None
        ok = [
            r
            for r in chosen
            if (not need_ok or r[f"{method}_status"] == "ok")
            and r[f"{method}_max_pos_err_m"] < tol_pos
            and (tol_head is None or r[f"{method}_max_head_err_rad"] < tol_head)
        ]
        return len(ok) / len(chosen)

    every = lambda r: True  # noqa: E731
    mid = lambda r: 10 <= r["n"] <= 30  # noqa: E731
    return {
        "cases": len(rows),
        "seed": seed,
        "fg_reached_rate": rate(every, "fg", 1e-6, 1e-6, need_ok=True),
        "fg_reached_rate_n10_30": rate(mid, "fg", 1e-6, 1e-6, need_ok=True),
        "paper_reached_rate": rate(every, "paper", 1e-6, 1e-6),
        "paper_within_1cm_rate": rate(every, "paper", 0.01),
        "paper_within_1cm_rate_n10_30": rate(mid, "paper", 0.01),
        "paper_reported_success_rate": sum(r["paper_status"] == "ok" for r in rows) / len(rows),
        "fg_median_wall_s": statistics.median(r["fg_wall_s"] for r in rows),
        "paper_median_wall_s": statistics.median(r["paper_wall_s"] for r in rows),
        "rows": rows,
    }


def original_record() -> dict | None:
    """Rates and median times in the original's MinimizationPerformance.csv (200 SLSQP runs, N = 10-30)."""
    if not MINPERF.exists():
        return None
    with MINPERF.open() as fh:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    t20 = [r["time"] for r in rows if r["num"] == 20]
    return {
        "runs": len(rows),
        "err_solve_below_1_rate": sum(r["err_solve"] < 1 for r in rows) / len(rows),
        "error_abs_below_1px_rate": sum(r["error_abs"] < 1 for r in rows) / len(rows),
        "median_time_s_n20": statistics.median(t20) if t20 else None,
    }


def runtimes(repeats: int, max_paper_n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    warm = random_poses(rng, 3, 1.0)  # one-time process costs (imports, BLAS thread control) out of the timings
    direct_estimate((1, 2, 3), observe(warm, (1, 2, 3)))
    direct_estimate((1, 2, 3), observe(warm, (1, 2, 3)), method="paper")
    out = []
    for n in SIZES:
        ids = tuple(range(1, n + 1))
        poses = random_poses(rng, n, 5.0)
        obs_all = observe(poses, ids)
        field = math.sqrt(n * math.pi / 6.0)
        poses_lim = random_poses(rng, n, field)
        obs_lim = observe(poses_lim, ids, 1.0)
        fg_w, fg_c, lim_w, pp_w, pp_c = [], [], [], [], []
        fg_ok = pp_ok = lim_status = None
        for _ in range(repeats):
            res, w, c = _timed(lambda: direct_estimate(ids, obs_all))
            fg_w.append(w)
            fg_c.append(c)
            fg_ok = res.status == "ok" and _max_errors(res, ids, poses)[0] < 1e-6
            res, w, _ = _timed(lambda: direct_estimate(ids, obs_lim))
            lim_w.append(w)
            lim_status = res.status
            if n <= max_paper_n and (n <= 50 or not pp_w):  # the big paper runs once only
                res, w, c = _timed(lambda: direct_estimate(ids, obs_all, method="paper"))
                pp_w.append(w)
                pp_c.append(c)
                pp_ok = res.status == "ok" and _max_errors(res, ids, poses)[0] < 0.01
        row = {
            "n": n,
            "observations_all_visible": len(obs_all),
            "fg_wall_s": statistics.median(fg_w),
            "fg_cpu_s": statistics.median(fg_c),
            "fg_reached": fg_ok,
            "fg_limited_range_wall_s": statistics.median(lim_w),
            "fg_limited_range_status": lim_status,
            "observations_limited_range": len(obs_lim),
            "paper_wall_s": statistics.median(pp_w) if pp_w else None,
            "paper_cpu_s": statistics.median(pp_c) if pp_c else None,
            "paper_within_1cm": pp_ok,
            "paper_runs": len(pp_w),
        }
        row["speedup_wall"] = row["paper_wall_s"] / row["fg_wall_s"] if pp_w else None
        row["speedup_cpu"] = row["paper_cpu_s"] / row["fg_cpu_s"] if pp_c and row["fg_cpu_s"] > 0 else None
        out.append(row)
        print(f"n={n}: fg {row['fg_wall_s']:.4f} s, paper {row['paper_wall_s']} s, speedup {row['speedup_wall']}", flush=True)
    return out


def _fmt(v, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def write_markdown(path: Path, result: dict) -> None:
    s = result["success"]
    o = result["original"]
    lines = [
        "# Direct estimation: fg vs the paper's SLSQP (one run, side by side)",
        "",
        f"Machine: {result['machine']}; BLAS on one thread for both methods.",
        "",
        f"## Success on {s['cases']} random noise-free rigid configurations (5-50 robots, 1 m range, seed {s['seed']})",
        "",
        "| method | reached truth (< 1e-6 m, 1e-6 rad) | within 1 cm | 10-30 robots | median time |",
        "|---|---|---|---|---|",
        f"| fg (status ok and exact) | {_fmt(s['fg_reached_rate'])} | - | {_fmt(s['fg_reached_rate_n10_30'])} | {_fmt(s['fg_median_wall_s'])} s |",
        f"| paper (SLSQP from 0; by error, whatever SLSQP reported; it reported success in "
        f"{_fmt(s.get('paper_reported_success_rate'))}) | {_fmt(s['paper_reached_rate'])} | {_fmt(s['paper_within_1cm_rate'])} | "
        f"{_fmt(s['paper_within_1cm_rate_n10_30'])} (1 cm) | {_fmt(s['paper_median_wall_s'])} s |",
    ]
    if o:
        lines += [
            f"| original record (MinimizationPerformance.csv, {o['runs']} runs, N 10-30, settings unknown) | - | "
            f"err_solve < 1: {_fmt(o['err_solve_below_1_rate'])}; error_abs < 1 px: {_fmt(o['error_abs_below_1px_rate'])} | - | "
            f"{_fmt(o['median_time_s_n20'])} s at N=20 |",
        ]
    lines += [
        "",
        "## Runtime, all robots visible, noise free (median wall time)",
        "",
        "| N | observations | fg (s) | paper (s) | speedup (wall) | speedup (CPU) | fg reached | paper within 1 cm | fg, 1 m range (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["runtime"]:
        lines.append(
            f"| {r['n']} | {r['observations_all_visible']} | {_fmt(r['fg_wall_s'])} | {_fmt(r['paper_wall_s'])} | "
            f"{_fmt(r['speedup_wall'], '.0f')}x | {_fmt(r['speedup_cpu'], '.0f')}x | {_fmt(r['fg_reached'])} | "
            f"{_fmt(r['paper_within_1cm'])} | {_fmt(r['fg_limited_range_wall_s'])} |"
        )
    t20 = next((r for r in result["runtime"] if r["n"] == 20), None)
    t200 = next((r for r in result["runtime"] if r["n"] == 200), None)
    lines += ["", "Targets (issue 10): 20 robots >= 25x faster than the paper's method; 200 robots < 1 s."]
    if t20 and t20["speedup_wall"]:
        lines.append(f"Measured: {t20['speedup_wall']:.0f}x at 20 robots; 200 robots in {t200['fg_wall_s']:.3f} s." if t200 else "")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=200, help="random rigid configurations for the success rates")
    ap.add_argument("--repeats", type=int, default=5, help="runs per size for the runtime table (median)")
    ap.add_argument("--max-paper-n", type=int, default=200, help="largest N the paper's method is timed at")
    ap.add_argument("--seed", type=int, default=2026, help="seed of the random cases")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"), help="output folder")
    ap.add_argument("--rescore", metavar="JSON", help="only recompute the rates and tables from an earlier direct.json")
    ap.add_argument("--keep-success", metavar="JSON", help="redo the runtime table only; take the success part from this direct.json")
    args = ap.parse_args()
    out = Path(args.out)
    if args.rescore:
        result = json.loads(Path(args.rescore).read_text())
        result["success"] = summarise(result["success"]["rows"], result["success"]["seed"])
        (out / "direct.json").write_text(json.dumps(result, indent=1))
        write_markdown(out / "direct.md", result)
        print((out / "direct.md").read_text())
        return
    runtime = runtimes(args.repeats, args.max_paper_n, args.seed)
    if args.keep_success:
        kept = json.loads(Path(args.keep_success).read_text())
        success = summarise(kept["success"]["rows"], kept["success"]["seed"])
    else:
        success = success_rates(args.cases, args.seed)
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "runtime": runtime,
        "success": success,
        "original": original_record(),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "direct.json").write_text(json.dumps(result, indent=1))
    write_markdown(out / "direct.md", result)
    print((out / "direct.md").read_text())


if __name__ == "__main__":
    main()
