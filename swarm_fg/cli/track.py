"""``swarm-fg track``: live tracking with iSAM2, from a recorded run or from the gateway's serial port.

  swarm-fg track --replay RUN.mcap [--out EST.mcap] [--fixed-lag S | --full] [--foxglove] [--plot] [--realtime]
  swarm-fg track --port DEVICE --robots ROBOTS.toml [--protocol legacy|v2] [--record RUN.mcap]

One iSAM2 update per keyframe tick, over a 3 s fixed lag by default (``--full``: the whole history;
``swarm-fg batch`` re-optimises a recording afterwards); the causal estimate (each robot's live pose
as known at that time) is written to ``/estimates/isam2`` of ``--out`` (and of ``--record``) as it is made.
With a serial port the raw bytes are recorded before decoding, and the session keeps no per-update
history in memory (the logs hold it; the summary's latencies cover every update); each update's
covariances are taken after its estimate is out and go with the next update, rotated to its
heading (``covariance_age_s`` in ``/status``: one keyframe interval). ``--foxglove`` serves the live
view on a WebSocket (``--host``, ``--foxglove-port``; with ``--replay``, a numeric ``--port`` is
taken as the Foxglove port). Ctrl-C or SIGTERM ends a session cleanly at the next chunk of bytes
(replay: the next event), with the logs and the estimate complete up to there; a second Ctrl-C
stops at once; an interrupted session exits with code 130. A gateway that goes away ends the
session the same way, and says so (exit code 0).

With ``--port`` the session owns the port: ``swarm-fg send --port DEVICE ...`` from another process
(the same user) reaches it over a control socket, and the session validates the command (a robot not
in ``--robots`` is refused), sends it, records it in ``/commands`` and ``/raw_serial`` and, for legacy
robots, feeds the odometry it implies to the tracker. ``--script`` sends a script's timed commands.
When the session ends (Ctrl-C, SIGTERM, the script done) every robot it moved gets a stop, said on
stderr; ``--dead-man S`` stops the moving robots after S seconds without a command or an operator
request. In a ``--port`` session the live views drive too (docs/live_view.md): Foxglove's Teleop
panel on ``/cmd_vel`` (JSON commands on ``/cmd``), and in the ``--plot`` window arrows/WASD, space
(stop), x (stop all); every such command takes the same validated path as ``send``.
"""

from __future__ import annotations

import argparse
import sys

from .batch import add_estimator_arguments, estimator_settings, print_learned_sigmas

__all__ = ["register", "run", "DEFAULT_TRACK_LAG_S", "port_settings", "track_lag_s"]

#: track's default fixed lag, s (docs/design-notes.md: "track's default: a 3 s fixed lag")
DEFAULT_TRACK_LAG_S = 3.0


def track_lag_s(args: argparse.Namespace, settings) -> float | None:
    """The fixed lag of a track session: --fixed-lag, else a lag the settings (file, run defaults)
    already give, else with --full or --replay none (a recorded run is finite), else, for a live
    session on --port, DEFAULT_TRACK_LAG_S (at least two keyframe intervals)."""
    if args.fixed_lag is not None:
        return args.fixed_lag
    if getattr(args, "full", False):
        return None
    if settings.isam2.fixed_lag_s is not None:
        return settings.isam2.fixed_lag_s
    if getattr(args, "replay", None):
        return None
    return max(DEFAULT_TRACK_LAG_S, 2.0 * settings.odometry.keyframe_interval_s)


def port_settings(settings):
    """A ``--port`` session's estimator settings: the live covariances taken after each update's
    estimate is out (``isam2.live_covariance_between_updates``), so an update's latency is its
    estimate's; each update carries the previous update's marginals (docs/design-notes.md)."""
    return settings.with_overrides(live_covariance_between_updates=True)


