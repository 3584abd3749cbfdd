"""Which robust kernel should be the default? The simulated outlier sweep and MRCLAM dataset 6 together.

Candidates (``EstimatorSettings.robust`` / ``huber_k``, widths in whitened units):

* ``huber`` 1.345 (the default until this benchmark; 95 % efficiency under Gaussian noise);
* ``cauchy`` 1.345 (the width of the earlier sweeps and of MRCLAM's Student-t-matched alternative)
  and ``cauchy`` 2.385 (95 % efficiency);
* ``gemanmcclure`` 1.345 and ``tukey`` 4.685 (redescending; Tukey's 95 % efficiency width).

GNC (graduated non-convexity) is a batch-only optimiser, not an M-estimator the live smoother can
use; its sweep is in ``bench_beyond.py`` (``results/beyond.md``, section 4: 10x the cost of an
M-estimator batch, no more accurate than Cauchy), so it is not repeated here.

Simulated: ``flock``, 5 robots, 120 s, seeds 1..N, the paper's sigmas (the estimator defaults,
``initializer="direct"`` as compare uses), outlier rates: the simulator's default (the hardware's
blind-spot standoff outliers) and 10 / 20 / 30 % blind-spot outliers. Live iSAM2 and batch, mean
aligned position error, its RMSE and the NEES (dimension 2; gauge frame, ``nees_mean``).

MRCLAM dataset 6 (needs ``../shared/data/mrclam/MRCLAM_Dataset6``; 900 s): the run's MRCLAM
defaults (``MRCLAM_ESTIMATOR_DEFAULTS``) with only the kernel changed, relative mode (aligned error)
and landmark mode (absolute error and absolute NEES), live and batch.

Writes ``benchmarks/results/kernel.json`` and ``kernel.md`` (``--name`` for another name).

    python benchmarks/bench_kernel.py [--seeds 1,2,3] [--rates default,0.1,0.2,0.3] [--duration 120]
        [--kernels huber:1.345,cauchy:1.345,...] [--no-mrclam] [--no-sim] [--mrclam-duration S]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from _machine import reference_loop_s

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "mrclam" / "MRCLAM_Dataset6"
DEFAULT_KERNELS = "huber:1.345,cauchy:1.345,cauchy:2.385,gemanmcclure:1.345,tukey:4.685"
METHODS = ("isam2", "batch")


def _kernels(text: str) -> list[tuple[str, float]]:
    out = []
    for item in text.split(","):
        name, _, k = item.strip().partition(":")
        out.append((name, float(k)))
    return out


def _label(kernel: str, k: float) -> str:
    return f"{kernel} {k:g}"


def _numbers(summary: dict, absolute: bool) -> dict:
    """Per method: mean and RMSE position error (m) and NEES of the compare summary."""
    out = {}
    for name, d in summary["methods"].items():
        if absolute:
            mean, rmse, nees = (d.get("mean_absolute_position_error_m"), d.get("rmse_absolute_position_error_m"),
                                d.get("absolute_nees_mean", d.get("nees_absolute_mean")))
        else:
            mean, rmse, nees = d.get("mean_position_error_m"), d.get("rmse_position_error_m"), d.get("nees_mean")
        out[name] = {"mean_m": mean, "rmse_m": rmse, "nees": nees, "status": d.get("status")}
    return out


def simulated(seeds: list[int], rates: list[float | None], duration: float, kernels, overrides: dict) -> list[dict]:
    """One row per (seed, rate, kernel): live and batch numbers (estimator defaults with ``overrides``)."""
    from swarm_fg.app.compare import compare_run
    from swarm_fg.core.run import RunLog
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.solvers import EstimatorSettings

    base = replace(EstimatorSettings().with_overrides(**overrides), initializer="direct")
    rows = []
    for seed in seeds:
        for rate in rates:
            sim = simulate(SimSettings("flock", 5, duration, seed=seed, outlier_rate=rate))
            run = RunLog.from_events(sim.config, sim.events)
            for kernel, k in kernels:
                t0 = time.process_time()
                s = compare_run(run, METHODS, estimator_settings=replace(base, robust=kernel, huber_k=k)).summary()
                row = {"seed": seed, "outlier_rate": rate, "kernel": _label(kernel, k),
                       "cpu_s": time.process_time() - t0, "methods": _numbers(s, absolute=False)}
                rows.append(row)
                print(f"sim seed {seed} rate {rate} {row['kernel']}: "
                      + ", ".join(f"{m} {v['mean_m']:.4f}" for m, v in row["methods"].items() if v["mean_m"] is not None),
                      flush=True)
    return rows


def mrclam(data: Path, kernels, duration: float | None) -> list[dict]:
    """One row per (mode, kernel) on dataset 6 with the MRCLAM defaults, only the kernel changed."""
    from swarm_fg.app.compare import compare_run
    from swarm_fg.io.mrclam import import_mrclam_run
    from swarm_fg.solvers import EstimatorSettings

    run, _ = import_mrclam_run(data, 0.0, duration) if duration else import_mrclam_run(data)
    base = replace(EstimatorSettings().with_overrides(**run.config.params["estimator_defaults"]), initializer="direct")
    rows = []
    for mode in ("relative", "landmark"):
        for kernel, k in kernels:
            t0 = time.process_time()
            s = compare_run(run, METHODS, landmarks=(mode == "landmark"),
                            estimator_settings=replace(base, robust=kernel, huber_k=k)).summary()
            row = {"mode": mode, "kernel": _label(kernel, k), "cpu_s": time.process_time() - t0,
                   "methods": _numbers(s, absolute=(mode == "landmark"))}
            if mode == "relative":
                for name, d in s["methods"].items():
                    row["methods"][name]["nees_alignment_corrected"] = d.get("nees_alignment_corrected")
            rows.append(row)
            print(f"mrclam {mode} {row['kernel']}: "
                  + ", ".join(f"{m} {v['mean_m']:.4f}" for m, v in row["methods"].items() if v["mean_m"] is not None),
                  flush=True)
    return rows


def _agg(rows: list[dict], kernel: str, method: str, key: str, **match) -> float | None:
    v = [r["methods"][method][key] for r in rows if r["kernel"] == kernel and all(r[a] == b for a, b in match.items())]
    v = [x for x in v if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def _f(x, n=4) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{n}f}"


def _rate_label(rate) -> str:
    return "default (blind spot)" if rate is None else f"{rate:.0%}"


def report(out: dict) -> str:
    kernels = out["kernels"]
    lines = ["# Robust kernel: the simulated outlier sweep and MRCLAM dataset 6", "",
             f"Machine reference loop {out['machine_ref_s']:.2f} s; wall time {out['wall_s']:.0f} s. "
             "Kernel widths in whitened units (sigmas). `python benchmarks/bench_kernel.py "
             + out["argv"] + "`.", ""]
    sim = out.get("sim") or []
    if sim:
        lines += [f"## Simulated flock, 5 robots, {out['duration_s']:g} s, seeds {out['seeds']}: mean over seeds", "",
                  "Estimator settings: the defaults" + (f" with {json.dumps(out['override'])}" if out.get("override") else
                                                        " (the paper's sigmas, 0.15 m / 0.15 rad, as the start; "
                                                        "batch and live learn them from the run's residuals)") + ".", "",
                  "Mean aligned position error (m) live iSAM2 / batch; NEES (dimension 2, gauge frame) live / batch.", "",
                  "| outlier rate | " + " | ".join(kernels) + " |", "|---|" + "---|" * len(kernels)]
        for rate in out["rates"]:
            cells = []
            for kn in kernels:
                cells.append(f"{_f(_agg(sim, kn, 'isam2', 'mean_m', outlier_rate=rate))} / "
                             f"{_f(_agg(sim, kn, 'batch', 'mean_m', outlier_rate=rate))}")
            lines.append(f"| {_rate_label(rate)} | " + " | ".join(cells) + " |")
        lines += ["", "RMSE (m) live / batch:", "", "| outlier rate | " + " | ".join(kernels) + " |",
                  "|---|" + "---|" * len(kernels)]
        for rate in out["rates"]:
            cells = [f"{_f(_agg(sim, kn, 'isam2', 'rmse_m', outlier_rate=rate))} / "
                     f"{_f(_agg(sim, kn, 'batch', 'rmse_m', outlier_rate=rate))}" for kn in kernels]
            lines.append(f"| {_rate_label(rate)} | " + " | ".join(cells) + " |")
        lines += ["", "NEES live / batch:", "", "| outlier rate | " + " | ".join(kernels) + " |",
                  "|---|" + "---|" * len(kernels)]
        for rate in out["rates"]:
            cells = [f"{_f(_agg(sim, kn, 'isam2', 'nees', outlier_rate=rate), 2)} / "
                     f"{_f(_agg(sim, kn, 'batch', 'nees', outlier_rate=rate), 2)}" for kn in kernels]
            lines.append(f"| {_rate_label(rate)} | " + " | ".join(cells) + " |")
        lines += ["", "Ratio to Huber of the mean error over all rates and seeds (live / batch): "
                  + ", ".join(f"{kn} {_f(out['sim_ratio_to_huber'][kn]['isam2'], 2)} / "
                              f"{_f(out['sim_ratio_to_huber'][kn]['batch'], 2)}" for kn in kernels) + ".", "",
                  "Failed runs (a method that raised, of " + str(len(out["seeds"]) * len(out["rates"])) + " per kernel; "
                  "left out of the means) live / batch: "
                  + ", ".join(f"{kn} {out['sim_failures'][kn]['isam2']} / {out['sim_failures'][kn]['batch']}" for kn in kernels)
                  + ".", ""]
    mr = out.get("mrclam") or []
    if mr:
        lines += [f"## MRCLAM dataset 6 ({out['mrclam_duration']})", "",
                  "The MRCLAM defaults with only the kernel changed. Relative mode: aligned error, NEES gauge frame "
                  "(alignment-corrected in brackets); landmark mode: absolute error and absolute NEES.", "",
                  "| mode | kernel | live mean (m) | live RMSE (m) | batch mean (m) | batch RMSE (m) | live NEES | batch NEES | CPU (s) |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in mr:
            li, ba = r["methods"]["isam2"], r["methods"]["batch"]
            nl, nb = _f(li["nees"], 1), _f(ba["nees"], 1)
            if r["mode"] == "relative":
                nl += f" ({_f(li.get('nees_alignment_corrected'), 2)})"
                nb += f" ({_f(ba.get('nees_alignment_corrected'), 2)})"
            lines.append(f"| {r['mode']} | {r['kernel']} | {_f(li['mean_m'])} | {_f(li['rmse_m'])} | {_f(ba['mean_m'])} | "
                         f"{_f(ba['rmse_m'])} | {nl} | {nb} | {r['cpu_s']:.0f} |")
        lines += ["", "Ratio to Huber, mean over the four MRCLAM cases (relative/landmark x live/batch): "
                  + ", ".join(f"{kn} {_f(out['mrclam_ratio_to_huber'][kn], 3)}" for kn in kernels) + ".", ""]
    return "\n".join(lines) + "\n"


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b is not None else None


def _mean(v: list) -> float | None:
    v = [x for x in v if x is not None]
    return float(np.mean(v)) if v else None


def _ratios(out: dict) -> None:
    """Mean ratio of each kernel's mean error to the reference kernel's (the first), over the
    cases where both ran, and the number of failed runs (a method that raised) per kernel."""
    kernels, ref = out["kernels"], out["kernels"][0]
    sim = out.get("sim") or []
    if sim:
        out["sim_ratio_to_huber"], out["sim_failures"] = {}, {}
        for kn in kernels:
            out["sim_ratio_to_huber"][kn] = {
                m: _mean([_ratio(_agg(sim, kn, m, "mean_m", outlier_rate=rate, seed=seed),
                                 _agg(sim, ref, m, "mean_m", outlier_rate=rate, seed=seed))
                          for rate in out["rates"] for seed in out["seeds"]])
                for m in METHODS}
            out["sim_failures"][kn] = {m: sum(1 for r in sim if r["kernel"] == kn and r["methods"][m]["mean_m"] is None)
                                       for m in METHODS}
    mr = out.get("mrclam") or []
    if mr:
        out["mrclam_ratio_to_huber"] = {
            kn: _mean([_ratio(_agg(mr, kn, m, "mean_m", mode=mode), _agg(mr, ref, m, "mean_m", mode=mode))
                       for mode in ("relative", "landmark") for m in METHODS])
            for kn in kernels}


def main() -> None:
    import sys

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3", help="simulated seeds, comma-separated")
    ap.add_argument("--rates", default="default,0.1,0.2,0.3",
                    help="outlier rates; 'default' = the simulator's own blind-spot outliers")
    ap.add_argument("--duration", type=float, default=120.0, help="simulated run length, s")
    ap.add_argument("--kernels", default=DEFAULT_KERNELS, help="kernel:width,... (first = the reference)")
    ap.add_argument("--data", default=str(DEFAULT_DATA), help="MRCLAM run folder")
    ap.add_argument("--mrclam-duration", type=float, default=None, help="import only the first S seconds")
    ap.add_argument("--no-mrclam", action="store_true")
    ap.add_argument("--no-sim", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--override", default="{}",
                    help="JSON of EstimatorSettings fields for the simulated runs, e.g. the demo's noise calibration")
    ap.add_argument("--name", default="kernel", help="results file name (NAME.json, NAME.md)")
    args = ap.parse_args()

    t_wall = time.perf_counter()
    kernels = _kernels(args.kernels)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    rates = [None if r.strip() == "default" else float(r) for r in args.rates.split(",") if r.strip()]
    out: dict = {"argv": " ".join(sys.argv[1:]), "machine_ref_s": reference_loop_s(), "seeds": seeds, "rates": rates,
                 "duration_s": args.duration, "kernels": [_label(*k) for k in kernels], "override": json.loads(args.override),
                 "mrclam_duration": f"first {args.mrclam_duration:g} s" if args.mrclam_duration else "whole run, 900 s"}
    if not args.no_sim:
        out["sim"] = simulated(seeds, rates, args.duration, kernels, json.loads(args.override))
    if not args.no_mrclam:
        out["mrclam"] = mrclam(Path(args.data), kernels, args.mrclam_duration)
    out["wall_s"] = time.perf_counter() - t_wall
    _ratios(out)
    res = Path(args.out)
    res.mkdir(parents=True, exist_ok=True)
    (res / f"{args.name}.json").write_text(json.dumps(out, indent=2) + "\n")
    md = report(out)
    (res / f"{args.name}.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
