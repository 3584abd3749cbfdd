"""Virtual gateway: the bytes a real radio gateway would put on USB for a simulated run.

(Just over 500 lines for a reason: one job, the gateway's side of the wire -- encoding and the
pty that plays it and answers the host -- which share the framing state.)

:func:`encode_run` turns a run's events into :class:`~swarm_fg.core.events.RawSerial` chunks in
either protocol; :class:`PtyGateway` plays them on a pseudo-terminal in real time (or faster),
so ``swarm-fg track --port /dev/pts/N`` cannot tell it from hardware. It also answers what the
host writes: DUMP replies (both protocols) and v2 ACKs. The run itself is precomputed, so
DRIVE/AUTO sent by the host do not change it (open-loop playback).

What is encoded (robots -> host, ``rx``):

* **legacy**: at the first event time every robot's DUMP reply (as if the host had scanned),
  then every Scan as the two target-list packets (up to 10 slots: range in cm as float,
  direction in integer clockwise degrees, bin). Odometry is not sent (legacy robots do not
  report it; the host derives it from its commands, see ``protocol.stream``).
* **v2**: per robot at the first event time a HEARTBEAT and its CONFIG, then a HEARTBEAT every
  second, an ODOMETRY report whenever the wheel speeds change and at least every 0.1 s
  (executed step rates, cumulative step counts), a SCAN per Scan (per-detection sample
  times, quality, magnitude), and an ACK (and for DUMP a CONFIG) per Command. Each robot
  has its own clock: microseconds since a boot ``4290 s + 1.7 s * index`` before the run
  (so every robot's u32 clock wraps a few seconds in: wrap handling is always exercised).

With ``include_tx=True`` the host's Command events are added as ``tx`` chunks (what the host
wrote). Ground truth never crosses the link.
"""

from __future__ import annotations

import logging
import math
import os
import select
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass

from ..core.atomic import write_file
from ..core.convert import (
    FIRMWARE_MAX_SPEED_UNITS,
    bearing_to_firmware_direction,
    m_to_cm,
    power_law_m_to_cm,
    twist_to_wheel_speeds,
    wheel_mps_to_step_rate,
)
from ..core.errors import ProtocolError
from ..core.events import Command, Event, Odometry, RawSerial, RunConfig, Scan
from ..protocol import legacy, v2
from ..protocol.cobs import decode as _cobs_decode
from ..protocol.commands import CommandEncoder, check_protocol, command_from_legacy, command_from_v2
from ..protocol.legacy import EepromData, LegacyTarget
from ..protocol.stream import GATEWAY_BYTES
from .hardware import SAMPLE_PERIOD_S, SAMPLES_PER_HALF_SWEEP

__all__ = ["encode_run", "write_raw", "robot_eeprom", "PtyGateway", "ODOMETRY_PERIOD_S", "HEARTBEAT_PERIOD_S"]

log = logging.getLogger(__name__)

ODOMETRY_PERIOD_S = 0.1
HEARTBEAT_PERIOD_S = 1.0
_BOOT_BASE_S = 4290.0
_BOOT_STEP_S = 1.7


def robot_eeprom(config: RunConfig, robot: int) -> EepromData:
    """The EEPROM_DATA a robot of this run would DUMP: id, beacon, calibration, behaviour constants.

    The calibration goes in as the firmware's (A_cm, 1/B) when the registry has a power law;
    behaviour constants come from ``config.params["behaviour"]`` (the simulator's), else
    the firmware defaults.
    """
    info = config.robot(robot)
    b = dict(config.params.get("behaviour", {}) or {})
    d = EepromData()
    calib1, calib2 = (
        (power_law_m_to_cm(info.range_a, info.range_b), 1.0 / info.range_b)
        if info.range_a > 0 and info.range_b != 0
        else (1.0, 1.0)
    )
    return EepromData(
        node_id=robot,
        verbose=True,
        target_separation_cm=int(round(b.get("target_separation_cm", d.target_separation_cm))),
        attraction=float(b.get("attraction", d.attraction)),
        repulsion=float(b.get("repulsion", d.repulsion)),
        sensor_calib1=float(calib1),
        sensor_calib2=float(calib2),
        angular_velocity_const=int(round(b.get("angular_velocity_const", d.angular_velocity_const))),
        linear_velocity_const=int(round(b.get("linear_velocity_const", d.linear_velocity_const))),
        freq_hz=int(round(info.beacon_hz)) if info.beacon_hz else d.freq_hz,
    )