def register(sub: argparse._SubParsersAction) -> None:
    from ..core.validate import MAX_DURATION_S
    from . import _values as v
    from ._paths import add_force_argument

    p = sub.add_parser(
        "track",
        help="live tracking with iSAM2 (replay a log, or a serial port)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_argument_group("source (one of)")
    src.add_argument(
        "--replay", metavar="RUN.mcap", default=None, help="replay a recorded run through the live tracker"
    )
    src.add_argument(
        "--port", metavar="DEVICE", default=None, help="the radio gateway's serial port, e.g. /dev/ttyUSB0"
    )
    p.add_argument("--protocol", choices=("legacy", "v2"), default="legacy", help="gateway protocol (default: legacy)")
    p.add_argument(
        "--robots",
        metavar="ROBOTS.toml",
        default=None,
        help="robot registry (ids, beacon bins, calibration); needed with --port",
    )
    p.add_argument(
        "--record", metavar="RUN.mcap", default=None, help="with --port: record raw bytes, events and estimates"
    )
    p.add_argument(
        "--out", metavar="EST.mcap", default=None, help="write the config and /estimates/isam2 here as they are made"
    )
    lag = p.add_mutually_exclusive_group()
    lag.add_argument(
        "--fixed-lag",
        type=v.positive_float(MAX_DURATION_S),
        default=None,
        metavar="S",
        help=f"fixed-lag smoothing over the last S seconds (default with --port {DEFAULT_TRACK_LAG_S:g} s: keeps "
        "every detection of a scan, which arrives up to ~2 s after its first; bounded latency and memory; "
        "with --replay the full smoother)",
    )
    lag.add_argument(
        "--full",
        action="store_true",
        help="the full smoother instead (latency and memory grow with every keyframe; "
        "for short sessions; after a session, swarm-fg batch RUN.mcap re-optimises it all)",
    )
    p.add_argument(
        "--script",
        metavar="FILE.toml",
        default=None,
        help="with --port: send this script's timed commands (a file, or a shipped script's name: "
        "line, circle, rotate, flock-auto); the session ends when it is done",
    )
    p.add_argument(
        "--dead-man",
        type=v.positive_float(MAX_DURATION_S),
        default=None,
        metavar="S",
        help="with --port: stop the moving robots after S seconds without a command or an operator "
        "request (default: off)",
    )
    p.add_argument(
        "--start-blind",
        action="store_true",
        help="with --port, legacy: a robot this session has not commanded may be moving (an earlier program, "
        "another operator): it is blind from the start, its odometry noise fully inflated, until the session "
        "sends it a drive or stop (default: such a robot is presumed stopped, its noise mildly inflated, and "
        "marked blind when the motion watch sees it move; more accurate for robots that do stand still)",
    )
    p.add_argument(
        "--auto-defaults",
        action="store_true",
        help="with --port, legacy: robots in AUTO that never answered DUMP run the firmware's default "
        "constants (default: their motion is unknown, their odometry noise inflated, until they answer)",
    )
    p.add_argument(
        "--no-motion-watch",
        action="store_true",
        help="with --port, legacy: do not mark a robot blind when its detections say it moves otherwise "
        "than the session's commands imply, or its estimate moves while it is presumed stopped (default: "
        "marked, its odometry noise inflated until the session's next drive or stop to it)",
    )
    p.add_argument("--foxglove", action="store_true", help="serve the live view to Foxglove over a WebSocket")
    p.add_argument("--host", default="127.0.0.1", help="Foxglove server address (default: 127.0.0.1)")
    p.add_argument(
        "--foxglove-port",
        type=v.port,
        default=None,
        help="Foxglove server port, 0..65535 (0: any free port; default: 8765)",
    )
    p.add_argument("--plot", action="store_true", help="show a live matplotlib view")
    p.add_argument("--realtime", action="store_true", help="replay at the recorded pace instead of as fast as possible")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_estimator_arguments(p)
    add_force_argument(p)
    p.set_defaults(func=run)


def _foxglove_port(args: argparse.Namespace) -> int:
    """The Foxglove server port: --foxglove-port, or with --replay a numeric --port; InputError outside 0..65535."""
    from ..core.errors import InputError

    port = 8765
    if args.foxglove_port is not None:
        port = args.foxglove_port
    elif args.replay and args.port and args.port.isdigit():
        port = int(args.port)
    if not 0 <= port <= 65535:
        raise InputError(f"the Foxglove port must be 0..65535, got {port}")
    return port


def _check_paths(args: argparse.Namespace, replay_port_is_ws: bool) -> None:
    """Refuse --record with --replay, and outputs that cannot be written or would overwrite an
    input or each other (before anything is opened)."""
    from ..core.errors import InputError
    from ._paths import check_distinct, check_kinds, output_file

    if args.record and args.replay:
        raise InputError("--record is for --port sessions (a replayed run is already recorded)")
    outputs = [("--out", args.out), ("--record", args.record)]
    for label, path in outputs:
        if path:
            output_file(path, label)
    port = None if replay_port_is_ws else args.port
    check_distinct(
        [("--replay", args.replay), ("--port", port), ("--robots", args.robots), ("--settings", args.settings)], outputs
    )
    check_kinds([(label, path, "mcap") for label, path in outputs])


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from ..app.pipeline import EstimateLogSink, run_source
    from ..core.errors import InputError
    from ..solvers.tracker import LiveTracker

    replay_port_is_ws = bool(args.replay and args.port and args.port.isdigit())
    if bool(args.replay) == bool(args.port and not replay_port_is_ws):
        raise InputError("give exactly one source: --replay RUN.mcap or --port DEVICE")
    from ._paths import input_files

    input_files([("--replay", args.replay), ("--robots", args.robots), ("--settings", args.settings)])
    _check_paths(args, replay_port_is_ws)
    from ..core.atomic import commit_immediately

    commit_immediately()  # live logs are renamed when they close (the locks are held from the check above)
    if args.foxglove:
        from ._extras import require

        require("foxglove")  # the view extra, before anything opens
        _foxglove_port(args)  # a bad port is refused before anything opens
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
    if (args.script or args.dead_man is not None) and not (args.port and source_log is None):
        raise InputError("--script and --dead-man are for --port sessions")
    from ..app.session import CommandSession

    session = CommandSession(None, config, dead_man_s=args.dead_man) if source_log is None else None
    view_commands = _ViewCommands(session) if session is not None else None  # replays: the views only show
    script = None
    if args.script:
        from ..app.script import load_script, script_path

        path = str(script_path(args.script))
        input_files([("--script", path)])
        script = load_script(path, check=session.check)
    settings = estimator_settings(args, config.params.get("estimator_defaults"), fixed_lag_s=args.fixed_lag)
    if args.full:
        import dataclasses

        settings = dataclasses.replace(settings, isam2=dataclasses.replace(settings.isam2, fixed_lag_s=None))
    else:
        settings = settings.with_overrides(fixed_lag_s=track_lag_s(args, settings))
    if source_log is None:
        settings = port_settings(settings)
    if source_log is not None:
        from ..core.run import check_run_work

        check_run_work(source_log, keyframe_interval_s=settings.odometry.keyframe_interval_s)

    writers = []
    view_sinks = []
    fox_sink = None
    tracker = None
    out_writer = record_writer = serial_source = control = runner = None
    ended_by: list[str] = []
    started = failed = False
    try:
        from ..io.log import LogWriter

        # Everything slow to set up (the views, the logs, the tracker with its gtsam import) comes
        # before the serial port opens: bytes the gateway sends while the port is open but unread
        # are stamped when they are read, so the port opens last, right before the first read.
        # Logs are written to NAME.partial and thrown away if setup fails.
        if args.foxglove:
            from ..viz.foxglove_stream import FoxgloveSink

            fox_sink = FoxgloveSink(
                config, args.host, _foxglove_port(args), command_handler=view_commands, command_say=_say_teleop
            )
            view_sinks.append(fox_sink)
            print(f"foxglove: {fox_sink.url} (open it in Foxglove: Open connection, Foxglove WebSocket)", flush=True)
        if args.plot:
            from ..viz.live_plot import LivePlotSink

            view_sinks.append(LivePlotSink(config, command_handler=view_commands, command_say=_say_teleop))

        sinks = []
        if args.out:
            out_writer = LogWriter(args.out, config, live=True)
            writers.append(out_writer)
            sinks.append(EstimateLogSink(out_writer))
        if args.record:
            record_writer = LogWriter(args.record, config, live=True)
            writers.append(record_writer)
            sinks.append(EstimateLogSink(record_writer))
        if fox_sink is not None:
            fox_sink.log_writer = out_writer or record_writer  # the scene goes into whichever log this session writes
        # a port session keeps no per-update history (flat memory): its logs hold the estimates
        tracker = LiveTracker(config, settings, sinks + view_sinks, keep_history=source_log is not None)
        if args.port and source_log is None:
            from ..io.control_socket import ControlServer
            from ..io.serial_transport import SerialSource

            # before the port opens: a second session on this port is refused without touching it
            control = ControlServer(args.port, session.handle)  # swarm-fg send --port finds the session here

            serial_source = SerialSource(
                args.port,
                config,
                args.protocol,
                converter_options={
                    "legacy_start_blind": args.start_blind,
                    "legacy_auto_defaults": args.auto_defaults,
                },
            )
            for view in view_sinks:  # the decoder's counts and blind robots reach the operator's status panel
                if hasattr(view, "status_source"):
                    view.status_source = lambda: serial_source.stats
            session.source = serial_source
            if args.protocol == "legacy" and not args.no_motion_watch:
                from ..app.motion_watch import MotionWatch

                tracker.sinks.append(MotionWatch(serial_source.converter))
            if script is not None:
                from ..app.script import ScriptRunner

                def _script_done() -> None:
                    ended_by.append("script done")
                    serial_source.request_stop()

                runner = ScriptRunner(script, session.command, _script_done, session._say)  # noqa: SLF001 - the session's own message channel
        t0 = time.perf_counter()
        interrupted = False
        stop = _StopRequest(serial_source.request_stop if serial_source is not None else None)
        started = True
        with stop:
            try:
                if source_log is not None:
                    _replay(source_log, tracker, args, lambda: stop.requested)
                else:
                    session.start_dead_man()
                    if runner is not None:
                        runner.start()
                    run_source(serial_source, tracker, record_writer, should_stop=lambda: stop.requested)
            except KeyboardInterrupt:  # a second Ctrl-C: at once, wherever it lands
                interrupted = True
            if serial_source is not None:
                view_commands.open = False  # no view drives a robot after the session's final stops
                _safe_end(
                    session,
                    runner,
                    serial_source,
                    tracker,
                    record_writer,
                    stop.signal_name
                    or ("interrupted" if interrupted else None)
                    or (ended_by[0] if ended_by else None)
                    or ("gateway gone" if (serial_source.ended or "").startswith("port closed") else "ended"),
                )
        interrupted = interrupted or stop.requested
        est = tracker.finish()
        wall = time.perf_counter() - t0
        tracker.close()
    except BaseException:
        failed = True
        raise
    finally:
        if not started:  # setup failed: the views opened so far are not a running tracker's to close
            for sink in view_sinks:
                sink.close()
        if runner is not None:
            runner.cancel()
        if session is not None:
            session.close()
        if control is not None:
            control.close()
        if serial_source is not None:
            serial_source.close()
        _close_logs(writers, started=started, failed=failed)
    lat = np.array(est.info.get("latency_s", []))
    info = est.info
    missing = info.get("robots_not_placed") or []
    latency = (
        f"latency median {float(np.median(lat)) * 1e3:.1f} ms, p95 {float(np.percentile(lat, 95)) * 1e3:.1f} ms"
        if len(lat)
        else "no updates"
    )
    how = f" ({stop.signal_name or 'interrupted'})" if interrupted else ""
    lag_s = settings.isam2.fixed_lag_s
    smoother = f"fixed lag {lag_s:g} s" if lag_s is not None else "full smoother"
    print(
        f"track{how}: {len(est.trajectories)} robots, {smoother}, "
        f"{info.get('keyframes', 0)} keyframes, {tracker.factors_added} factors, {len(lat)} updates, "
        f"runtime {wall:.2f} s, {latency}"
        + (f" -> {args.out}" if args.out else "")
        + (f"; not placed: {missing}" if missing else "")
    )
    print_learned_sigmas(info, settings.isam2.learn_sigmas_every_s > 0.0, every_fit=False)
    if serial_source is not None:
        _report_source(serial_source, args)
    return 130 if interrupted else 0


class _ViewCommands:
    """The live views' way to the session: its request handler (as ``send`` uses it) until the session ends."""

    def __init__(self, session) -> None:
        self.session = session
        self.open = True

    def __call__(self, req: dict) -> dict:
        if not self.open:
            return {"ok": False, "error": "the session has ended; commands are no longer sent"}
        return self.session.handle(req)


def _say_teleop(text: str) -> None:
    print(f"swarm-fg track: {text}", file=sys.stderr, flush=True)


def _safe_end(session, runner, source, tracker, writer, reason: str) -> None:
    """A session's end: no more script or dead-man commands, a stop to every robot the session moved
    (said on stderr), those stops recorded and fed like any command, v2 acknowledgements awaited up to 1 s."""
    import time

    from ..app.pipeline import run_source

    if runner is not None:
        runner.cancel()
    session.close()
    if session.sent:
        print(f"swarm-fg track: {len(session.sent)} commands sent through the session", file=sys.stderr)
    if not session.stop_moved(f"session end ({reason})"):
        return
    deadline = time.monotonic() + 1.0
    source.resume()
    run_source(
        source,
        tracker,
        writer,
        should_stop=lambda: source.tx_queued == 0 and (source.pending_commands == 0 or time.monotonic() > deadline),
    )


def _close_logs(writers: list, started: bool, failed: bool) -> None:
    """Finish the session's logs: renamed onto their names after a session; thrown away (the old
    files kept) when setup failed before it started; kept as NAME.partial when it failed midway
    (a recording cannot be made again). The first error closing one is raised after all are closed."""
    import sys

    error = None
    for w in writers:
        try:
            w.close(discard=not started, keep_partial=started and failed)
        except BaseException as exc:  # noqa: BLE001 - re-raised below, once every log is closed
            error = error or exc
        if started and failed:
            print(f"swarm-fg track: the session failed; what it wrote is kept in {w.path}.partial", file=sys.stderr)
    if error is not None and not failed:
        raise error


def _report_source(source, args: argparse.Namespace) -> None:
    """Say on stderr why a live session ended by itself and whether its bytes decoded at all."""
    import sys

    stats = source.stats
    blind = source.converter.motion.summary(source.now())
    if blind:
        print(
            f"swarm-fg track: dead-reckoning blind (motion unknown, odometry noise inflated): {blind}", file=sys.stderr
        )
    if source.ended and source.ended.startswith("port closed"):
        print(
            f"swarm-fg track: the gateway went away after {source.now():.1f} s ({source.ended}); "
            "everything received until then is kept",
            file=sys.stderr,
        )
    if source.bytes_read and not stats.get("scans"):
        # (a gateway sends each robot's scan about once a second; the legacy framing is weak enough to find a few
        # "frames" in v2 bytes, so the scans are what tells)
        other = "v2" if args.protocol == "legacy" else "legacy"
        print(
            f"swarm-fg track: warning: {source.bytes_read} bytes received ({stats.get('bytes_skipped', 0)} skipped "
            f"as undecodable) but no {args.protocol} scan decoded; is the gateway speaking {other} "
            f"(--protocol {other})?",
            file=sys.stderr,
        )


class _StopRequest:
    """Ctrl-C (SIGINT) and SIGTERM end the session at the next chunk or event boundary, so the logs and
    the estimate hold everything fed so far; a second Ctrl-C stops at once (KeyboardInterrupt).
    Handlers are installed only in the main thread, and restored on exit."""

    def __init__(self, on_stop=None) -> None:
        self.requested = False
        self.signal_name: str | None = None
        self._on_stop = on_stop
        self._saved: dict = {}

    def _handle(self, signum, frame) -> None:
        import signal

        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True
        self.signal_name = "interrupted" if signum == signal.SIGINT else signal.Signals(signum).name
        if self._on_stop is not None:
            self._on_stop()

    def __enter__(self) -> _StopRequest:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._saved[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal

        for sig, handler in self._saved.items():
            signal.signal(sig, handler)
        self._saved.clear()


def _replay(log, tracker, args: argparse.Namespace, should_stop=lambda: False) -> None:
    import time

    from ..core.events import merge_events
    from ..core.progress import progress

    events = list(merge_events(log.odometry, log.scans, log.ground_truth))
    t_wall0 = time.perf_counter()
    t_log0 = events[0].t if events else 0.0
    for e in progress(
        events, total=len(events), desc="track", enabled=not args.no_progress and not args.realtime, unit="ev"
    ):
        if should_stop():
            break
        if args.realtime:
            wait = (e.t - t_log0) - (time.perf_counter() - t_wall0)
            if wait > 0:
                time.sleep(wait)
        tracker.feed(e)
