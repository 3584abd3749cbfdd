"""Where does the MRCLAM camera/odometry model leave error? Profiles on the calibration window, and trials.

Issue 26 (dataset-6 accuracy targets). Two jobs:

``--profile`` (the default): the camera's and the odometry's systematic errors against Vicon on
the calibration window (``MRCLAM_CALIBRATION_WINDOW_S``, the first 120 s of dataset 6; the only
truth a tuning decision may read) and, for information only, on the rest of the run:

* per observer: median range error (m and relative), median bearing error (mrad), the slope of
  the bearing error against the observer's odometry yaw rate (a detection timing offset, s);
* robot-to-robot detections' relative range error (a range scale of robot targets);
* the odometry's lead on the motion: the lag (s) that best correlates the odometry's v and
  omega with Vicon's;
* the autocorrelation of one (observer, target) pair's errors (normalised by the MRCLAM range and
  bearing sigmas, |z| < 5) at lags 0.3-12 s, and a fit ``share * exp(-lag / tau)``
  (``swarm_fg.graph.correlation``).

``--trial NAME JSON``: runs the whole run in the chosen cases (``--cases``, of rl / rb / ll / lb:
relative or landmark mode, live or batch) with the MRCLAM defaults plus ``JSON``'s
``{"settings": {...}}`` (``EstimatorSettings`` flat names), compare's settings (direct
initialisation, no live covariances); prints the whole-run error, its part in the calibration
window and after it, and relative batch's NEES; appends a row to ``results/mrclam_trials.json``.

Writes ``benchmarks/results/mrclam_model.json`` and ``mrclam_model.md`` (profile).

    python benchmarks/bench_mrclam_model.py [--data DIR] [--profile]
    python benchmarks/bench_mrclam_model.py --trial NAME '{"settings": {"sigma_bearing_rad": 0.015}}' [--cases rl,rb,ll,lb]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "mrclam" / "MRCLAM_Dataset6"
RESULTS = ROOT / "benchmarks" / "results"
LAG_BINS = ((0.2, 0.35), (0.45, 0.6), (0.9, 1.1), (1.8, 2.2), (2.7, 3.3), (3.5, 4.5), (5.5, 6.5), (7.0, 9.0), (11.0, 13.0))


def _residuals(run) -> np.ndarray:
    """One row per detection with truth at both ends: observer, target, t, measured range,
    measured bearing, true range, range error, bearing error, observer's odometry omega."""
    cfg = run.config
    lm = {m.id: (m.x_m, m.y_m) for m in cfg.landmarks}
    gt: dict[int, list] = {}
    for g in run.ground_truth:
        gt.setdefault(g.robot, []).append((g.t, g.x_m, g.y_m, g.theta_rad))
    gta = {k: np.array(v) for k, v in gt.items()}
    od = run.odometry_by_robot()
    gaps = {int(k): v for k, v in cfg.params.get("truth_gaps_s", {}).items()}
    rows = np.array([(sc.robot, d.target, d.t, d.range_m, d.bearing_rad) for sc in run.scans for d in sc.detections
                     if d.target is not None])

    def pose(r, t):
        g = gta[r]
        ok = (t >= g[0, 0]) & (t <= g[-1, 0])
        for a, b in gaps.get(r, []):
            ok &= ~((t > a) & (t < b))
        return np.interp(t, g[:, 0], g[:, 1]), np.interp(t, g[:, 0], g[:, 2]), np.interp(t, g[:, 0], np.unwrap(g[:, 3])), ok

    out = []
    for r in sorted(gta):
        R = rows[rows[:, 0] == r]
        if not len(R):
            continue
        x, y, th, ok = pose(r, R[:, 2])
        tx, ty = np.full(len(R), np.nan), np.full(len(R), np.nan)
        okt = np.ones(len(R), bool)
        for i, tgt in enumerate(R[:, 1].astype(int)):
            if tgt in lm:
                tx[i], ty[i] = lm[tgt]
        for t2 in gta:
            s2 = R[:, 1] == t2
            if s2.any():
                tx[s2], ty[s2], _, okt[s2] = pose(t2, R[s2, 2])
        ot, _, ow = od[r]
        om = ow[np.clip(np.searchsorted(ot, R[:, 2], side="right") - 1, 0, len(ot) - 1)]
        rt = np.hypot(tx - x, ty - y)
        br = np.remainder(R[:, 4] - (np.arctan2(ty - y, tx - x) - th) + math.pi, 2 * math.pi) - math.pi
        m = ok & okt & np.isfinite(rt)
        out.append(np.column_stack([R[m], rt[m], (R[:, 3] - rt)[m], br[m], om[m]]))
    return np.concatenate(out)


