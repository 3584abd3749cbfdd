"""20 robots for one simulated hour through the default ``swarm-fg track --port`` session.

The gateway is the user's: ``swarm-fg simulate --scenario flock --robots 20 --duration S
--serial-pty --protocol v2 --speed N`` in its own process (a pseudo-terminal playing the
simulated run at N x real time). The session is track's, built in this process from the same
objects ``swarm-fg track --port DEV --robots REG --protocol v2 --record RUN.mcap`` builds (its
argument parser, :func:`swarm_fg.cli.track.track_lag_s` for the default fixed lag, the
CommandSession and its control socket, SerialSource's decoding and clock sync, the LiveTracker,
the LogWriter recording raw bytes, events and estimates, ``run_source``), with one difference:
the host clock the SerialSource stamps arrivals with runs N x real time
(``clock=lambda: N * time.monotonic()``), so host time and the robots' (simulated) time agree
as they do at 1x. A pty delay of d wall seconds is then N*d host seconds, so N is kept small
(default 4: an hour in 15 minutes).

Per update: wall latency and CPU latency (the tracker's own, from the keyframe tick to the
estimates the sinks then get; the sinks' own time is not in it), the iSAM2 update's CPU alone,
p50/p95/max per 5-minute block of host time so flatness shows;
how far behind the stream the session ran (host time at the update minus the update's tick);
RSS every simulated minute: growth after a 2-minute warm-up and in total (from just before the
port opens, the tracker and gtsam already loaded). Writes ``benchmarks/results/track_hour.json``
and ``track_hour.md``.

    nice python benchmarks/bench_track_hour.py [--minutes 60] [--robots 20] [--speed 4] [--no-live-covariance]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

OUT = Path(__file__).with_name("results")
BLOCK_S = 300.0  #: latency blocks, host (= simulated) s
WARMUP_S = 120.0  #: RSS growth is also reported from here on, simulated s


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


class _Probe:
    """A live sink: at each update, how far behind the stream the session is and (each simulated
    minute) the process's RSS."""

    uses_outliers = False

    def __init__(self, now) -> None:
        self.now = now
        self.behind_s: list[float] = []
        self.rss: list[tuple[float, float]] = []
        self._next = 0.0

    def on_update(self, update) -> None:
        self.behind_s.append(self.now() - update.t)
        if update.t >= self._next:
            self.rss.append((float(update.t), _rss_mb()))
            self._next = update.t + 60.0

    def close(self) -> None:
        pass


