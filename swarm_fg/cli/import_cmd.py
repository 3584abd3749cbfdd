"""``swarm-fg import mrclam DIR --out RUN.mcap``: turn a dataset run into a swarm_fg log."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import _paths

__all__ = ["register", "run_mrclam"]


def register(sub: argparse._SubParsersAction) -> None:
    from ..core.validate import MAX_DURATION_S
    from . import _values as v

    p = sub.add_parser(
        "import",
        help="import a public dataset run as a swarm_fg log (.mcap)",
        description="Import a run of a public dataset as a swarm_fg log (.mcap).",
    )
    kinds = p.add_subparsers(dest="dataset", metavar="DATASET")
    m = kinds.add_parser(
        "mrclam",
        help="a UTIAS MRCLAM run folder (MRCLAM_DatasetN/)",
        description=(
            "Import one run of the UTIAS MRCLAM dataset: odometry (v/omega), camera range/bearing to "
            "robots and landmarks (barcodes mapped through the run's Barcodes.dat), landmarks as "
            "anchors, Vicon ground truth. Times start at 0 at the start of the imported window."
        ),
    )
    m.add_argument("folder", help="the run folder holding Barcodes.dat, Landmark_Groundtruth.dat, RobotK_*.dat")
    m.add_argument("--out", "-o", required=True, help="the log to write (.mcap)")
    m.add_argument(
        "--start",
        type=v.non_negative_float(MAX_DURATION_S),
        default=None,
        metavar="S",
        help="window start, seconds from the run's first row (default: 0)",
    )
    m.add_argument(
        "--duration",
        type=v.positive_float(MAX_DURATION_S),
        default=None,
        metavar="D",
        help="window length, s (default: to the end of the run)",
    )
    m.add_argument("--json", action="store_true", help="print the import statistics as JSON")
    m.add_argument("--no-progress", action="store_true", help="no progress bar")
    _paths.add_force_argument(m)
    m.set_defaults(func=run_mrclam)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_mrclam(args: argparse.Namespace) -> int:
    """Import, write the log, print a summary."""
    from ..app.import_run import import_mrclam_to_log
    from ..io.mrclam import required_files
    from ._paths import check_distinct, output_file

    output_file(args.out, "--out")
    check_distinct(
        [("a file of the run folder", Path(args.folder) / name) for name in required_files()], [("--out", args.out)]
    )
    output_file(args.out, "--out", kind="mcap")
    done = import_mrclam_to_log(args.folder, args.out, args.start, args.duration, show_progress=not args.no_progress)
    stats, config = done.stats, done.run.config
    if args.json:
        d = stats.to_dict()
        d.update(out=args.out, messages=done.messages, events=done.events, read_s=done.read_s, total_s=done.total_s)
        print(json.dumps(d, indent=2))
        return 0
    print(stats.describe())
    print(
        f"wrote {args.out}: {done.events} events in {done.messages} messages, "
        f"{config.duration_s:.1f} s of data, {len(config.landmarks)} landmarks ({done.total_s:.1f} s)"
    )
    if stats.bad_lines:
        print("unparsable lines (skipped): " + "; ".join(stats.bad_lines[:5]), file=sys.stderr)
    return 0