def _acf(A: np.ndarray, sel: np.ndarray, z: np.ndarray) -> list[float]:
    r, tg, t = A[:, 0], A[:, 1], A[:, 2]
    pairs = []
    for k in np.unique(r[sel]):
        for j in np.unique(tg[sel & (r == k)]):
            s = np.where(sel & (r == k) & (tg == j))[0]
            pairs.append(s[np.argsort(t[s])])
    var = float(np.mean(z[sel] ** 2))
    out = []
    for a, b in LAG_BINS:
        num, n = 0.0, 0
        for s in pairs:
            tt, zz = t[s], z[s]
            for i in range(len(s)):
                m = (tt > tt[i] + a) & (tt <= tt[i] + b)
                if m.any():
                    num += float(np.sum(zz[i] * zz[m]))
                    n += int(m.sum())
        out.append(num / n / var if n else float("nan"))
    return out


def _fit_acf(values: list[float]) -> tuple[float, float]:
    from scipy.optimize import curve_fit

    lags = np.array([(a + b) / 2 for a, b in LAG_BINS])
    v = np.array(values)
    ok = np.isfinite(v)
    p, _ = curve_fit(lambda x, c, tau: c * np.exp(-x / tau), lags[ok], v[ok], p0=[0.7, 3.0], bounds=([0, 0.05], [1, 100]))
    return float(p[0]), float(p[1])


def _odometry_lag(run, t0: float, t1: float) -> dict[int, tuple[float, float]]:
    """Per robot, the lag L (s) maximising the correlation of odometry (v, omega) at t - L with
    Vicon's speed and yaw rate at t, over [t0, t1)."""
    gt: dict[int, list] = {}
    for g in run.ground_truth:
        gt.setdefault(g.robot, []).append((g.t, g.x_m, g.y_m, g.theta_rad))
    od = run.odometry_by_robot()
    out = {}
    for r in sorted(gt):
        g = np.array(gt[r])
        ot, ov, ow = od[r]
        tt = np.arange(max(t0, g[0, 0], ot[0]) + 2, min(t1, g[-1, 0], ot[-1]) - 2, 0.02)
        th = np.interp(tt, g[:, 0], np.unwrap(g[:, 3]))
        x, y = np.interp(tt, g[:, 0], g[:, 1]), np.interp(tt, g[:, 0], g[:, 2])
        k = 5
        wr = (th[2 * k:] - th[:-2 * k]) / (tt[2 * k:] - tt[:-2 * k])
        vr = np.hypot(x[2 * k:] - x[:-2 * k], y[2 * k:] - y[:-2 * k]) / (tt[2 * k:] - tt[:-2 * k])
        tc = tt[k:-k]
        lags = np.arange(-0.5, 0.5001, 0.02)
        best = []
        for truth, col in ((vr, ov), (wr, ow)):
            c = [np.corrcoef(np.interp(tc - L, ot, col), truth)[0, 1] for L in lags]
            best.append(float(lags[int(np.argmax(c))]))
        out[int(r)] = (best[0], best[1])
    return out


