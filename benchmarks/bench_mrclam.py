"""How fast is a real MRCLAM run? Import, log write/read (per-event vs blocks), track and batch.

Issue 7's targets on dataset 6 (900 s, ~600k events): import plus live tracking well under the
run's duration; import plus batch under 10 s. Measured side by side in one process, rotating
through the cases each round so machine noise hits all alike; the median over rounds is kept,
with CPU time beside wall time (on a shared machine wall time can be several times the CPU).

* ``import``: :func:`import_mrclam_run` (parse the 17 files; what ``swarm-fg import mrclam``
  does: odometry and truth stay columns, their events are made on first use);
* ``write_events`` / ``write_blocks``: :func:`write_log` of the events per-event vs
  :func:`write_run` (blocks straight from the import's columns, what ``swarm-fg import``
  writes; the events for ``write_events`` are built before its clock starts);
* ``read_events`` / ``read_blocks``: :func:`read_log` of those two files;
* ``live`` / ``batch`` (unless ``--no-estimators``): :func:`estimate_live` /
  :func:`estimate_batch` with the run's MRCLAM estimator defaults, landmark mode, on the
  block log; ``import+track`` = import + write_blocks + read_blocks + live, likewise
  ``import+batch``; ``... (folder in memory)`` = ``read_folder`` (:func:`swarm_fg.io.run.read_run`
  of the folder) + live or batch, what ``swarm-fg batch FOLDER`` does; ``cli: swarm-fg batch
  FOLDER`` times that command in a fresh interpreter (start-up, imports and output included);
  ``cli: swarm-fg import + swarm-fg batch RUN.mcap`` the two commands of the .mcap path, each in
  its own interpreter, summed.

Writes ``benchmarks/results/mrclam.json`` and ``mrclam.md``.

``--accuracy`` also scores the estimators against Vicon on the same run, side by side, with the
run's MRCLAM defaults and with the online odometry-scale loop (``odometry_scale_online``,
:mod:`swarm_fg.solvers.odomcal`) switched off: live iSAM2 and batch in relative mode
(robot-to-robot only, aligned error) and landmark mode (anchors, absolute error), the whole run
and its first 600 s (the causal estimate up to 600 s is that of a 600 s import; the batch
figure for 600 s is the whole-run batch restricted to it), with the CPU time of each. The
comparison's own settings are used (``swarm_fg.app.compare``: direct initialisation). Writes
``mrclam_accuracy.json`` and ``mrclam_accuracy.md``.

``--windows W`` (instead of the rest) imports windows of W seconds (starting every W/2 s) as separate runs, each
estimated from a cold start (direct initialisation, no state carried over) in both modes: a
stand-in for other runs of the dataset, which the defaults must not be tuned to. Writes
``mrclam_windows.json`` and ``mrclam_windows.md``.

    python benchmarks/bench_mrclam.py [--data DIR] [--duration S] [--rounds 1] [--no-estimators] [--accuracy]
        [--windows W]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from _machine import reference_loop_s
from swarm_fg.io.log import read_log, write_log, write_run
from swarm_fg.io.mrclam import import_mrclam_run

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "mrclam" / "MRCLAM_Dataset6"


def _timed_cli(argv: list[str]) -> tuple[None, float, float]:
    """Run ``swarm-fg ARGV`` in a fresh interpreter; wall and CPU time (s) of that process,
    start-up and imports included (what a user waits for)."""
    import resource
    import subprocess
    import sys

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "swarm_fg.cli.main", *argv], check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - w0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return None, wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DEFAULT_DATA), help="an MRCLAM run folder")
    ap.add_argument("--duration", type=float, default=None, help="import only the first S seconds")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--no-estimators", action="store_true", help="skip the live and batch estimators")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"), help="results folder")
    ap.add_argument("--accuracy", action="store_true", help="also score live/batch against Vicon, online odometry scale on/off")
    ap.add_argument("--windows", type=float, default=None, metavar="W",
                    help="only score cold-started windows of W s (every W/2 s) in both modes")
    args = ap.parse_args()
    if args.windows is not None:
        _windows(args)
        return

    rows: dict[str, list[tuple[float, float]]] = {}
    extra: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as tmp:
        p_ev, p_bl = Path(tmp) / "events.mcap", Path(tmp) / "blocks.mcap"
        for _ in range(args.rounds):
            ref = reference_loop_s()  # each round records the machine's speed beside its timings
            rows.setdefault("machine reference (fixed Python loop)", []).append((ref, ref))
            (imported, stats), w, c = _timed(lambda: import_mrclam_run(args.data, None, args.duration))
            rows.setdefault("import", []).append((w, c))
            config = imported.config
            _, w, c = _timed(lambda: write_run(p_bl, imported))
            rows.setdefault("write_blocks", []).append((w, c))
            events = list(imported.all_events())
            _, w, c = _timed(lambda: write_log(p_ev, config, events))
            rows.setdefault("write_events", []).append((w, c))
            run_ev, w, c = _timed(lambda: read_log(p_ev))
            rows.setdefault("read_events", []).append((w, c))
            run, w, c = _timed(lambda: read_log(p_bl))
            rows.setdefault("read_blocks", []).append((w, c))
            assert run.odometry == run_ev.odometry and run.ground_truth == run_ev.ground_truth
            extra.update(events=len(events), file_bytes_events=p_ev.stat().st_size, file_bytes_blocks=p_bl.stat().st_size,
                         duration_s=config.duration_s)
            if not args.no_estimators:
                from swarm_fg.io.run import read_run
                from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live

                s = EstimatorSettings().with_overrides(**config.params["estimator_defaults"], use_landmarks=True)
                _, w, c = _timed(lambda: estimate_live(run, s))
                rows.setdefault("live", []).append((w, c))
                _, w, c = _timed(lambda: estimate_batch(run, s))
                rows.setdefault("batch", []).append((w, c))
                _, w, c = _timed(lambda: read_run(args.data))
                rows.setdefault("read_folder", []).append((w, c))
                if args.duration is None:
                    _, w, c = _timed_cli(["batch", str(args.data), "--out", str(Path(tmp) / "est.mcap"), "--no-progress"])
                    rows.setdefault("cli: swarm-fg batch FOLDER", []).append((w, c))
                    p_cli = Path(tmp) / "cli.mcap"
                    _, w1, c1 = _timed_cli(["import", "mrclam", str(args.data), "--out", str(p_cli), "--no-progress"])
                    _, w2, c2 = _timed_cli(["batch", str(p_cli), "--out", str(Path(tmp) / "est2.mcap"), "--no-progress"])
                    rows.setdefault("cli: swarm-fg import + swarm-fg batch RUN.mcap", []).append((w1 + w2, c1 + c2))
            if args.accuracy:
                extra["accuracy"] = _accuracy(run)
    med = {k: (float(np.median([a for a, _ in v])), float(np.median([b for _, b in v]))) for k, v in rows.items()}
    pipeline = ["import", "write_blocks", "read_blocks"]
    for est in ("live", "batch"):
        if est in med:
            name = "import+track" if est == "live" else "import+batch"
            med[name] = tuple(sum(med[k][i] for k in pipeline + [est]) for i in (0, 1))  # type: ignore[assignment]
            # the same without the .mcap round trip: the folder read in memory (swarm-fg batch FOLDER)
            med[name + " (folder in memory)"] = tuple(med["read_folder"][i] + med[est][i] for i in (0, 1))  # type: ignore[assignment]
    result = {
        "data": args.data,
        "rounds": args.rounds,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
        **extra,
        "wall_s": {k: v[0] for k, v in med.items()},
        "cpu_s": {k: v[1] for k, v in med.items()},
        "cpu_s_per_round": {k: [c for _, c in v] for k, v in rows.items()},
        "ratios": {
            "write_events/write_blocks": med["write_events"][0] / med["write_blocks"][0],
            "read_events/read_blocks": med["read_events"][0] / med["read_blocks"][0],
        },
        "targets": {"import+batch_s": 10.0, "import+track_s": extra.get("duration_s")},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "mrclam.json").write_text(json.dumps(result, indent=2))
    lines = ["| step | wall s | CPU s |", "|---|---:|---:|"]
    lines += [f"| {k} | {v[0]:.2f} | {v[1]:.2f} |" for k, v in med.items()]
    if args.rounds > 1:
        lines += ["", f"Medians of {args.rounds} rounds; CPU s per round: " + "; ".join(
            f"{k} {', '.join(f'{c:.2f}' for _, c in rows[k])}" for k in rows
            if k in ("machine reference (fixed Python loop)", "batch", "cli: swarm-fg batch FOLDER",
                     "cli: swarm-fg import + swarm-fg batch RUN.mcap"))]
    lines += ["", f"{extra['events']} events; log {extra['file_bytes_events'] / 1e6:.1f} MB per-event, "
              f"{extra['file_bytes_blocks'] / 1e6:.1f} MB blocks; write {result['ratios']['write_events/write_blocks']:.1f}x, "
              f"read {result['ratios']['read_events/read_blocks']:.1f}x faster with blocks."]
    (out / "mrclam.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if "accuracy" in extra:
        acc = extra["accuracy"]
        (out / "mrclam_accuracy.json").write_text(json.dumps({"data": args.data, "machine": result["machine"], "rows": acc}, indent=2))
        md = ["| mode | method | odometry scale | whole run m | first 600 s m | CPU s | final (forward, angular) scales |",
              "|---|---|---|---:|---:|---:|---|"]
        for r in acc:
            sc = ", ".join(f"{k}: ({a:.3f}, {b:.3f})" for k, (a, b) in (r["scales"] or {}).items())
            md.append(f"| {r['mode']} | {r['method']} | {'online' if r['online'] else 'off'} | {r['error_m']:.4f} | "
                      f"{r['error_600_m']:.4f} | {r['cpu_s']:.1f} | {sc} |")
        md += ["", "Errors: mean over robots and 1 s steps; relative mode aligned, landmark mode absolute. "
               "Targets (issue 7): relative live <= 0.10, batch <= 0.06; landmark live <= 0.10, batch <= 0.075 m."]
        (out / "mrclam_accuracy.md").write_text("\n".join(md) + "\n")
        print("\n".join(md))


def _accuracy(run) -> list[dict]:
    """Live and batch, relative and landmark mode, the online odometry-scale loop on and off."""
    from dataclasses import replace

    from swarm_fg.metrics import evaluate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live

    base = EstimatorSettings().with_overrides(**run.config.params["estimator_defaults"])
    base = replace(base, initializer="direct", live_covariance=False)  # as swarm_fg.app.compare; covariances cost time only
    out = []
    for mode in ("relative", "landmark"):
        for method, fn in (("isam2", estimate_live), ("batch", estimate_batch)):
            for online in (True, False):
                s = replace(base, use_landmarks=(mode == "landmark"), odometry_scale_online=online)
                est, _, cpu = _timed(lambda: fn(run, s))
                m = evaluate(est, run.ground_truth, 1.0, absolute=(mode == "landmark"))
                err = m.absolute_position_error_m if mode == "landmark" else m.position_error_m
                scales = (est.info.get("odometry_scale_online") or {}).get("final")
                out.append({"mode": mode, "method": method, "online": online, "cpu_s": cpu,
                            "error_m": float(np.nanmean(err)), "error_600_m": float(np.nanmean(err[m.times_s < 600.0])),
                            "scales": {int(k): list(v) for k, v in scales.items()} if scales else None})
    return out


def _windows(args) -> None:
    """Cold-started windows of the run, each imported on its own: live and batch, both modes."""
    from dataclasses import replace

    from swarm_fg.metrics import evaluate
    from swarm_fg.solvers import EstimatorSettings, estimate_batch, estimate_live

    width = float(args.windows)
    whole, _ = import_mrclam_run(args.data)
    starts = np.arange(0.0, whole.config.duration_s - width + 1e-9, width / 2.0)
    rows = []
    for start in starts.tolist():
        run, _ = import_mrclam_run(args.data, start, width)
        base = EstimatorSettings().with_overrides(**run.config.params["estimator_defaults"])
        base = replace(base, initializer="direct", live_covariance=False)  # as swarm_fg.app.compare
        row: dict = {"start_s": start, "duration_s": width}
        for mode in ("relative", "landmark"):
            for method, fn in (("isam2", estimate_live), ("batch", estimate_batch)):
                est, _, cpu = _timed(lambda: fn(run, replace(base, use_landmarks=(mode == "landmark"))))
                m = evaluate(est, run.ground_truth, 1.0, absolute=(mode == "landmark"))
                err = m.absolute_position_error_m if mode == "landmark" else m.position_error_m
                row[f"{mode} {method}"] = float(np.nanmean(err))
                row[f"{mode} {method} cpu_s"] = cpu
        rows.append(row)
        print(row, flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "mrclam_windows.json").write_text(json.dumps({"data": args.data, "rows": rows}, indent=2))
    cols = ["relative isam2", "relative batch", "landmark isam2", "landmark batch"]
    md = ["| window s | " + " | ".join(f"{c} m" for c in cols) + " |", "|---|" + "---:|" * len(cols)]
    md += [f"| {r['start_s']:.0f}-{r['start_s'] + r['duration_s']:.0f} | " + " | ".join(f"{r[c]:.3f}" for c in cols) + " |"
           for r in rows]
    md += ["", f"Each window imported alone and estimated from a cold start with the MRCLAM defaults "
           f"(relative: aligned error; landmark: absolute). Mean over the windows: "
           + ", ".join(f"{c} {np.mean([r[c] for r in rows]):.3f}" for c in cols) + " m; worst: "
           + ", ".join(f"{c} {max(r[c] for r in rows):.3f}" for c in cols) + " m."]
    (out / "mrclam_windows.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
