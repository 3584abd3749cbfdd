"""``swarm-fg info RUN.mcap``: what a log holds (robots, streams, time span, recovery)."""

from __future__ import annotations

import argparse
import json

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="summarise a recorded run (.mcap)", description=__doc__)
    p.add_argument("log", help="a swarm_fg run log (.mcap)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def summarise(path: str) -> dict:
    """Counts and time span of each stream in the log at ``path``."""
    from ..io.log import read_log

    log = read_log(path)
    streams = {
        "odometry": log.odometry,
        "scans": log.scans,
        "ground_truth": log.ground_truth,
        "commands": log.commands,
        "raw_serial": log.raw_serial,
    }
    streams.update({f"estimates/{m}": v for m, v in log.estimates.items()})
    times = [e.t for v in streams.values() for e in v[:1] + v[-1:]]
    return {
        "source": log.config.source,
        "scenario": log.config.scenario,
        "robots": list(log.config.robot_ids),
        "landmarks": len(log.config.landmarks),
        "counts": {k: len(v) for k, v in streams.items() if v},
        "detections": sum(len(s.detections) for s in log.scans),
        "t_start_s": min(times) if times else None,
        "t_end_s": max(times) if times else None,
        "complete": log.recovery.complete,
        "recovery": log.recovery.describe(),
        "skipped_channels": log.skipped_channels,
    }


def run(args: argparse.Namespace) -> int:
    from ._paths import input_file

    input_file(args.log, "the log")
    s = summarise(args.log)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(
        f"{args.log}: source {s['source']}, scenario {s['scenario']}, robots {s['robots']}, landmarks {s['landmarks']}"
    )
    for k, v in s["counts"].items():
        print(f"  {k:<20} {v}")
    print(f"  detections           {s['detections']}")
    if s["t_start_s"] is not None:
        print(f"  time span            {s['t_start_s']:.3f} .. {s['t_end_s']:.3f} s")
    print(f"  {'complete' if s['complete'] else s['recovery']}")
    return 0