def profile(args) -> None:
    from swarm_fg.io.mrclam import MRCLAM_CALIBRATION_WINDOW_S, MRCLAM_ESTIMATOR_DEFAULTS, import_mrclam_run

    run, _ = import_mrclam_run(args.data)
    A = _residuals(run)
    r, tg, t, rm, bm, rt, rr, br, om = A.T
    d = MRCLAM_ESTIMATOR_DEFAULTS
    zr_all = rr / (d["sigma_range_m"] + d["sigma_range_per_m"] * rt)
    zb_all = br / d["sigma_bearing_rad"]
    c0, c1 = MRCLAM_CALIBRATION_WINDOW_S
    windows = {"calibration": (c0, c1), "rest (information only)": (c1, run.config.duration_s + 1.0)}
    result: dict = {"data": str(args.data), "windows": {}}
    md = [f"# MRCLAM camera and odometry model profile (`python benchmarks/bench_mrclam_model.py`)", ""]
    for name, (a, b) in windows.items():
        w = (t >= a) & (t < b)
        lm_sel, rob_sel = w & (tg > 5), w & (tg <= 5)
        per = {}
        for k in sorted({int(v) for v in r[w]}):
            s = lm_sel & (r == k)
            q = s & (np.abs(br) < 0.05)
            slope = float(np.polyfit(om[q], br[q], 1)[0]) if q.sum() > 10 else float("nan")
            per[k] = {"n_landmark": int(s.sum()), "range_error_median_m": float(np.median(rr[s])),
                      "range_rel_error_median": float(np.median(rr[s] / rt[s])),
                      "bearing_error_median_mrad": 1e3 * float(np.median(br[s])),
                      "bearing_vs_omega_slope_s": slope,
                      "robot_target_range_rel_error_median": float(np.median(rr[rob_sel & (r == k)] / rt[rob_sel & (r == k)]))
                      if (rob_sel & (r == k)).any() else float("nan")}
        q = lm_sel & (np.abs(br) < 0.05)
        fleet_slope = float(np.polyfit(om[q], br[q], 1)[0])
        lag = _odometry_lag(run, a, b)
        acf = {}
        for lab, tsel in (("landmark", tg > 5), ("robot", tg <= 5)):
            ok = w & tsel & (np.abs(zr_all) < 5) & (np.abs(zb_all) < 5)
            zr = zr_all - np.median(zr_all[ok])
            zb = zb_all - np.median(zb_all[ok])
            ar, ab = _acf(A, ok, zr), _acf(A, ok, zb)
            acf[lab] = {"n": int(ok.sum()), "range": ar, "bearing": ab, "range_fit": _fit_acf(ar), "bearing_fit": _fit_acf(ab)}
        result["windows"][name] = {"span_s": [a, b], "per_observer": per, "bearing_vs_omega_slope_s": fleet_slope,
                                   "robot_target_range_rel_error_median": float(np.median(rr[rob_sel] / rt[rob_sel])),
                                   "landmark_range_rel_error_median": float(np.median(rr[lm_sel] / rt[lm_sel])),
                                   "odometry_lag_s": {k: list(v) for k, v in lag.items()}, "autocorrelation": acf}
        md += [f"## {name}: {a:.0f}-{min(b, run.config.duration_s):.0f} s", "",
               "| observer | landmark detections | range error median m | relative | bearing error median mrad | "
               "bearing error / yaw rate s | robot targets' relative range error | odometry lag v / omega s |",
               "|---|---:|---:|---:|---:|---:|---:|---|"]
        for k, p in per.items():
            md.append(f"| {k} | {p['n_landmark']} | {p['range_error_median_m']:+.3f} | {p['range_rel_error_median']:+.4f} | "
                      f"{p['bearing_error_median_mrad']:+.2f} | {p['bearing_vs_omega_slope_s']:+.4f} | "
                      f"{p['robot_target_range_rel_error_median']:+.4f} | {lag[k][0]:+.2f} / {lag[k][1]:+.2f} |")
        md += ["", f"All observers: bearing error / yaw rate {fleet_slope:+.4f} s; relative range error, landmarks "
               f"{result['windows'][name]['landmark_range_rel_error_median']:+.4f}, robot targets "
               f"{result['windows'][name]['robot_target_range_rel_error_median']:+.4f}.", "",
               "Autocorrelation of one pair's normalised errors at lags " +
               ", ".join(f"{(x + y) / 2:g}" for x, y in LAG_BINS) + " s, and the fit share * exp(-lag / tau):", ""]
        for lab, v in acf.items():
            md.append(f"* {lab} targets ({v['n']} detections): range {' '.join(f'{c:.2f}' for c in v['range'])} "
                      f"(share {v['range_fit'][0]:.2f}, tau {v['range_fit'][1]:.2f} s); bearing "
                      f"{' '.join(f'{c:.2f}' for c in v['bearing'])} (share {v['bearing_fit'][0]:.2f}, tau {v['bearing_fit'][1]:.2f} s)")
        md.append("")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "mrclam_model.json").write_text(json.dumps(result, indent=2))
    (out / "mrclam_model.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


def trial(args) -> None:
    from swarm_fg.io.mrclam import MRCLAM_CALIBRATION_WINDOW_S, import_mrclam_run
    from swarm_fg.metrics import evaluate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live

    name, spec = args.trial
    spec = json.loads(spec)
    run, _ = import_mrclam_run(args.data)
    cal_end = MRCLAM_CALIBRATION_WINDOW_S[1]
    base = EstimatorSettings().with_overrides(**run.config.params["estimator_defaults"])
    base = base.with_overrides(**spec.get("settings", {}))
    base = replace(base, initializer="direct", live_covariance=False)  # as swarm_fg.app.compare
    res = {}
    for case in args.cases.split(","):
        landmark = case[0] == "l"
        fn = estimate_live if case[1] == "l" else estimate_batch
        c0 = time.process_time()
        est = fn(run, replace(base, use_landmarks=landmark))
        cpu = time.process_time() - c0
        m = evaluate(est, run.ground_truth, 1.0, absolute=landmark)
        err = m.absolute_position_error_m if landmark else m.position_error_m
        row = {"error_m": float(np.nanmean(err)), "error_calibration_window_m": float(np.nanmean(err[m.times_s < cal_end])),
               "error_after_window_m": float(np.nanmean(err[m.times_s >= cal_end])), "cpu_s": cpu}
        row["nees_absolute_mean" if landmark else "nees_alignment_corrected"] = (
            m.nees_absolute_mean if landmark else m.nees_alignment_corrected)
        if not landmark:
            row["nees_gauge_mean"] = m.nees_gauge_mean
        res[case] = row
        print(name, case, json.dumps(row), flush=True)
    path = Path(args.out) / "mrclam_trials.json"
    rows = json.loads(path.read_text()) if path.is_file() else []
    rows.append({"name": name, "spec": spec, "results": res})
    path.write_text(json.dumps(rows, indent=2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DEFAULT_DATA), help="an MRCLAM run folder")
    ap.add_argument("--out", default=str(RESULTS), help="results folder")
    ap.add_argument("--profile", action="store_true", help="the calibration-window profile (the default)")
    ap.add_argument("--trial", nargs=2, metavar=("NAME", "JSON"), help="run the cases with these settings")
    ap.add_argument("--cases", default="rl,rb,ll,lb", help="of rl, rb, ll, lb (relative/landmark, live/batch)")
    args = ap.parse_args()
    if args.trial:
        trial(args)
    else:
        profile(args)


if __name__ == "__main__":
    main()