def _check_ids(config: RunConfig) -> None:
    bad = [r for r in config.robot_ids if not 2 <= r <= 254]
    if bad:
        raise ProtocolError(f"robot ids {bad} cannot be radio addresses (0 = broadcast, 1 = gateway; use 2..254)")


def _bin_of(config: RunConfig, det_bin: int | None, target: int | None) -> int | None:
    if det_bin is not None:
        return det_bin
    if target is not None and target in config.robot_ids:
        return config.robot(target).bin
    return None


def _legacy_targets(config: RunConfig, scan: Scan) -> list[LegacyTarget]:
    out = []
    for d in scan.detections:
        b = _bin_of(config, d.bin, d.target)
        if b is None:
            continue
        out.append(LegacyTarget(float(m_to_cm(d.range_m)), bearing_to_firmware_direction(d.bearing_rad), int(b)))
    if len(out) > legacy.MAX_TARGETS:
        log.debug(
            "scan of robot %d has %d detections; the legacy list keeps %d", scan.robot, len(out), legacy.MAX_TARGETS
        )
    return out[: legacy.MAX_TARGETS]


@dataclass
class _RobotState:
    index: int
    seq: int = 0
    last_odo_t: float = -math.inf
    last_rates: tuple[int, int] | None = None
    speeds_t: float | None = None
    v_rl: tuple[float, float] = (0.0, 0.0)  # current wheel speeds, m/s (right, left)
    steps: tuple[float, float] = (0.0, 0.0)
    auto: bool = False
    next_hb: float = 0.0
    sweep_id: int = 0

    def t_us(self, t: float) -> int:
        return int(round((t + _BOOT_BASE_S + _BOOT_STEP_S * self.index) * 1e6)) & 0xFFFFFFFF

    def next_seq(self) -> int:
        s = self.seq
        self.seq = (self.seq + 1) & 0xFFFF
        return s

    def advance(self, t: float) -> None:
        if self.speeds_t is not None and t > self.speeds_t:
            dt = t - self.speeds_t
            self.steps = (
                self.steps[0] + wheel_mps_to_step_rate(self.v_rl[0]) * dt,
                self.steps[1] + wheel_mps_to_step_rate(self.v_rl[1]) * dt,
            )
        self.speeds_t = t


