"""``swarm-fg track``: live tracking with iSAM2, from a recorded run or from the gateway's serial port.

  swarm-fg track --replay RUN.mcap [--out EST.mcap] [--fixed-lag S] [--foxglove] [--plot] [--realtime]
  swarm-fg track --port DEVICE --robots ROBOTS.toml [--protocol legacy|v2] [--record RUN.mcap]

One iSAM2 update per keyframe tick; the causal estimate (each robot's live pose as known at
that time) is written to ``/estimates/isam2`` of ``--out`` (and of ``--record``) as it is made.
With a serial port the raw bytes are recorded before decoding. ``--foxglove`` serves the live
view on a WebSocket (``--host``, ``--foxglove-port``; with ``--replay``, a numeric ``--port`` is
taken as the Foxglove port). Ctrl-C ends a live session cleanly.
"""

from __future__ import annotations

import argparse

from .batch import add_estimator_arguments, estimator_settings

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("track", help="live tracking with iSAM2 (replay a log, or a serial port)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_argument_group("source (one of)")
    src.add_argument("--replay", metavar="RUN.mcap", default=None, help="replay a recorded run through the live tracker")
    src.add_argument("--port", metavar="DEVICE", default=None, help="the radio gateway's serial port, e.g. /dev/ttyUSB0")
    p.add_argument("--protocol", choices=("legacy", "v2"), default="legacy", help="gateway protocol (default: legacy)")
    p.add_argument("--robots", metavar="ROBOTS.toml", default=None, help="robot registry (ids, beacon bins, calibration); needed with --port")
    p.add_argument("--record", metavar="RUN.mcap", default=None, help="with --port: record raw bytes, events and estimates")
    p.add_argument("--out", metavar="EST.mcap", default=None, help="write the config and /estimates/isam2 here as they are made")
    p.add_argument("--fixed-lag", type=float, default=None, metavar="S",
                   help="fixed-lag smoothing over the last S seconds (bounded memory); default: full smoother")
    p.add_argument("--foxglove", action="store_true", help="serve the live view to Foxglove over a WebSocket")
    p.add_argument("--host", default="127.0.0.1", help="Foxglove server address (default: 127.0.0.1)")
    p.add_argument("--foxglove-port", type=int, default=None, help="Foxglove server port (default: 8765)")
    p.add_argument("--plot", action="store_true", help="show a live matplotlib view")
    p.add_argument("--realtime", action="store_true", help="replay at the recorded pace instead of as fast as possible")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_estimator_arguments(p)
    p.set_defaults(func=run)


def _foxglove_port(args: argparse.Namespace) -> int:
    if args.foxglove_port is not None:
        return args.foxglove_port
    if args.replay and args.port and args.port.isdigit():
        return int(args.port)
    return 8765


def _check_paths(args: argparse.Namespace, replay_port_is_ws: bool) -> None:
    """Refuse --record with --replay, and outputs that cannot be written or would overwrite an
    input or each other (before anything is opened)."""
    from ..errors import InputError
    from ._paths import check_distinct, output_file

    if args.record and args.replay:
        raise InputError("--record is for --port sessions (a replayed run is already recorded)")
    outputs = [("--out", args.out), ("--record", args.record)]
    for label, path in outputs:
        if path:
            output_file(path, label)
    port = None if replay_port_is_ws else args.port
    check_distinct([("--replay", args.replay), ("--port", port), ("--robots", args.robots), ("--settings", args.settings)],
                   outputs)


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from ..errors import InputError
    from ..pipeline import EstimateLogSink, LiveTracker, run_source

    replay_port_is_ws = bool(args.replay and args.port and args.port.isdigit())
    if bool(args.replay) == bool(args.port and not replay_port_is_ws):
        raise InputError("give exactly one source: --replay RUN.mcap or --port DEVICE")
    _check_paths(args, replay_port_is_ws)
    source_log = None
    if args.replay:
        from ..io.log import read_log

        source_log = read_log(args.replay)
        config = source_log.config
    else:
        if not args.robots:
            raise InputError("--port needs --robots ROBOTS.toml (which robot is which beacon bin)")
        from ..io.serial_transport import load_registry

        config = load_registry(args.robots)
    settings = estimator_settings(args, config.params.get("estimator_defaults"), fixed_lag_s=args.fixed_lag)

    writers = []
    view_sinks = []
    fox_sink = None
    tracker = None
    out_writer = record_writer = serial_source = None
    try:
        from ..io.log import LogWriter

        # what can fail to open (serial port, Foxglove server, a window without a display) opens
        # before the output logs, so a failure leaves no config-only log behind
        if args.port and source_log is None:
            from ..io.serial_transport import SerialSource

            serial_source = SerialSource(args.port, config, args.protocol)
        if args.foxglove:
            from ..viz.foxglove_stream import FoxgloveSink

            # the decoder's error counts reach the operator's status panel
            status_source = (lambda: serial_source.stats) if serial_source is not None else None
            fox_sink = FoxgloveSink(config, args.host, _foxglove_port(args), status_source=status_source)
            view_sinks.append(fox_sink)
        if args.plot:
            from ..viz.live_plot import LivePlotSink

            view_sinks.append(LivePlotSink(config))

        sinks = []
        if args.out:
            out_writer = LogWriter(args.out, config)
            writers.append(out_writer)
            sinks.append(EstimateLogSink(out_writer))
        if args.record:
            record_writer = LogWriter(args.record, config)
            writers.append(record_writer)
            sinks.append(EstimateLogSink(record_writer))
        if fox_sink is not None:
            fox_sink.log_writer = out_writer or record_writer  # the scene goes into whichever log this session writes
        tracker = LiveTracker(config, settings, sinks + view_sinks)
        t0 = time.perf_counter()
        interrupted = False
        try:
            if source_log is not None:
                _replay(source_log, tracker, args)
            else:
                run_source(serial_source, tracker, record_writer)
        except KeyboardInterrupt:
            interrupted = True
        est = tracker.finish()
        wall = time.perf_counter() - t0
        tracker.close()
    finally:
        if tracker is None:  # setup failed: the views opened so far are not the tracker's to close
            for sink in view_sinks:
                sink.close()
        if serial_source is not None:
            serial_source.close()
        for w in writers:
            w.close()
    lat = np.array(est.info.get("latency_s", []))
    med = float(np.median(lat)) * 1e3 if len(lat) else float("nan")
    p95 = float(np.percentile(lat, 95)) * 1e3 if len(lat) else float("nan")
    info = est.info
    missing = info.get("robots_not_placed") or []
    print(f"track{' (interrupted)' if interrupted else ''}: {len(est.trajectories)} robots, "
          f"{info.get('keyframes', 0)} keyframes, {tracker.factors_added} factors, {len(lat)} updates, "
          f"runtime {wall:.2f} s, latency median {med:.1f} ms, p95 {p95:.1f} ms"
          + (f" -> {args.out}" if args.out else "") + (f"; not placed: {missing}" if missing else ""))
    return 0


def _replay(log, tracker, args: argparse.Namespace) -> None:
    import time

    from ..events import merge_events
    from ..progress import progress

    events = list(merge_events(log.odometry, log.scans, log.ground_truth))
    t_wall0 = time.perf_counter()
    t_log0 = events[0].t if events else 0.0
    for e in progress(events, total=len(events), desc="track", enabled=not args.no_progress and not args.realtime, unit="ev"):
        if args.realtime:
            wait = (e.t - t_log0) - (time.perf_counter() - t_wall0)
            if wait > 0:
                time.sleep(wait)
        tracker.feed(e)
