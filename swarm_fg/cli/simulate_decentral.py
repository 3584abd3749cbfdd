"""``swarm-fg simulate-decentral``: a large simulated swarm, every robot its own decentralized
estimator over the simulated RFM69 radio, run in spatial partitions on Dask.

The swarm is simulated (as ``swarm-fg simulate``), split by the robots' start positions into
compact partitions (one per worker unless --partitions), and each partition's robots advance
together on one Dask worker, one message round at a time; only packets of robots within radio
range of another partition cross between workers. Without --scheduler a local cluster of
--workers single-threaded processes is started; --serial runs the partitions in this process.

Prints the real-time factor of the rounds and the views' accuracy; --out writes the summary as
JSON (views' RMS per robot, NEES, neighbours' agreement, radio counters, bytes that crossed
between partitions and stayed inside, wall and CPU times).
"""

from __future__ import annotations

import argparse
import json

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``simulate-decentral`` subcommand to ``sub``."""
    from ..core.validate import MAX_DURATION_S, MAX_ROBOTS
    from ..decentral.runner import METHODS
    from ..sim.names import SCENARIOS
    from . import _values as v
    from ._paths import add_force_argument

    p = sub.add_parser(
        "simulate-decentral",
        help="simulate a large swarm's decentralized estimators on Dask (partitioned by position)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", default="flock", help=f"what the robots do: {', '.join(SCENARIOS)} (default: flock)")
    p.add_argument(
        "--robots",
        type=v.positive_int(MAX_ROBOTS),
        default=100,
        help="number of robots, at most 253 (the peer messages' one-byte robot ids 2..254) (default: 100)",
    )
    p.add_argument(
        "--duration", type=v.positive_float(MAX_DURATION_S), default=30.0, help="simulated seconds (default: 30)"
    )
    p.add_argument("--seed", type=v.seed, default=0, help="random seed of the simulation and the radio (default: 0)")
    p.add_argument("--method", choices=METHODS, default="gbp", help="per-robot estimator (default: gbp)")
    p.add_argument("--loss", type=v.fraction, default=0.0, help="extra packet loss rate 0..1 (default: 0)")
    p.add_argument(
        "--radio-range", type=v.positive_float(1e3), default=2.0, metavar="M", help="radio range, m (default: 2)"
    )
    p.add_argument(
        "--workers", type=v.positive_int(1024), default=2, help="local cluster: worker processes (default: 2)"
    )
    p.add_argument(
        "--partitions",
        type=v.positive_int(MAX_ROBOTS),
        default=None,
        help="spatial partitions (default: one per worker; with --serial 1)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="use the running Dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786; its workers need swarm_fg) "
        "instead of a local cluster",
    )
    p.add_argument("--serial", action="store_true", help="run the partitions in this process (no Dask)")
    p.add_argument(
        "--view-every",
        type=v.non_negative_float(1e6),
        default=5.0,
        metavar="S",
        help="sample every robot's view every S simulated seconds for the accuracy figures; 0 = none (default: 5)",
    )
    p.add_argument(
        "--warmup", type=v.non_negative_float(1e6), default=10.0, help="views before this time (s) are not scored"
    )
    p.add_argument("--out", metavar="SUMMARY.json", default=None, help="write the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_force_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Simulate, run the partitions, print the summary (and write it); exit code 0."""
    import time

    from ..app.decentral_dask import PEER_IDS, SCALE_JSON, run_partitioned, scale_summary
    from ..core.atomic import write_file
    from ..core.errors import InputError
    from ..sim import SimSettings, simulate
    from ..sim.radio import RadioSettings
    from ._paths import output_file

    if args.robots > len(PEER_IDS):
        raise InputError(
            f"--robots {args.robots}: the peer messages carry one-byte robot ids, so at most {len(PEER_IDS)} robots"
        )
    if args.serial and args.scheduler is not None:
        raise InputError("--serial and --scheduler exclude each other")
    if args.partitions is not None and args.partitions > args.robots:
        raise InputError(f"--partitions {args.partitions} is more than --robots {args.robots}")
    if args.scheduler is not None:
        from .sweep import check_scheduler_address

        check_scheduler_address(args.scheduler)
    if args.out:
        output_file(args.out, "--out", kind=SCALE_JSON)
    radio = RadioSettings(range_m=args.radio_range, fade_m=min(0.5, args.radio_range), loss_rate=args.loss)
    radio.validate()
    if not args.serial and not getattr(args, "verbose", 0):
        from .sweep import _quiet_dask_logs

        _quiet_dask_logs()
    t0 = time.perf_counter()
    sim = simulate(SimSettings(args.scenario, args.robots, args.duration, seed=args.seed))
    sim_s = time.perf_counter() - t0
    run_, counters = run_partitioned(
        sim,
        args.partitions,
        workers=args.workers,
        scheduler=args.scheduler,
        serial=args.serial,
        radio=radio,
        seed=args.seed,
        view_every_s=args.view_every or None,
        method=args.method,
        progress_bar=not args.no_progress,
    )
    summary = scale_summary(sim, run_, counters, args.warmup, sim_s)
    head, views = summary["decentral_scale"], summary["views"]
    rtf = head["real_time_factor"]
    rms = views.get("view_rms_mean_m")
    print(
        f"{head['robots']} robots, {args.scenario}, {head['duration_s']:.1f} s simulated in {sim_s:.1f} s; "
        f"{counters.partitions} partitions on {counters.workers or 'no'} Dask workers: rounds "
        f"{counters.rounds_wall_s:.1f} s wall = {'-' if rtf is None else f'{rtf:.2f}'}x real time; "
        f"{counters.cross_payload_bytes} payload bytes crossed partitions, {counters.local_payload_bytes} sent; "
        f"view RMS {'-' if rms is None else f'{rms:.4f} m'}"
    )
    if args.out:
        write_file(args.out, json.dumps(summary, indent=2) + "\n", SCALE_JSON)
        print(f"{args.out}: summary")
    return 0
