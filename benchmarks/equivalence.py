"""Equivalence harness: the same estimates before and after a behaviour-preserving change.

Runs every estimator (batch LM, live iSAM2 full and fixed lag, the UKF, direct estimation) on a
fixed set of runs (simulated flocks and scenarios, MRCLAM dataset 6 when ``../shared`` has it) and
the decoder on the simulator's raw gateway bytes in both protocols, and stores every pose,
covariance and decoder count. ``check`` recomputes and reports the largest difference.

    python benchmarks/equivalence.py snapshot --out /tmp/before.npz     # on the old code
    python benchmarks/equivalence.py check /tmp/before.npz              # on the new code

``check`` exits 1 when a pose or covariance differs by more than ``--tol`` (default 1e-9), a
count differs, or a trajectory appears or disappears. Both runs must be on the same machine and
library versions: the comparison is tight enough to see a reordered floating-point sum.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MRCLAM = ROOT.parent / "shared" / "data" / "mrclam" / "MRCLAM_Dataset6"

#: simulated cases: (scenario, robots, duration s, seed)
SIM_CASES = (("flock", 5, 60.0, 1), ("flock", 5, 60.0, 2), ("circle", 4, 40.0, 3), ("rotating", 4, 30.0, 4))


def _sim_run(scenario: str, robots: int, duration_s: float, seed: int) -> Any:
    from swarm_fg.core.run import RunLog
    from swarm_fg.sim import SimSettings, simulate

    res = simulate(SimSettings(scenario, robots, duration_s, seed=seed))
    ev = res.events
    return RunLog.from_events(res.config, ev)


def _runs() -> Iterator[tuple[str, Any, bool]]:
    """(name, run, landmark mode) for every case."""
    for case in SIM_CASES:
        yield "sim_" + "_".join(str(c) for c in case), _sim_run(*case), False
    if (MRCLAM / "Barcodes.dat").is_file():
        from swarm_fg.io.mrclam import import_mrclam_run

        run, _ = import_mrclam_run(MRCLAM, 0.0, 300.0)
        yield "mrclam6_0_300_relative", run, False
        yield "mrclam6_0_300_landmark", run, True


def _estimates(run: Any, landmarks: bool) -> dict[str, Any]:
    from dataclasses import replace

    from swarm_fg.app.compare import compare_run
    from swarm_fg.solvers import EstimatorSettings, estimate_live

    comparison = compare_run(run, landmarks=landmarks)
    out = {name: r.estimate for name, r in comparison.results.items() if r.estimate is not None}
    settings = EstimatorSettings().with_overrides(**(run.config.params.get("estimator_defaults") or {}))
    settings = replace(settings, initializer="direct", use_landmarks=landmarks, fixed_lag_s=3.0)
    out["isam2_lag3"] = estimate_live(run, settings)
    return out


def _decoder_counts(seed: int) -> dict[str, dict[str, Any]]:
    """``swarm-fg decode --json`` of the simulator's raw gateway bytes, per protocol."""
    import contextlib
    import io
    import json
    import tempfile

    from swarm_fg.cli.main import main as cli

    counts = {}
    with tempfile.TemporaryDirectory() as tmp:
        for protocol in ("legacy", "v2"):
            raw = Path(tmp) / f"{protocol}.bin"
            cli(["simulate", "--scenario", "flock", "--robots", "4", "--duration", "20", "--seed", str(seed),
                 "--out", str(Path(tmp) / f"{protocol}.mcap"), "--raw-out", str(raw), "--protocol", protocol,
                 "--no-progress"])
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                cli(["decode", str(raw), "--protocol", protocol, "--json"])
            counts[protocol] = json.loads(out.getvalue())
    return counts


def collect() -> dict[str, np.ndarray]:
    """Every stored array, keyed ``run/method/robot/field`` or ``decode/protocol/count``."""
    arrays: dict[str, np.ndarray] = {}
    for name, run, landmarks in _runs():
        t0 = time.perf_counter()
        for method, est in sorted(_estimates(run, landmarks).items()):
            for rid, tr in sorted(est.trajectories.items()):
                key = f"{name}/{method}/{rid}"
                arrays[f"{key}/t"] = np.asarray(tr.t, dtype=float)
                arrays[f"{key}/poses"] = np.asarray(tr.poses, dtype=float)
                if tr.cov is not None:
                    arrays[f"{key}/cov"] = np.asarray(tr.cov, dtype=float)
        print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)
    for protocol, counts in _decoder_counts(5).items():
        for k, v in sorted(counts.items()):
            if isinstance(v, (int, float)):
                arrays[f"decode/{protocol}/{k}"] = np.asarray(v)
    return arrays


def compare(before: dict[str, np.ndarray], after: dict[str, np.ndarray], tol: float) -> list[str]:
    """Differences between two collections, one line each; [] when equivalent within ``tol``."""
    problems = [f"{k}: missing now" for k in sorted(before.keys() - after.keys())]
    problems += [f"{k}: new" for k in sorted(after.keys() - before.keys())]
    worst = 0.0
    for k in sorted(before.keys() & after.keys()):
        a, b = before[k], after[k]
        if a.shape != b.shape:
            problems.append(f"{k}: shape {a.shape} -> {b.shape}")
            continue
        if k.startswith("decode/"):
            if not np.array_equal(a, b):
                problems.append(f"{k}: {a} -> {b}")
            continue
        diff = np.abs(a - b)
        if k.endswith("/poses"):  # headings: compare on the circle
            diff[..., 2] = np.abs(np.remainder(a[..., 2] - b[..., 2] + np.pi, 2 * np.pi) - np.pi)
        d = float(np.nanmax(diff)) if diff.size else 0.0
        if not np.array_equal(np.isnan(a), np.isnan(b)):
            problems.append(f"{k}: NaN pattern differs")
        worst = max(worst, d)
        if d > tol:
            problems.append(f"{k}: max difference {d:.3g}")
    print(f"largest difference over {len(before.keys() & after.keys())} arrays: {worst:.3g}")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    snap = sub.add_parser("snapshot", help="compute and store every estimate")
    snap.add_argument("--out", type=Path, required=True)
    chk = sub.add_parser("check", help="recompute and compare with a snapshot")
    chk.add_argument("snapshot", type=Path)
    chk.add_argument("--tol", type=float, default=1e-9, help="largest allowed difference (m, rad, covariance units)")
    args = ap.parse_args(argv)
    arrays = collect()
    if args.cmd == "snapshot":
        np.savez_compressed(args.out, **arrays)
        print(f"{len(arrays)} arrays written to {args.out}")
        return 0
    with np.load(args.snapshot) as f:
        before = {k: f[k] for k in f.files}
    problems = compare(before, arrays, args.tol)
    for p in problems[:50]:
        print(p)
    print("equivalent" if not problems else f"{len(problems)} differences")
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
