"""The gateway's USB serial port (pyserial): raw bytes in, SI events out, commands back.

:class:`SerialSource` is what ``swarm-fg track --port`` reads: iterating it yields
``(raw, events)`` pairs where ``raw`` is the :class:`~swarm_fg.core.events.RawSerial` chunk exactly
as it crossed the link (record it **before** using the events) and ``events`` what the
:class:`~swarm_fg.protocol.stream.StreamConverter` made of it. Host writes (commands and v2
retransmissions) are yielded too, as ``direction="tx"`` chunks with the Command events (and,
for legacy robots, the Odometry they imply).

Times are host seconds on ``time.monotonic()`` since the port was opened (or since ``t0``).
:func:`load_registry` reads a robots TOML file into a :class:`~swarm_fg.core.events.RunConfig`.
"""

from __future__ import annotations

import json
import logging
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from ..core.atomic import write_file
from ..core.convert import power_law_cm_to_m
from ..core.errors import ConfigError, InputError
from ..core.events import Command, Event, Landmark, RawSerial, RobotInfo, RunConfig
from ..core.tomlfile import read_toml
from ..core.validate import number, positive
from ..protocol import v2
from ..protocol.commands import (
    CommandEncoder,
    CommandLink,
    DumpAnswers,
    acknowledging_robot,
    check_protocol,
    random_first_seq,
)
from ..protocol.legacy import EepromData
from ..protocol.stream import StreamConverter

__all__ = ["SerialSource", "drain", "open_serial", "load_registry", "write_registry"]

log = logging.getLogger(__name__)


class _Request:
    def __init__(self, command: Command, eeprom: EepromData | None) -> None:
        import threading

        self.command = command
        self.eeprom = eeprom
        self.done = threading.Event()
        self.raw: RawSerial | None = None
        self.error: BaseException | None = None


def drain(source: SerialSource) -> list[tuple[RawSerial, list[Event]]]:
    """The tx records :meth:`SerialSource.send` queued and the iterator has not yielded yet."""
    out = []
    while source._tx:  # noqa: SLF001 - the queue this module's SerialSource keeps for drain
        out.append(source._tx.popleft())  # noqa: SLF001
    return out


def open_serial(port: str, baudrate: int = 115200, timeout_s: float = 0.05) -> Any:
    """Open ``port`` with pyserial (8N1, no flow control); InputError with a readable message if it fails."""
    import serial  # lazily: the core must not import pyserial

    try:
        return serial.Serial(port, baudrate=baudrate, timeout=timeout_s, write_timeout=2.0)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise InputError(f"cannot open serial port {port}: {exc}") from None


