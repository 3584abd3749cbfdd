"""MRCLAM dataset 6 with every robot on its own data plus radio messages (issue 27), beside the
centralized live iSAM2 estimate of the same run.

``gbp``: ``swarm-fg compare --methods isam2,gbp`` on the whole imported run (900 s), each robot a
GBP node (``swarm_fg.decentral``) with the run's MRCLAM sensor and odometry model
(``DecentralSettings.from_estimator_defaults``), over the simulated RFM69 radio (its reach the
run's longest detection range plus the fade zone, ``from_log.radio_for``; who hears whom comes
from Vicon, the simulator's physics, never an estimator input). Scored as compare scores: each
robot's own pose at the 1 s view instants.

* landmark mode (the issue's target: within 1.3x the centralized live estimate): each robot's
  landmark detections are factors on its own poses, the surveyed landmarks fix the frame;
  absolute error, our protocol (whole run, mean over robots and 1 s steps) and CoLo's (600 s
  window, 1 s bins, ``swarm_fg.metrics.colo``);
* relative mode (no target; for the record): robot-to-robot detections only, the lowest id
  anchors the frame, aligned error.

Writes ``benchmarks/results/decentral_mrclam.json`` and ``.md``.

    python benchmarks/bench_decentral_mrclam.py [--data DIR] [--duration S]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import time
from pathlib import Path

from _machine import reference_loop_s

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "mrclam" / "MRCLAM_Dataset6"
TARGET_RATIO = 1.3  #: issue 27: landmark mode within 1.3x the centralized live estimate


def _row(mode: str, name: str, d: dict) -> dict:
    info = d.get("info") or {}
    colo = d.get("colo") or {}
    return {
        "mode": mode,
        "method": name,
        "status": d["status"],
        "message": d["message"],
        "mean_m": d.get("mean_absolute_position_error_m") if mode == "landmark" else d.get("mean_position_error_m"),
        "rmse_m": d.get("rmse_absolute_position_error_m") if mode == "landmark" else d.get("rmse_position_error_m"),
        "nees": d.get("nees_absolute_mean") if mode == "landmark" else d.get("nees_alignment_corrected"),
        "colo_mean_m": colo.get("mean_absolute_position_error_m"),
        "view_rms_m": info.get("view_rms_m"),
        "bits_per_s_max": info.get("bits_per_s_max"),
        "budget_bps": info.get("budget_bps"),
        "radio": info.get("radio"),
        "runtime_s": d.get("runtime_s"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DEFAULT_DATA), help="MRCLAM run folder")
    ap.add_argument("--duration", type=float, default=None, help="import only the first S seconds")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()

    from swarm_fg.app.compare import compare_run
    from swarm_fg.decentral.from_log import radio_for
    from swarm_fg.io.mrclam import import_mrclam_run

    t_wall = time.perf_counter()
    run, _ = import_mrclam_run(args.data, None, args.duration)
    rows = []
    for mode in ("landmark", "relative"):
        lm = mode == "landmark"
        s = compare_run(run, ("isam2", "gbp"), landmarks=lm, protocol="colo" if lm else "ours").summary()
        for name, d in s["methods"].items():
            rows.append(_row(mode, name, d))
            print(mode, name, rows[-1]["mean_m"], rows[-1]["rmse_m"], flush=True)
    by = {(r["mode"], r["method"]): r for r in rows}
    ratios = {}
    for mode in ("landmark", "relative"):
        g, i = by[(mode, "gbp")], by[(mode, "isam2")]
        for k in ("mean_m", "rmse_m", "colo_mean_m"):
            if g[k] is not None and i[k]:
                ratios[f"{mode}_{k}"] = g[k] / i[k]
    radio = radio_for(run)
    out = {
        "data": args.data,
        "duration_s": run.config.duration_s,
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine_ref_s": reference_loop_s(),
        "radio_range_m": radio.range_m,
        "target": f"landmark mode, gbp <= {TARGET_RATIO} x centralized live (isam2)",
        "target_met": bool(ratios.get("landmark_mean_m", math.inf) <= TARGET_RATIO),
        "ratios_gbp_over_isam2": ratios,
        "rows": rows,
        "wall_s": time.perf_counter() - t_wall,
    }
    res = Path(args.out)
    res.mkdir(parents=True, exist_ok=True)
    (res / "decentral_mrclam.json").write_text(json.dumps(out, indent=2) + "\n")

    def f(v, n=4):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{n}f}"

    md = [
        "# MRCLAM dataset 6: each robot on its own data plus radio messages (GBP) vs the centralized live iSAM2",
        "",
        (
            f"Whole run ({f(run.config.duration_s, 0)} s), `swarm-fg compare --methods isam2,gbp` (landmark mode with "
            "`--landmarks --protocol colo`), MRCLAM defaults for both. The simulated radio reaches "
            f"{radio.range_m:.1f} m (longest detection + fade zone). Landmark mode: absolute error; relative mode: aligned "
            f"error. NEES: absolute (landmark), alignment-corrected (relative). Machine reference loop "
            f"{out['machine_ref_s']:.2f} s; wall {out['wall_s']:.0f} s. `python benchmarks/bench_decentral_mrclam.py`."
        ),
        "",
        "| mode | method | mean error (m) | RMS error (m) | CoLo protocol (m) | NEES | max bit/s (budget) | runtime s |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        bits = "-" if r["bits_per_s_max"] is None else f"{r['bits_per_s_max']:.0f} ({r['budget_bps']:.0f})"
        md.append(
            f"| {r['mode']} | {r['method']} | {f(r['mean_m'])} | {f(r['rmse_m'])} | {f(r['colo_mean_m'])} | "
            f"{f(r['nees'], 2)} | {bits} | {f(r['runtime_s'], 0)} |"
        )
    md += ["", "GBP over iSAM2: " + ", ".join(f"{k} {v:.2f}x" for k, v in ratios.items()) + ".", ""]
    met = "met" if out["target_met"] else "not met"
    md.append(
        f"Target (issue 27): landmark mode within {TARGET_RATIO}x the centralized live estimate: **{met}** "
        f"({ratios.get('landmark_mean_m', float('nan')):.2f}x on the mean absolute error)."
    )
    for r in rows:
        if r["view_rms_m"]:
            per = ", ".join(f"{j} {v:.3f}" for j, v in r["view_rms_m"].items())
            md.append(f"\n{r['mode']} gbp: each robot's view of its neighbourhood, RMS after alignment (m): {per}.")
    (res / "decentral_mrclam.md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