def _start_gateway(tmp: Path, robots: int, duration_s: float, speed: float, seed: int):
    """``swarm-fg simulate ... --serial-pty`` in a subprocess; (process, device, registry, log)."""
    log = tmp / "sim.mcap"
    cmd = [sys.executable, "-m", "swarm_fg.cli.main", "simulate", "--scenario", "flock", "--robots", str(robots),
           "--duration", f"{duration_s:g}", "--seed", str(seed), "--out", str(log), "--serial-pty",
           "--protocol", "v2", "--speed", f"{speed:g}", "--no-progress"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    assert proc.stdout is not None
    for line in proc.stdout:
        m = re.search(r"serial pty: (\S+)", line)
        if m:
            return proc, m.group(1), log.with_suffix(".robots.toml"), log
    raise RuntimeError(f"the simulator did not open a pty: {proc.stderr.read() if proc.stderr else ''}")


def _session_settings(device: str, registry: Path, record: Path, live_covariance: bool = True):
    """Parse track's own command line and make its settings as ``track.run`` does (``live_covariance``
    False: the one departure from the default, to show what the live covariances cost)."""
    from swarm_fg.cli import track
    from swarm_fg.cli.batch import estimator_settings
    from swarm_fg.io.serial_transport import load_registry

    ap = argparse.ArgumentParser()
    track.register(ap.add_subparsers())
    args = ap.parse_args(["track", "--port", device, "--robots", str(registry), "--protocol", "v2",
                          "--record", str(record)])
    config = load_registry(args.robots)
    settings = estimator_settings(args, config.params.get("estimator_defaults"), fixed_lag_s=args.fixed_lag)
    settings = track.port_settings(settings.with_overrides(fixed_lag_s=track.track_lag_s(args, settings)))
    if not live_covariance:
        settings = settings.with_overrides(live_covariance=False)
    return args, config, settings


def measure(minutes: float, robots: int, speed: float, seed: int, live_covariance: bool = True) -> dict:
    """One session; every figure of it."""
    from _machine import reference_loop_s

    from swarm_fg.app.pipeline import EstimateLogSink, run_source
    from swarm_fg.app.session import CommandSession
    from swarm_fg.core.atomic import commit_immediately
    from swarm_fg.io.control_socket import ControlServer
    from swarm_fg.io.log import LogWriter
    from swarm_fg.io.serial_transport import SerialSource
    from swarm_fg.solvers.tracker import LiveTracker

    ref0 = reference_loop_s()
    tmp = Path(tempfile.mkdtemp(prefix="track_hour_"))
    duration_s = minutes * 60.0
    w_sim = time.perf_counter()
    gw, device, registry, sim_log = _start_gateway(tmp, robots, duration_s, speed, seed)
    sim_wall = time.perf_counter() - w_sim
    record = tmp / "session.mcap"
    args, config, settings = _session_settings(device, registry, record, live_covariance)
    commit_immediately()
    session = CommandSession(None, config)
    writer = LogWriter(str(record), config, live=True)
    control = ControlServer(device, session.handle)
    clock = lambda: speed * time.monotonic()  # noqa: E731 - the host clock, N x real time
    probe_now: list = []
    probe = _Probe(lambda: probe_now[0]())
    tracker = LiveTracker(config, settings, [EstimateLogSink(writer), probe], keep_history=False)
    import swarm_fg.solvers.live  # noqa: F401 - gtsam loaded before the baseline

    rss0 = _rss_mb()
    source = SerialSource(device, config, "v2", clock=clock)
    probe_now.append(source.now)
    session.source = source
    c0, w0 = time.process_time(), time.perf_counter()
    try:
        run_source(source, tracker, writer)  # ends when the gateway closes the pty
        est = tracker.finish()
    finally:
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        rss_end = _rss_mb()
        session.close()
        control.close()
        source.close()
        tracker.close()
        writer.close()
        gw.wait(timeout=30)
    info = est.info
    t_upd = np.array(info["update_times_s"])
    lat = np.array(info["latency_s"]) * 1e3
    cpu_lat = np.array(info["latency_cpu_s"]) * 1e3
    upd = np.array(info["update_cpu_s"]) * 1e3
    cov_age = np.array(info.get("covariance_age_s") or [np.nan])
    behind = np.array(probe.behind_s)
    blocks = []
    t_first = float(t_upd[0]) if len(t_upd) else 0.0
    for b0 in np.arange(0.0, max(duration_s, 1.0), BLOCK_S):
        sel = (t_upd - t_first >= b0) & (t_upd - t_first < b0 + BLOCK_S)
        if not sel.any():
            continue
        blocks.append({
            "from_min": b0 / 60.0, "to_min": min(b0 + BLOCK_S, duration_s) / 60.0, "updates": int(sel.sum()),
            "wall_p50_ms": float(np.median(lat[sel])), "wall_p95_ms": float(np.percentile(lat[sel], 95)),
            "wall_max_ms": float(lat[sel].max()), "cpu_p50_ms": float(np.median(cpu_lat[sel])),
            "cpu_p95_ms": float(np.percentile(cpu_lat[sel], 95)), "cpu_max_ms": float(cpu_lat[sel].max()),
            "behind_max_s": float(behind[sel].max()) if len(behind) == len(sel) else None,
        })
    rss = [(t - t_first, m - rss0) for t, m in probe.rss]
    after = [m for t, m in rss if t >= WARMUP_S]
    err = _live_error(record, sim_log)
    return {
        "robots": robots, "minutes": minutes, "speed": speed, "seed": seed, "protocol": "v2",
        "fixed_lag_s": settings.isam2.fixed_lag_s, "live_covariance": settings.isam2.live_covariance,
        "updates": int(len(lat)),
        "simulate_and_encode_wall_s": sim_wall, "session_wall_s": wall, "session_cpu_s": cpu,
        "cpu_share_of_wall": cpu / wall if wall else None,
        "wall_p50_ms": float(np.median(lat)), "wall_p95_ms": float(np.percentile(lat, 95)),
        "wall_max_ms": float(lat.max()), "cpu_p50_ms": float(np.median(cpu_lat)),
        "cpu_p95_ms": float(np.percentile(cpu_lat, 95)), "cpu_max_ms": float(cpu_lat.max()),
        "update_cpu_p50_ms": float(np.median(upd)), "update_cpu_p95_ms": float(np.percentile(upd, 95)),
        "between_updates_covariance_cpu_s": info.get("between_updates_covariance_cpu_s"),
        "marginalize_cpu_s": info.get("marginalize_cpu_s"),
        "covariance_age_p50_s": float(np.nanmedian(cov_age)), "covariance_age_max_s": float(np.nanmax(cov_age)),
        "behind_p95_s": float(np.percentile(behind, 95)) if len(behind) else None,
        "behind_max_s": float(behind.max()) if len(behind) else None,
        "rss_start_mb": rss0, "rss_growth_total_mb": rss_end - rss0,
        "rss_growth_after_warmup_mb": (after[-1] - after[0]) if len(after) >= 2 else None,
        "rss_series_mb": rss, "blocks": blocks, "robots_placed": len(est.trajectories),
        "decoder_stats": {k: v for k, v in source.stats.items() if isinstance(v, (int, float))},
        "live_error_first_10min_m": err[0], "live_error_all_m": err[1],
        "machine_ref_s": [ref0, reference_loop_s()],
        "measured_utc": dt.datetime.now(dt.UTC).isoformat(timespec="minutes"),
    }


def _live_error(record: Path, sim_log: Path) -> tuple[float | None, float | None]:
    """The recorded live estimate's (``/estimates/isam2`` of the session's recording) mean aligned
    position error vs the simulator's truth (first 10 min, all), m.
    Host time and simulated time differ by the clock-sync offset; the offset is small against the
    1 s scoring step only if the sync works, which is what this checks."""
    from swarm_fg.io.log import read_log
    from swarm_fg.core.estimate import SwarmEstimate
    from swarm_fg.metrics import evaluate

    truth = read_log(str(sim_log)).ground_truth
    est = SwarmEstimate.from_pose_events("isam2", read_log(str(record)).estimates["isam2"])
    try:
        first = evaluate(est, truth, t_end_s=600.0).mean_position_error_m
        whole = evaluate(est, truth).mean_position_error_m
    except Exception:  # noqa: BLE001 - a figure for the table, not the benchmark's point
        return None, None
    return float(first), float(whole)


def write_results(r: dict, name: str = "track_hour") -> None:
    """``NAME.json`` (every figure) and ``NAME.md`` (tables) in benchmarks/results."""
    OUT.mkdir(exist_ok=True)
    (OUT / f"{name}.json").write_text(json.dumps(r, indent=2))
    g_after = r["rss_growth_after_warmup_mb"]
    lines = [
        "# One simulated hour through the default `track --port` session" if r["minutes"] >= 60
        else f"# {r['minutes']:g} simulated minutes through the default `track --port` session", "",
        f"{r['robots']} robots (flock, seed {r['seed']}), `swarm-fg simulate --serial-pty --protocol v2 --speed "
        f"{r['speed']:g}` in its own process; the session built from track's objects (its parser and default "
        f"fixed lag {r['fixed_lag_s']:g} s, SerialSource decoding and clock sync, control socket, LogWriter "
        "recording raw bytes, events and estimates) in this process, its host clock running "
        f"{r['speed']:g}x real time. Measured {r['measured_utc']} UTC; machine reference loop "
        f"{r['machine_ref_s'][0]:.2f} s before, {r['machine_ref_s'][1]:.2f} s after (0.14 s at its quickest)."
        + ("" if r.get("live_covariance", True) else " **Live covariances off** (not the default: what they cost)."), "",
        "| figure | value |", "|---|---:|",
        f"| updates | {r['updates']} |",
        f"| update latency wall p50 / p95 / max, ms | {r['wall_p50_ms']:.2f} / {r['wall_p95_ms']:.2f} / {r['wall_max_ms']:.1f} |",
        f"| update latency CPU p50 / p95 / max, ms | {r['cpu_p50_ms']:.2f} / {r['cpu_p95_ms']:.2f} / {r['cpu_max_ms']:.1f} |",
        f"| of which the iSAM2 update alone, CPU p50 / p95, ms | {r['update_cpu_p50_ms']:.2f} / {r['update_cpu_p95_ms']:.2f} |",
        f"| live covariances taken between updates (outside the latency), CPU s in all | {_opt(r['between_updates_covariance_cpu_s'], '.1f')} |",
        f"| fixed-lag marginalisation between updates (outside the latency), CPU s in all | {_opt(r.get('marginalize_cpu_s'), '.1f')} |",
        f"| covariance age p50 / max, s | {_opt(r['covariance_age_p50_s'], '.2f')} / {_opt(r['covariance_age_max_s'], '.2f')} |",
        f"| RSS growth after the 2-minute warm-up, MB | {'-' if g_after is None else format(g_after, '.1f')} |",
        f"| RSS growth in total (from just before the port opens), MB | {r['rss_growth_total_mb']:.1f} |",
        f"| session behind the stream, p95 / max, s (host) | {r['behind_p95_s']:.2f} / {r['behind_max_s']:.2f} |",
        f"| session CPU / wall, s | {r['session_cpu_s']:.0f} / {r['session_wall_s']:.0f} ({100 * r['cpu_share_of_wall']:.0f} %) |",
        f"| robots placed | {r['robots_placed']} of {r['robots']} |",
        f"| live aligned error, first 10 min / whole run, m | {_opt(r['live_error_first_10min_m'])} / {_opt(r['live_error_all_m'])} |",
        "", "Per 5-minute block (host time from the first update):", "",
        "| minutes | updates | wall p50 / p95 / max ms | CPU p50 / p95 / max ms | behind max s |",
        "|---|---:|---:|---:|---:|",
    ]
    for b in r["blocks"]:
        lines.append(f"| {b['from_min']:.0f}-{b['to_min']:.0f} | {b['updates']} | {b['wall_p50_ms']:.2f} / "
                     f"{b['wall_p95_ms']:.2f} / {b['wall_max_ms']:.1f} | {b['cpu_p50_ms']:.2f} / {b['cpu_p95_ms']:.2f} / "
                     f"{b['cpu_max_ms']:.1f} | {_opt(b['behind_max_s'], '.2f')} |")
    lines += ["", "RSS growth (MB) by simulated minute: " + ", ".join(
        f"{t / 60:.0f}: {m:.1f}" for t, m in r["rss_series_mb"][:: max(1, len(r["rss_series_mb"]) // 12)])]
    lines += ["", "Latency: the tracker's own per-update figure, from the keyframe tick to the estimates (the "
              "tick's factors, the update, the live poses and covariances) that the sinks (the recording) then "
              "get; CPU is the process's. The live covariances are the previous update's marginals, taken "
              "after its estimate was out (track's port sessions; `isam2.live_covariance_between_updates`); "
              "the fixed-lag marginalisation likewise runs once the estimate is out (`solvers/lag_smoother.py`); "
              "the live error is scored on the recording's `/estimates/isam2`. On this shared machine the wall clock includes "
              "waiting for a core. At N x real time a scheduling delay of d s stamps an arrival N*d host s late, "
              "so the live error here is a sanity check (the clock sync works), not the 1x figure."]
    (OUT / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _opt(x, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0, help="simulated minutes (default 60)")
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--speed", type=float, default=4.0, help="gateway and host clock speed, x real time (default 4)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-live-covariance", action="store_true",
                    help="the session without live covariances (not track's default; writes track_hour_nocov.*)")
    args = ap.parse_args()
    r = measure(args.minutes, args.robots, args.speed, args.seed, live_covariance=not args.no_live_covariance)
    write_results(r, "track_hour_nocov" if args.no_live_covariance else "track_hour")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