class SerialSource:
    """Live bytes from a gateway on ``port``, decoded and converted with ``config``.

    ``idle_timeout_s``: stop iterating after this long without a byte (None = never; the
    iteration also ends when the device goes away or :meth:`close` is called).
    v2 commands sent with :meth:`send` are retransmitted until acknowledged
    (``command_timeout_s``, ``max_retries``; see ``protocol.commands.CommandLink``).
    """

    def __init__(
        self,
        port: str,
        config: RunConfig,
        protocol: str,
        baudrate: int = 115200,
        idle_timeout_s: float | None = None,
        read_timeout_s: float = 0.05,
        command_timeout_s: float = 0.25,
        max_retries: int = 3,
        t0: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        converter_options: dict[str, Any] | None = None,
    ) -> None:
        self.port = port
        self.config = config
        self.protocol = check_protocol(protocol)
        self._clock = clock
        self._serial = open_serial(port, baudrate, read_timeout_s)
        self._t0 = clock() if t0 is None else t0
        self.converter = StreamConverter(config, protocol, **(converter_options or {}))
        self._encoder = CommandEncoder(protocol, first_seq=random_first_seq())
        self._link = CommandLink(command_timeout_s, max_retries)
        self._idle_timeout_s = idle_timeout_s
        self._tx: deque[tuple[RawSerial, list[Event]]] = deque()
        self._closed = False
        self._stop = False
        #: why the iterator ended by itself: "port closed: <reason>" (the gateway went away), "idle" (no data
        #: for idle_timeout_s), or None (still running, stopped, or closed by the caller)
        self.ended: str | None = None
        self.bytes_read = 0
        self.bytes_written = 0
        import queue

        #: v2 SET_CONSTS sent and not yet acknowledged: seq -> (robot, constants), recorded at the robot's OK
        self._constants_sent: dict[int, tuple[int, EepromData]] = {}
        #: v2 DUMP answers being waited for (:meth:`watch_dumps`); replaced, never changed in place (threads)
        self._dump_watchers: tuple[DumpAnswers, ...] = ()
        #: commands other threads asked for (:meth:`submit`): sent by the iterating thread, the port's only writer
        self._requests: queue.SimpleQueue[_Request] = queue.SimpleQueue()

    def now(self) -> float:
        """Host time of this source, s."""
        return self._clock() - self._t0

    @property
    def stats(self) -> dict[str, Any]:
        """Decoder + converter counters, command delivery counters, byte counts."""
        s = dict(self.converter.stats)
        s.update(self._link.counts)
        s["bytes_read"] = self.bytes_read
        s["bytes_written"] = self.bytes_written
        return s

    def send(self, command: Command, eeprom: EepromData | None = None) -> RawSerial:
        """Validate, encode and write ``command`` now (its ``t`` is replaced by the host time).

        Returns the tx record; it is also yielded by the iterator with its events. Raises
        ProtocolError for invalid commands (nothing is written).
        """
        t = self.now()
        cmd = Command(t, command.robot, command.name, command.right_speed, command.left_speed)
        data, seq = self._encoder.encode(cmd, eeprom, t)
        self._write(data)
        raw = RawSerial(t, data, "tx", self.protocol)
        events: list[Event] = [cmd]
        events.extend(self.converter.on_command(cmd))
        if cmd.name == "set_consts" and eeprom is not None:
            if seq is None:  # legacy robots do not acknowledge: the record follows the write
                self.converter.on_constants_written(cmd.robot, eeprom)
            else:  # v2: the record follows the robot's OK
                self._constants_sent[seq] = (cmd.robot, eeprom)
        if seq is not None:
            self._link.sent(seq, acknowledging_robot(cmd, eeprom), data, t)
            if cmd.name == "dump":
                for w in self._dump_watchers:
                    w.expect(seq)
        self._tx.append((raw, events))
        return raw

    def submit(self, command: Command, eeprom: EepromData | None = None, timeout_s: float = 5.0) -> RawSerial:
        """Have the iterating thread send ``command`` (from any other thread) and wait for it: the tx
        record, or the ProtocolError (or InputError if the session does not get to it in ``timeout_s``)."""
        req = _Request(command, eeprom)
        self._requests.put(req)
        cancel = getattr(self._serial, "cancel_read", None)
        if cancel is not None:  # wake the read the iterator is waiting in
            try:
                cancel()
            except Exception:  # noqa: BLE001 - the read times out anyway
                pass
        if not req.done.wait(timeout_s):
            raise InputError(f"the session did not send the command within {timeout_s:g} s")
        if req.error is not None:
            raise req.error
        assert req.raw is not None
        return req.raw

    def watch_dumps(self) -> DumpAnswers:
        """Start collecting the answers to the v2 DUMPs sent from now on (the iterating thread
        feeds them); :meth:`unwatch_dumps` when done."""
        w = DumpAnswers()
        self._dump_watchers = (*self._dump_watchers, w)
        return w

    def unwatch_dumps(self, watcher: DumpAnswers) -> None:
        """Stop feeding ``watcher``."""
        self._dump_watchers = tuple(w for w in self._dump_watchers if w is not watcher)

    def _serve_requests(self) -> None:
        import queue

        while True:
            try:
                req = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                req.raw = self.send(req.command, req.eeprom)
            except Exception as exc:  # noqa: BLE001 - handed to the thread that asked
                req.error = exc
            req.done.set()

    def _write(self, data: bytes) -> None:
        self._serial.write(data)
        self._serial.flush()
        self.bytes_written += len(data)

    def request_stop(self) -> None:
        """Make the iterator end after the chunk it is on (safe from a signal handler; the port stays open
        until :meth:`close`)."""
        self._stop = True

    def resume(self) -> None:
        """Undo :meth:`request_stop` (the session's final stops are read back: their records and acknowledgements)."""
        self._stop = False

    @property
    def tx_queued(self) -> int:
        """tx records sent but not yet yielded by the iterator."""
        return len(self._tx)

    @property
    def pending_commands(self) -> int:
        """v2 commands still waiting for their acknowledgement."""
        return self._link.pending

    def close(self) -> None:
        """Close the port (the iterator ends)."""
        self._closed = True
        try:
            self._serial.close()
        except Exception:  # noqa: BLE001 - closing a vanished device must not fail
            pass

    def __enter__(self) -> SerialSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[tuple[RawSerial, list[Event]]]:
        import serial

        last_data = self.now()
        while not self._closed and not self._stop:
            self._serve_requests()
            while self._tx:
                yield self._tx.popleft()
            for data in self._link.poll(self.now()):
                self._write(data)
                yield RawSerial(self.now(), data, "tx", self.protocol), []
            if self._constants_sent:
                for seq in [q for q in self._constants_sent if q in self._link.failed]:
                    del self._constants_sent[seq]  # never acknowledged: the record stays as it was
            try:
                waiting = self._serial.in_waiting
                data = self._serial.read(max(1, min(waiting, 65536)))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._closed:
                    self.ended = f"port closed: {exc}"
                    log.info("serial port %s closed: %s", self.port, exc)
                return
            t = self.now()
            if not data:
                if self._idle_timeout_s is not None and t - last_data > self._idle_timeout_s:
                    self.ended = "idle"
                    return
                continue
            last_data = t
            self.bytes_read += len(data)
            raw = RawSerial(t, bytes(data), "rx", self.protocol)
            events = self.converter.feed(raw.data, t)
            for robot, ack in self.converter.acks:
                if self._link.on_ack(robot, ack):
                    written = self._constants_sent.pop(ack.acked_seq, None)
                    if written is not None and ack.status == v2.AckStatus.OK:
                        self.converter.on_constants_written(*written)
            self.converter.acks.clear()
            watching = self._dump_watchers
            for frame, msg in self.converter.dump_replies:
                for w in watching:
                    w.on_frame(frame, msg)
            self.converter.dump_replies.clear()
            yield raw, events