class _V2Robots:
    """Frame factory for the v2 side of all robots of one run."""

    def __init__(self, config: RunConfig) -> None:
        self.config = config
        self.state = {r: _RobotState(i) for i, r in enumerate(config.robot_ids)}

    def frame(self, robot: int, msg: v2.Message, t: float, src: int | None = None) -> bytes:
        """``msg`` from ``robot`` (its frame counter and clock), sent from address ``src`` (default its id)."""
        st = self.state[robot]
        return v2.encode_message(msg, robot if src is None else src, v2.HOST_ID, st.next_seq(), st.t_us(t))

    def reframe(self, data: bytes) -> bytes:
        """Re-send encoded frame(s) with the robots' next live sequence numbers (same times, payloads)."""
        out = bytearray()
        for part in data.split(b"\x00"):
            raw = _cobs_decode(part) if part else None
            f = v2.parse_frame(raw) if raw is not None else None
            if f is None or f.src not in self.state:
                if part:
                    out += b"\x00" + part + b"\x00"
                continue
            out += v2.encode_frame(f.type, f.src, f.dst, self.state[f.src].next_seq(), f.t_us, f.payload)
        return bytes(out)

    def heartbeat(self, robot: int, t: float) -> bytes:
        return self.frame(robot, v2.Heartbeat(auto=self.state[robot].auto), t)

    def config_frame(self, robot: int, t: float, eeprom: EepromData | None = None) -> bytes:
        return self.frame(robot, v2.Config(eeprom or robot_eeprom(self.config, robot)), t)

    def odometry(self, o: Odometry) -> bytes | None:
        st = self.state[o.robot]
        if o.v_left_mps is not None and o.v_right_mps is not None:
            vl, vr = o.v_left_mps, o.v_right_mps
        else:
            vl, vr = twist_to_wheel_speeds(o.v_mps, o.omega_radps, self.config.robot(o.robot).wheel_base_m)
        st.advance(o.t)
        st.v_rl = (vr, vl)
        rates = (_usps(wheel_mps_to_step_rate(vr)), _usps(wheel_mps_to_step_rate(vl)))
        if rates == st.last_rates and o.t - st.last_odo_t < ODOMETRY_PERIOD_S - 1e-9:
            return None
        st.last_rates = rates
        st.last_odo_t = o.t
        msg = v2.OdometryReport(int(round(st.steps[0])), int(round(st.steps[1])), rates[0], rates[1])
        return self.frame(o.robot, msg, o.t)

    def _forward(self, robot: int, t_start: float, sweep_id: int) -> bool:
        """Whether the half-sweep starting at ``t_start`` (s) ran forward: the simulator's robots
        alternate from their boot (sample 0 at ``params["sweep_phase_s"]``), forward first; a
        run without the phases alternates from its first reported sweep."""
        phase = (self.config.params.get("sweep_phase_s") or {}).get(str(robot))
        if phase is None:
            return sweep_id % 2 == 0
        k0 = int(round((t_start - float(phase)) / SAMPLE_PERIOD_S))
        return (k0 // SAMPLES_PER_HALF_SWEEP) % 2 == 0

    def scan(self, s: Scan) -> bytes:
        """SCAN frame(s) of one Scan: more than 16 detections go out as fragments of one sweep."""
        st = self.state[s.robot]
        times = [d.t for d in s.detections]
        start = s.t_start if s.t_start is not None else (min(times) if times else s.t)
        if times:
            start = min(start, min(times))
        dets = []
        for d in s.detections:
            b = _bin_of(self.config, d.bin, d.target)
            dets.append(
                v2.V2Detection(
                    dt_us=int(round((d.t - start) * 1e6)),
                    range_mm=max(1, min(65535, int(round(d.range_m * 1000)))),
                    direction_cdeg=int(round(-math.degrees(d.bearing_rad) * 100)) % 36000,
                    bin=255 if b is None else int(b),
                    quality=255 if d.quality is None else max(0, min(255, int(round(d.quality * 255)))),
                    magnitude=float(d.magnitude) if d.magnitude is not None else 0.0,
                )
            )
        k = v2.MAX_DETECTIONS
        parts = [tuple(dets[i : i + k]) for i in range(0, len(dets), k)] or [()]
        forward = self._forward(s.robot, start, st.sweep_id)
        frames = [
            self.frame(s.robot, v2.ScanReport(st.sweep_id, st.t_us(start), forward, part, i + 1 < len(parts)), s.t)
            for i, part in enumerate(parts)
        ]
        st.sweep_id = (st.sweep_id + 1) & 0xFFFF
        return b"".join(frames)


def encode_run(
    config: RunConfig, events: Sequence[Event], protocol: str, latency_s: float = 0.0, include_tx: bool = False
) -> list[RawSerial]:
    """Bytes a gateway would emit for ``events`` (time-ordered), one RawSerial per frame.

    ``latency_s`` delays every rx chunk (radio + USB); ``include_tx`` adds the host's commands
    as ``tx`` chunks. Returns chunks sorted by time (stable). ProtocolError if a robot id is
    not a valid radio address (2..254).
    """
    check_protocol(protocol)
    _check_ids(config)
    events = list(events)
    t0 = min((e.t for e in events), default=0.0)
    t_last = max((e.t for e in events), default=0.0)
    out: list[tuple[float, int, RawSerial]] = []
    n = 0

    def emit(t: float, data: bytes, direction: str = "rx") -> None:
        nonlocal n
        t_out = t + latency_s if direction == "rx" else t
        out.append((t_out, n, RawSerial(t_out, data, direction, protocol)))
        n += 1

    host = CommandEncoder(protocol)
    if protocol == "legacy":
        if include_tx:
            emit(t0, legacy.encode_dump(legacy.BROADCAST_ID), "tx")
        for r in config.robot_ids:
            emit(t0, legacy.encode_reply(r, legacy.Cmd.DUMP, robot_eeprom(config, r).pack()))
        for e in events:
            if isinstance(e, Scan) and e.robot in config.robot_ids:
                for frame in legacy.encode_target_list(e.robot, _legacy_targets(config, e)):
                    emit(e.t, frame)
            elif isinstance(e, Command):
                data, _ = host.encode(
                    _sendable(e), robot_eeprom(config, e.robot) if e.name == "set_consts" else None, e.t
                )
                if include_tx:
                    emit(e.t, data, "tx")
                if e.name == "dump":
                    for r in config.robot_ids if e.robot == 0 else (e.robot,):
                        emit(e.t, legacy.encode_reply(r, legacy.Cmd.DUMP, robot_eeprom(config, r).pack()))
        return [r for _, _, r in sorted(out, key=lambda x: (x[0], x[1]))]

    robots = _V2Robots(config)
    for r in config.robot_ids:
        emit(t0, robots.heartbeat(r, t0))
        emit(t0, robots.config_frame(r, t0))
        robots.state[r].next_hb = t0 + HEARTBEAT_PERIOD_S

    def heartbeats_until(t: float) -> None:
        for r, st in robots.state.items():
            while st.next_hb <= t and st.next_hb <= t_last:
                emit(st.next_hb, robots.heartbeat(r, st.next_hb))
                st.next_hb += HEARTBEAT_PERIOD_S

    for e in events:
        heartbeats_until(e.t)
        if isinstance(e, Odometry) and e.robot in robots.state:
            f = robots.odometry(e)
            if f is not None:
                emit(e.t, f)
        elif isinstance(e, Scan) and e.robot in robots.state:
            emit(e.t, robots.scan(e))
        elif isinstance(e, Command):
            data, seq = host.encode(
                _sendable(e), robot_eeprom(config, e.robot) if e.name == "set_consts" else None, e.t
            )
            if include_tx:
                emit(e.t, data, "tx")
            for r in config.robot_ids if e.robot == 0 else (e.robot,):
                if r not in robots.state:
                    continue
                if e.name == "auto":
                    robots.state[r].auto = True
                elif e.name in ("drive", "stop"):
                    robots.state[r].auto = False
                if e.name == "dump":
                    emit(e.t, robots.config_frame(r, e.t))
                emit(e.t, robots.frame(r, v2.Ack(int(seq or 0), _cmd_byte(e.name)), e.t))
    heartbeats_until(t_last)
    return [r for _, _, r in sorted(out, key=lambda x: (x[0], x[1]))]


def _sendable(c: Command) -> Command:
    """Clamp what the simulator commanded to what the firmware accepts (|s| <= 1024)."""
    if c.name != "drive":
        return c
    lim = FIRMWARE_MAX_SPEED_UNITS
    r = max(-lim, min(lim, int(c.right_speed)))
    lft = max(-lim, min(lim, int(c.left_speed)))
    return Command(c.t, c.robot, c.name, r, lft)


def _usps(steps_per_s: float) -> int:
    """Step rate -> the ODOMETRY field (micro-steps/s), saturated to int32."""
    return max(-(2**31), min(2**31 - 1, int(round(steps_per_s * 1e6))))


def _cmd_byte(name: str) -> int:
    return int(
        {
            "drive": legacy.Cmd.DRIVE,
            "stop": legacy.Cmd.STOP,
            "auto": legacy.Cmd.AUTO,
            "dump": legacy.Cmd.DUMP,
            "set_consts": legacy.Cmd.SET_CONSTS,
        }[name]
    )


def write_raw(path: str, raws: Sequence[RawSerial]) -> int:
    """Write the ``rx`` bytes of ``raws`` (what the host reads from the gateway) to ``path``; returns the byte count."""
    data = b"".join(r.data for r in raws if r.direction == "rx")
    write_file(path, data, GATEWAY_BYTES)
    return len(data)


class PtyGateway:
    """A pseudo-terminal that speaks a gateway protocol, playing a simulated run.

    ``device_path`` is the slave side (open it like a serial port). ``start()`` plays the
    rx chunks at their times (``speed`` x real time; ``speed <= 0`` = as fast as the reader
    takes them), answering host commands meanwhile. With ``wait_for_reader`` (default)
    playback begins only once a reader has opened and configured the port (pyserial does) or
    written to it, so a tracker started after the simulator misses nothing;
    ``join()`` waits for the end of playback; ``close()`` stops and closes the master, which
    the reader sees as the device going away. The robots' clocks, rates and sweep timing
    are simulation time: at ``speed != 1`` the host sees a time-warped run (fine for testing
    the link and live == replay, not for judging estimates).
    """

    def __init__(
        self,
        config: RunConfig,
        events: Sequence[Event],
        protocol: str,
        speed: float = 1.0,
        wait_for_reader: bool = True,
    ) -> None:
        import termios

        self.config = config
        self.wait_for_reader = wait_for_reader
        self.protocol = check_protocol(protocol)
        self.speed = speed
        self.chunks = encode_run(config, events, protocol)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.device_path = os.ttyname(self._slave)
        self._termios0 = termios.tcgetattr(self._master)
        os.set_blocking(self._master, False)
        self._stop = threading.Event()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._replies: list[bytes] = []
        self._cmd_legacy = legacy.LegacyCommandDecoder()
        self._cmd_v2 = v2.V2Decoder()
        self._v2_robots = _V2Robots(config)
        #: EEPROM constants a SET_CONSTS from the host wrote, by robot (a later DUMP answers with them)
        self.eeprom_written: dict[int, EepromData] = {}
        self._t_wall0: float | None = None  # wall time playback began (None: not yet)
        self._t_run0 = self.chunks[0].t if self.chunks else 0.0
        #: Command events decoded from what the host wrote
        self.commands_received: list[Command] = []
        self.bytes_written = 0

    # -------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Begin playback in a background thread."""
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="PtyGateway", daemon=True)
        self._thread.start()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for playback to finish; True if it did."""
        return self._done.wait(timeout)

    def close(self) -> None:
        """Stop playback and close the pseudo-terminal."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = -1

    def __enter__(self) -> PtyGateway:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -------------------------------------------------------------- internals
    def _run_time(self) -> float:
        # before playback the robots' clocks stand at the run's start: an answer to an early host
        # command is stamped there, not ahead of the frames that follow it
        if self._t_wall0 is None:
            return self._t_run0
        if self.speed <= 0:
            return math.inf
        return self._t_run0 + (time.monotonic() - self._t_wall0) * self.speed

    def _write(self, data: bytes) -> bool:
        view = memoryview(data)
        while view and not self._stop.is_set():
            try:
                k = os.write(self._master, view)
                view = view[k:]
                self.bytes_written += k
            except BlockingIOError:
                self._poll_host(0.01)
            except OSError:
                return False
        return not view

    def _flush_replies(self) -> bool:
        while self._replies:
            if not self._write(self._replies.pop(0)):
                return False
        return True

    def _poll_host(self, timeout: float) -> None:
        try:
            r, _, _ = select.select([self._master], [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return
        if not r:
            return
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, OSError):
            return
        if data:
            self._replies.extend(self._answer(data))

    def _answer(self, data: bytes) -> list[bytes]:
        t = max(self._t_run0, min(self._run_time(), self.chunks[-1].t if self.chunks else 0.0))
        out = []
        if self.protocol == "legacy":
            for f in self._cmd_legacy.feed(data):
                c = command_from_legacy(f, t)
                if c is not None:
                    self.commands_received.append(c)
                if f.cmd == legacy.Cmd.SET_CONSTS:
                    self._written(f.target, f.args)
                if f.cmd == legacy.Cmd.DUMP:
                    for r in self.config.robot_ids if f.target == 0 else (f.target,):
                        if r in self.config.robot_ids:
                            out.append(legacy.encode_reply(r, legacy.Cmd.DUMP, self._eeprom(r).pack()))
            return out
        for f in self._cmd_v2.feed(data):
            msg = v2.parse_message(f)
            if not isinstance(msg, v2.CommandMsg):
                continue
            c = command_from_v2(msg, f.dst, t)
            if c is not None and not f.duplicate:
                self.commands_received.append(c)
            if msg.cmd == legacy.Cmd.SET_CONSTS:
                self._written(f.dst, msg.args)
            for r in self.config.robot_ids if f.dst == 0 else (f.dst,):
                if r not in self.config.robot_ids:
                    continue
                status = v2.AckStatus.OK if c is not None else v2.AckStatus.UNSUPPORTED
                if msg.cmd == legacy.Cmd.DUMP and not f.duplicate:  # as the firmware: CONFIG, then the ACK
                    out.append(self._v2_robots.config_frame(r, t, self._eeprom(r)))
                # as the firmware: a SET_CONSTS with a new NodeID is ACKed from the new address (the
                # simulated robot itself keeps its id: the run's frames are recorded under it)
                renamed = msg.cmd == legacy.Cmd.SET_CONSTS and len(msg.args) == EepromData.SIZE and c is not None
                src = EepromData.unpack(msg.args).node_id if renamed else None
                out.append(self._v2_robots.frame(r, v2.Ack(f.seq, msg.cmd, status), t, src=src))
        return out

    def _written(self, robot: int, payload: bytes) -> None:
        """A SET_CONSTS to ``robot`` (one of this run's) with ``payload``: its constants from now on."""
        if robot in self.config.robot_ids and len(payload) == EepromData.SIZE:
            self.eeprom_written[robot] = EepromData.unpack(payload)

    def _eeprom(self, robot: int) -> EepromData:
        """What ``robot`` answers a DUMP with: the constants last written to it, else the run's."""
        return self.eeprom_written.get(robot) or robot_eeprom(self.config, robot)

    def reader_connected(self) -> bool:
        """True once a reader configured the port (pyserial's open sets the line settings) or wrote to it."""
        import termios

        try:
            return (
                bool(self.commands_received) or self._replies != [] or termios.tcgetattr(self._master) != self._termios0
            )
        except (OSError, termios.error):
            return False

    def _run(self) -> None:
        while self.wait_for_reader and not self._stop.is_set() and not self.reader_connected():
            self._poll_host(0.05)
        self._t_wall0 = time.monotonic()
        try:
            for chunk in self.chunks:
                while not self._stop.is_set():
                    wait = (chunk.t - self._run_time()) / self.speed if self.speed > 0 else 0.0
                    if wait <= 0:
                        break
                    self._poll_host(min(wait, 0.05))
                    if not self._flush_replies():
                        return
                if self._stop.is_set():
                    return
                data = self._v2_robots.reframe(chunk.data) if self.protocol == "v2" else chunk.data
                if not self._write(data):
                    return
                self._poll_host(0.0)
                if not self._flush_replies():
                    return
        finally:
            self._done.set()
        while not self._stop.is_set():  # keep answering the host until closed
            self._poll_host(0.05)
            if not self._flush_replies():
                return