def load_registry(path: str | Path) -> RunConfig:
    """Read a robots TOML file into a RunConfig (source "serial").

    Format::

        [[robots]]
        id = 2              # radio node id (2..254)
        beacon_hz = 1000    # IR beacon frequency
        bin = 0             # optional: default (beacon_hz - 1000) / 200
        range_a = 0.32      # optional power law magnitude = range_a * d_m ** range_b ...
        range_b = -1.93
        # ... or the firmware's constants: sensor_calib1 = 3160.9 (A, cm), sensor_calib2 = -0.5175 (1/B)
        wheel_base_m = 0.11

        [[landmarks]]       # optional anchors
        id = 100
        x_m = 0.0
        y_m = 0.0
    """
    p = Path(path)
    doc = read_toml(p, "robot registry")
    for key in ("robots", "landmarks"):
        items = doc.get(key, [])
        if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
            raise ConfigError(
                f"robot registry {p}: {key} must be an array of tables ([[{key}]]), "
                f"got {type(items).__name__ if not isinstance(items, list) else 'an array of values'}"
            )
    robots = []
    for i, r in enumerate(doc.get("robots", [])):
        where = f"{p}: robots[{i}]"
        if "id" not in r:
            raise ConfigError(f"{where} has no id")
        rid = r["id"]
        if not isinstance(rid, int) or not 2 <= rid <= 254:
            raise ConfigError(f"{where}: id {rid!r} must be a radio node id 2..254 (0 = broadcast, 1 = gateway)")
        hz = r.get("beacon_hz")
        if hz is not None and not (isinstance(hz, (int, float)) and 733 <= hz <= 20000):
            raise ConfigError(f"{where}: beacon_hz {hz!r} outside 733..20000 Hz (the beacon timer cannot go lower)")
        b = r.get("bin", None if hz is None else int(round((hz - 1000) / 200)))
        if b is not None and (not isinstance(b, int) or b < 0):
            raise ConfigError(f"{where}: bin {b!r} must be a channel index >= 0")
        a = number(r.get("range_a", 0.0), f"{where}: range_a", error=ConfigError)
        expo = number(r.get("range_b", -2.0), f"{where}: range_b", error=ConfigError)
        if "sensor_calib1" in r:
            c2 = number(r.get("sensor_calib2", 0.0), f"{where}: sensor_calib2", error=ConfigError)
            if c2 == 0.0:
                raise ConfigError(f"{where}: sensor_calib2 (1/B) must be nonzero")
            expo = 1.0 / c2
            a = power_law_cm_to_m(positive(r["sensor_calib1"], f"{where}: sensor_calib1", error=ConfigError), expo)
        wb = positive(r.get("wheel_base_m", 0.11), f"{where}: wheel_base_m", 100.0, error=ConfigError)
        robots.append(
            RobotInfo(
                id=rid, beacon_hz=None if hz is None else float(hz), bin=b, range_a=a, range_b=expo, wheel_base_m=wb
            )
        )
    if not robots:
        raise ConfigError(f"robot registry {p} lists no [[robots]]")
    landmarks = []
    for i, lm in enumerate(doc.get("landmarks", [])):
        try:
            where = f"{p}: landmarks[{i}]"
            landmarks.append(
                Landmark(
                    int(lm["id"]),
                    number(lm["x_m"], f"{where}: x_m", error=ConfigError),
                    number(lm["y_m"], f"{where}: y_m", error=ConfigError),
                    positive(lm.get("sigma_m", 1e-3), f"{where}: sigma_m", error=ConfigError),
                )
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{p}: landmarks[{i}] is invalid: {exc}") from None
    params: dict = {"registry": str(p)}
    fed_by = doc.get("run")
    if fed_by is not None:  # the run a simulator's pty gateway plays (write_registry with the run's identity)
        if not isinstance(fed_by, dict):
            raise ConfigError(f"robot registry {p}: run must be a table ([run])")
        ident = {}
        for key, kinds in (("source", (str,)), ("scenario", (str,)), ("seed", (int,)), ("duration_s", (int, float))):
            if key in fed_by:
                if not isinstance(fed_by[key], kinds) or isinstance(fed_by[key], bool):
                    raise ConfigError(
                        f"robot registry {p}: run.{key} has the wrong type ({type(fed_by[key]).__name__})"
                    )
                ident[key] = fed_by[key]
        params["fed_by"] = ident
    return RunConfig(robots=tuple(robots), landmarks=tuple(landmarks), source="serial", params=params)


def write_registry(config: RunConfig, path: str | Path) -> None:
    """Write the robots (and landmarks) of ``config`` as a registry TOML that :func:`load_registry` reads."""
    lines = [f"# robot registry written by swarm_fg from a {config.source} run", ""]
    for r in config.robots:
        lines.append("[[robots]]")
        lines.append(f"id = {r.id}")
        if r.beacon_hz is not None:
            lines.append(f"beacon_hz = {r.beacon_hz!r}")
        if r.bin is not None:
            lines.append(f"bin = {r.bin}")
        lines.append(f"range_a = {r.range_a!r}")
        lines.append(f"range_b = {r.range_b!r}")
        lines.append(f"wheel_base_m = {r.wheel_base_m!r}")
        lines.append("")
    for lm in config.landmarks:
        lines += [
            "[[landmarks]]",
            f"id = {lm.id}",
            f"x_m = {lm.x_m!r}",
            f"y_m = {lm.y_m!r}",
            f"sigma_m = {lm.sigma_m!r}",
            "",
        ]
    if config.source not in ("serial", "unknown"):
        # the run's identity: a session tracked with this registry (track --port) stores it as
        # params["fed_by"], so compare can score that session against this run
        lines += ["[run]", f"source = {json.dumps(config.source)}"]
        if config.scenario is not None:
            lines.append(f"scenario = {json.dumps(str(config.scenario))}")
        if config.seed is not None:
            lines.append(f"seed = {int(config.seed)}")
        if config.duration_s is not None:
            lines.append(f"duration_s = {float(config.duration_s)!r}")
        lines.append("")

    write_file(path, "\n".join(lines), "registry")
