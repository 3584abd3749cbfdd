"""Gateway bytes -> SI events: decode either protocol and convert with the run's registry.

:class:`StreamConverter` is the one object live tracking, log re-decoding and the tests use:
``feed(bytes, t_host)`` returns :class:`~swarm_fg.core.events.Scan` and
:class:`~swarm_fg.core.events.Odometry` events; ``on_command(command)`` tells it what the host sent.

**Legacy** robots report no odometry. It is derived here from the commands the host sent
(until the host commands a robot, it is taken as stopped, as the firmware boots, its samples
``presumed`` (mildly inflated noise: it may still run an earlier program), and, with
``legacy_start_blind``, *blind* instead, see :mod:`swarm_fg.protocol.motion`):
DRIVE sets both wheel speeds (executed speeds after the stepper quantisation); AUTO stops the
robot and, from its next target list on, the robot's own behaviour is emulated on that list
with its DUMPed constants (``models.behaviour.attraction_repulsion``, firmware clipping,
truncation and speed quantisation), as the original controller did; without DUMPed constants
it is emulated with the firmware defaults and, unless ``legacy_auto_defaults`` states that the
robots run them, its odometry is blind until the constants arrive. Target lists carry no
sample times; :mod:`swarm_fg.protocol.servo_sweep` estimates them from the sweep timing. The
firmware's "magnitude" holds cm after ``magToCm``; if a robot's DUMP shows the identity
calibration (1, 1) and the registry has a power law for it, the value is a raw magnitude and
is converted with the registry's calibration instead.

**v2** robots report executed step rates and counts, per-detection sample times and robot
timestamps, mapped to host seconds by one :class:`~swarm_fg.protocol.v2.ClockSync` per robot.
Odometry takes effect at the robot time of its report; a Scan is stamped with the robot time
of the sweep's end, its detections with their own sample times.

Target identity comes from the beacon bin: a bin used by exactly one registry robot gives
that robot; a reused or unknown bin leaves ``target=None`` (``bin`` kept).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import deque
from typing import Any

from ..core.atomic import FileKind
from ..core.convert import (
    cm_to_m,
    firmware_direction_to_bearing,
    magnitude_to_range_m,
    speed_units_to_wheel_mps,
    step_rate_to_wheel_mps,
)
from ..core.events import Command, Detection, Event, Odometry, RawSerial, RunConfig, Scan
from ..models.behaviour import BehaviourConstants, attraction_repulsion
from . import legacy, v2
from .commands import check_protocol, command_from_legacy, command_from_v2
from .legacy import EepromData
from .motion import AUTO_WITHOUT_CONSTANTS, NOT_COMMANDED, MotionKnowledge
from .servo_sweep import SAMPLE_PERIOD_S, SAMPLES_PER_HALF_SWEEP, SweepTracker, sample_time

__all__ = ["StreamConverter", "behaviour_constants", "GATEWAY_BYTES"]

log = logging.getLogger(__name__)


def _gateway_bytes(head: bytes, tail: bytes) -> bool:
    """Gateway bytes (``simulate --raw-out``): frames of either protocol from the first byte, nothing skipped."""
    for dec in (v2.V2Decoder(), legacy.LegacyDecoder()):
        frames = dec.feed(head)
        if frames and not dec.stats.get("bytes_skipped", 0) and not dec.stats.get("crc_errors", 0):
            return True
    return False


#: the output kind of a gateway byte stream, for :mod:`swarm_fg.core.atomic` (which existing files it may replace)
GATEWAY_BYTES = FileKind("a gateway byte stream", _gateway_bytes)

#: tolerated disagreement between reported step counts and the integral of reported rates
_COUNT_TOLERANCE_STEPS = 3
#: smallest step between two emitted events, s (keeps the stream strictly time-ordered)
_NUDGE_S = 1e-9
#: latest plausible v2 detection time after its sweep's start, s: a half-sweep is 90 samples (1.04 s); the servo waits
#: for the FFT, so allow three. A later one is a corrupt time (the wrapped u32 of an older firmware's 270-deg row).
MAX_DETECTION_DT_S = 3.0 * SAMPLES_PER_HALF_SWEEP * SAMPLE_PERIOD_S


def behaviour_constants(e: EepromData) -> BehaviourConstants:
    """The attraction/repulsion constants stored in a robot's EEPROM_DATA."""
    return BehaviourConstants(
        target_separation_cm=float(e.target_separation_cm),
        attraction=float(e.attraction),
        repulsion=float(e.repulsion),
        angular_velocity_const=float(e.angular_velocity_const),
        linear_velocity_const=float(e.linear_velocity_const),
    )


class StreamConverter:
    """Decode gateway bytes of one protocol and convert them into SI events.

    ``config`` is the robot registry (ids = radio node ids, bins, calibration, wheel base).
    Frames from robots not in it are counted (``unknown_robots``) and dropped.
    ``legacy_start_blind``: a legacy robot this converter has not seen commanded is blind (its
    motion unknown) until its first DRIVE or STOP; ``legacy_auto_defaults``: a robot in AUTO
    without DUMPed constants runs the firmware defaults (its emulated motion is known).
    """

    def __init__(
        self,
        config: RunConfig,
        protocol: str,
        legacy_first_sweep_forward: bool = True,
        legacy_latency_s: float = 0.010,
        clock_window: int = 64,
        legacy_assume_stopped: bool = True,
        legacy_start_blind: bool = False,
        legacy_auto_defaults: bool = False,
    ) -> None:
        self.config = config
        self.protocol = check_protocol(protocol)
        self._ids = set(config.robot_ids)
        self._legacy = legacy.LegacyDecoder() if protocol == "legacy" else None
        self._legacy_cmds = legacy.LegacyCommandDecoder()
        self._v2 = v2.V2Decoder() if protocol == "v2" else None
        self._v2_tx = v2.V2Decoder()
        self._sweeps = SweepTracker(legacy_first_sweep_forward)
        self._latency_s = legacy_latency_s
        self._clock_window = clock_window
        self._clocks: dict[int, v2.ClockSync] = {}
        self._auto: dict[int, bool] = {}
        self._last_odo: dict[int, tuple[float, int, int, int, int]] = {}
        self._last_t: dict[int, float] = {}
        #: EEPROM_DATA learned from DUMP replies / CONFIG frames, by robot id
        self.eeprom: dict[int, EepromData] = {}
        #: ACKs received (v2), as (robot, Ack), for the transport's CommandLink; drained by the caller
        self.acks: deque[tuple[int, v2.Ack]] = deque(maxlen=256)
        #: v2 CONFIG and ACK frames with their messages, for a DUMP's answer (protocol.commands.DumpAnswers)
        self.dump_replies: deque[tuple[v2.Frame, v2.Ack | v2.Config]] = deque(maxlen=256)
        self._warned: set[tuple[str, int]] = set()
        self._watermark = -math.inf
        self._assume_stopped = legacy_assume_stopped
        self._moving_known: set[int] = set()
        self._start_blind = legacy_start_blind
        #: legacy robots taken as stopped that no DRIVE, STOP or AUTO has reached yet
        self._presumed: set[int] = set()
        self._auto_defaults = legacy_auto_defaults
        #: which legacy robots' motion the host cannot know, and since when
        self.motion = MotionKnowledge()
        #: legacy robots in manual mode: the (right, left) speed units of their last DRIVE (or the boot's 0, 0)
        self._held: dict[int, tuple[int, int]] = {}
        self._c = {
            "scans": 0,
            "detections": 0,
            "odometry": 0,
            "unknown_robots": 0,
            "unknown_bins": 0,
            "dropped_detections": 0,
            "payload_errors": 0,
            "duplicates_dropped": 0,
            "odometry_count_mismatches": 0,
            "auto_without_consts": 0,
            "incomplete_scans": 0,
            "detections_bad_time": 0,
        }
        self._scan_frags: dict[int, v2.ScanReport] = {}

    # ------------------------------------------------------------------ public API
    @property
    def stats(self) -> dict[str, Any]:
        """Decoder counters (frames, crc_errors, bytes_skipped, sequence_gaps, resyncs, ...)
        merged with conversion counters (scans, detections, odometry, unknown_robots, ...)."""
        dec = self._legacy.stats if self._legacy is not None else self._v2.stats  # type: ignore[union-attr]
        out: dict[str, Any] = dict(dec)
        out.update(self._c)
        if self.protocol == "v2":
            out["clock_offsets_s"] = {r: c.offset_s for r, c in self._clocks.items()}
        else:
            # a scalar (space-separated ids, "" for none): status views pass scalars on
            out["blind_robots"] = " ".join(str(r) for r in self.motion.blind_robots())
        return out

    def feed(self, data: bytes, t_host: float) -> list[Event]:
        """Consume gateway -> host bytes that arrived at host time ``t_host`` (s)."""
        out: list[Event] = []
        if self._legacy is not None:
            for f in self._legacy.feed(data):
                out.extend(self._on_legacy(f, t_host))
        else:
            for f in self._v2.feed(data):  # type: ignore[union-attr]
                out.extend(self._on_v2(f, t_host))
        return self._ordered(out)

    def _ordered(self, events: list[Event]) -> list[Event]:
        """Make Odometry/Scan times strictly increasing across everything emitted.

        Robot times mapped to host seconds can come out a few ms behind an event already
        emitted (another robot's, or after the offset estimate improved). Estimators take a
        time-ordered stream, and a replay of the recorded events sorts them by time: nudging
        such an event to just after the last one keeps both orders identical.
        """
        out: list[Event] = []
        for e in events:
            if isinstance(e, (Odometry, Scan)):
                if e.t <= self._watermark:
                    e = dataclasses.replace(e, t=math.nextafter(self._watermark, math.inf) + _NUDGE_S)
                self._watermark = e.t
            out.append(e)
        return out

    def feed_raw(self, raw: RawSerial) -> list[Event]:
        """A recorded :class:`RawSerial`: ``rx`` bytes are decoded; ``tx`` bytes (host commands)
        are decoded as the gateway would and applied like :meth:`on_command` (the returned
        list then also holds the Command events)."""
        if raw.direction == "rx":
            return self.feed(raw.data, raw.t)
        out: list[Event] = []
        if self.protocol == "legacy":
            cmds = [command_from_legacy(f, raw.t) for f in self._legacy_cmds.feed(raw.data)]
        else:
            cmds = []
            for f in self._v2_tx.feed(raw.data):
                msg = v2.parse_message(f)
                if isinstance(msg, v2.CommandMsg) and not f.duplicate:
                    cmds.append(command_from_v2(msg, f.dst, raw.t))
        for c in cmds:
            if c is not None:
                out.append(c)
                out.extend(self.on_command(c))
        return out

    def on_command(self, command: Command) -> list[Event]:
        """Tell the converter the host sent ``command``; returns the Odometry it implies.

        Only legacy robots need this (v2 robots report what they execute). DRIVE sets the
        wheel speeds from ``command.t``; AUTO stops the robot and hands its motion to the
        emulated behaviour; STOP is ignored by the 2018 firmware, so the host sends DRIVE 0 0 and ``stop`` implies zero speeds.
        """
        if self.protocol != "legacy":
            return []
        robots = sorted(self._ids) if command.robot == legacy.BROADCAST_ID else [command.robot]
        out: list[Event] = []
        for r in robots:
            if r not in self._ids:
                self._count_unknown(r)
                continue
            if command.name in ("drive", "stop"):  # legacy stop is sent as DRIVE 0 0
                self._moving_known.add(r)
                self._presumed.discard(r)
                self.motion.set_known(r, command.t)
                self._auto[r] = False
                speeds = (command.right_speed, command.left_speed) if command.name == "drive" else (0, 0)
                self._held[r] = speeds
                out.append(self._wheel_odometry(command.t, r, *speeds))
            elif command.name == "auto":
                self._moving_known.add(r)
                self._presumed.discard(r)
                self._auto_knowledge(r, command.t, commanded=True)
                self._auto[r] = True
                self._held.pop(r, None)
                out.append(self._wheel_odometry(command.t, r, 0, 0))
        return self._ordered(out)

    def presumed_robots(self) -> frozenset[int]:
        """Legacy robots taken as stopped that no DRIVE, STOP or AUTO of this session has reached (and not blind)."""
        return frozenset(r for r in self._presumed if not self.motion.is_blind(r))

    def on_constants_written(self, robot: int, eeprom: EepromData) -> None:
        """Tell the converter the host wrote ``eeprom`` to ``robot`` (SET_CONSTS): the constants it
        holds for that robot from now on (its AUTO motion, its range calibration), as a later DUMP
        would report them (keyed by the robot's address at the time of writing)."""
        if robot in self._ids:
            self.eeprom[robot] = eeprom

    def mark_blind(self, robot: int, t: float, reason: str) -> bool:
        """Legacy: the host cannot know ``robot``'s motion from ``t`` (s) on (e.g. its detections say it
        moves while taken as stopped); it stays blind until the next DRIVE or STOP this converter is
        told of. Its next odometry sample (at its next sweep) is blind. Whether it was known before."""
        if self.protocol != "legacy" or robot not in self._ids or self.motion.is_blind(robot):
            return False
        self.motion.set_blind(robot, t, reason)
        return True

    # ------------------------------------------------------------------ helpers
    def _count_unknown(self, robot: int) -> None:
        self._c["unknown_robots"] += 1
        if ("robot", robot) not in self._warned:
            self._warned.add(("robot", robot))
            log.warning("frames from robot %d, which is not in the registry %s: dropped", robot, sorted(self._ids))

    def _target_of_bin(self, b: int) -> int | None:
        ids = self.config.robots_on_bin(b)
        if len(ids) == 1:
            return ids[0]
        if not ids:
            self._c["unknown_bins"] += 1
        return None

    def _auto_knowledge(self, robot: int, t: float, commanded: bool) -> None:
        """A robot in AUTO: its motion is known with its constants (or the stated defaults), else blind.
        At a target list (not ``commanded``) only the lack of constants is cleared, not another reason."""
        if robot in self.eeprom or self._auto_defaults:
            if commanded or self.motion.reason(robot) == AUTO_WITHOUT_CONSTANTS:
                self.motion.set_known(robot, t)
        else:
            self.motion.set_blind(robot, t, AUTO_WITHOUT_CONSTANTS)

    def _wheel_odometry(self, t: float, robot: int, right_units: int, left_units: int) -> Odometry:
        self._c["odometry"] += 1
        wb = self.config.robot(robot).wheel_base_m
        return Odometry.from_wheels(
            t,
            robot,
            speed_units_to_wheel_mps(left_units),
            speed_units_to_wheel_mps(right_units),
            wb,
            self.motion.is_blind(robot),
            robot in self._presumed and not self.motion.is_blind(robot),
        )

    # ------------------------------------------------------------------ legacy
    def _on_legacy(self, f: Any, t_host: float) -> list[Event]:
        if isinstance(f, legacy.ReplyFrame):
            if f.cmd == legacy.Cmd.DUMP and len(f.payload) == EepromData.SIZE:
                e = EepromData.unpack(f.payload)
                # the reply's first byte is the NodeID it now has; key by the radio sender
                self.eeprom[f.sender] = e
            return []
        if not isinstance(f, legacy.TargetList):
            return []
        robot = f.sender
        if robot not in self._ids:
            self._count_unknown(robot)
            return []
        out: list[Event] = []
        booted = False
        if self._assume_stopped and robot not in self._moving_known:
            # the firmware boots in manual mode with both wheels stopped; until this host
            # commands the robot, that is what it does
            self._moving_known.add(robot)
            self._held[robot] = (0, 0)
            booted = True
            self._presumed.add(robot)
            if self._start_blind:
                self.motion.set_blind(robot, t_host, NOT_COMMANDED)
            out.append(self._wheel_odometry(t_host, robot, 0, 0))
        t_end = t_host - self._latency_s
        forward = self._sweeps.next(robot, t_end)
        info = self.config.robot(robot)
        e = self.eeprom.get(robot)
        raw_magnitude = e is not None and e.sensor_calib1 == 1.0 and e.sensor_calib2 == 1.0 and info.range_a > 0
        dets = []
        for tg in f.occupied:
            if raw_magnitude:
                rng = magnitude_to_range_m(tg.magnitude_cm, info.range_a, info.range_b)
                mag = float(tg.magnitude_cm)
            else:
                rng = cm_to_m(float(tg.magnitude_cm))
                mag = None
            if not math.isfinite(rng) or rng <= 0:
                self._c["dropped_detections"] += 1
                continue
            dets.append(
                Detection(
                    t=sample_time(tg.direction_deg, forward, t_end),
                    range_m=float(rng),
                    bearing_rad=float(firmware_direction_to_bearing(tg.direction_deg)),
                    target=self._target_of_bin(tg.bin),
                    bin=int(tg.bin),
                    magnitude=mag,
                )
            )
        dets.sort(key=lambda d: d.t)
        self._c["scans"] += 1
        self._c["detections"] += len(dets)
        t_start = t_end - (SAMPLES_PER_HALF_SWEEP - 1) * SAMPLE_PERIOD_S
        out.append(Scan(t_host, robot, tuple(dets), t_start))
        if self._auto.get(robot):
            self._auto_knowledge(robot, t_host, commanded=False)
            if e is None:
                self._c["auto_without_consts"] += 1
                if ("consts", robot) not in self._warned:
                    self._warned.add(("consts", robot))
                    log.warning(
                        "robot %d is in AUTO but never answered DUMP: emulating it with the firmware defaults%s",
                        robot,
                        "" if self._auto_defaults else "; its odometry is blind (noise inflated) until it answers",
                    )
            consts = behaviour_constants(e) if e is not None else BehaviourConstants()
            right, left = attraction_repulsion([(t.magnitude_cm, t.direction_deg) for t in f.occupied], consts)
            out.append(self._wheel_odometry(t_host, robot, right, left))
        elif robot in self._held and not booted:
            # a manual robot drives its last DRIVE until the next: say so with each sweep, or after one command
            # its odometry would look stopped (estimators drop detections beyond max_extrapolation_s of the last)
            out.append(self._wheel_odometry(t_host, robot, *self._held[robot]))
        return out

    # ------------------------------------------------------------------ v2
    def _clock(self, robot: int) -> v2.ClockSync:
        c = self._clocks.get(robot)
        if c is None:
            c = self._clocks[robot] = v2.ClockSync(self._clock_window)
        return c

    def _on_v2(self, f: v2.Frame, t_host: float) -> list[Event]:
        robot = f.src
        if robot == v2.GATEWAY_ID or robot == v2.HOST_ID:
            return []
        if robot not in self._ids:
            self._count_unknown(robot)
            return []
        if f.duplicate:
            self._c["duplicates_dropped"] += 1
            return []
        msg = v2.parse_message(f)
        if msg is None:
            self._c["payload_errors"] += 1
            return []
        clock = self._clock(robot)
        t_frame = clock.observe(t_host, f.t_us)
        if isinstance(msg, v2.Ack):
            self.acks.append((robot, msg))
            self.dump_replies.append((f, msg))
            return []
        if isinstance(msg, v2.Config):
            self.eeprom[robot] = msg.data
            self.dump_replies.append((f, msg))
            return []
        if isinstance(msg, v2.Heartbeat):
            self._auto[robot] = msg.auto
            return []
        if isinstance(msg, v2.OdometryReport):
            return self._v2_odometry(robot, t_frame, msg)
        if isinstance(msg, v2.ScanReport):
            return self._v2_scan_fragment(robot, t_frame, clock, msg)
        return []

    def _v2_scan_fragment(self, robot: int, t_end: float, clock: v2.ClockSync, m: v2.ScanReport) -> list[Event]:
        """Join the SCAN frames of one sweep (a radio packet carries 3 detections) into one Scan."""
        pending = self._scan_frags.pop(robot, None)
        if pending is not None and pending.sweep_id != m.sweep_id:
            self._c["incomplete_scans"] += 1  # its last fragment was lost: the sweep is dropped
            pending = None
        if pending is not None:
            m = v2.ScanReport(
                m.sweep_id, pending.sweep_start_us, pending.forward, pending.detections + m.detections, m.more
            )
        if m.more:
            self._scan_frags[robot] = m
            return []
        return [self._v2_scan(robot, t_end, clock, m)]

    def _v2_odometry(self, robot: int, t: float, m: v2.OdometryReport) -> list[Event]:
        t = max(t, self._last_t.get(robot, -math.inf))  # keep each robot's odometry time-ordered
        prev = self._last_odo.get(robot)
        if prev is not None:
            t0, sr, sl, rr, rl = prev
            dt = t - t0
            exp_r = sr + rr * 1e-6 * dt
            exp_l = sl + rl * 1e-6 * dt
            tol = _COUNT_TOLERANCE_STEPS + 0.01 * (abs(rr) + abs(rl)) * 1e-6 * dt
            if abs(m.steps_right - exp_r) > tol or abs(m.steps_left - exp_l) > tol:
                self._c["odometry_count_mismatches"] += 1
        self._last_odo[robot] = (t, m.steps_right, m.steps_left, m.rate_right_usps, m.rate_left_usps)
        self._last_t[robot] = t
        self._c["odometry"] += 1
        wb = self.config.robot(robot).wheel_base_m
        v_r = step_rate_to_wheel_mps(m.rate_right_usps * 1e-6)
        v_l = step_rate_to_wheel_mps(m.rate_left_usps * 1e-6)
        return [Odometry.from_wheels(t, robot, v_l, v_r, wb)]

    def _v2_scan(self, robot: int, t_end: float, clock: v2.ClockSync, m: v2.ScanReport) -> Scan:
        t0 = clock.to_host(clock.source_seconds(m.sweep_start_us))
        info = self.config.robot(robot)
        dets = []
        for d in m.detections:
            if d.dt_us * 1e-6 > MAX_DETECTION_DT_S:
                self._c["detections_bad_time"] += 1
                if ("bad_time", robot) not in self._warned:
                    self._warned.add(("bad_time", robot))
                    log.warning(
                        "robot %d: a detection %.1f s after its sweep's start dropped (a half-sweep lasts "
                        "~1 s; firmware before the 270-degree row fix sends such times)",
                        robot,
                        d.dt_us * 1e-6,
                    )
                continue
            if d.range_mm == 0:
                if info.range_a > 0 and d.magnitude > 0:
                    rng = float(magnitude_to_range_m(d.magnitude, info.range_a, info.range_b))
                else:
                    self._c["dropped_detections"] += 1
                    continue
            else:
                rng = d.range_mm * 1e-3
            dets.append(
                Detection(
                    t=t0 + d.dt_us * 1e-6,
                    range_m=rng,
                    bearing_rad=float(firmware_direction_to_bearing(d.direction_cdeg / 100.0)),
                    target=self._target_of_bin(d.bin) if d.bin != 255 else None,
                    bin=None if d.bin == 255 else int(d.bin),
                    magnitude=float(d.magnitude),
                    quality=d.quality / 255.0,
                )
            )
        self._c["scans"] += 1
        self._c["detections"] += len(dets)
        return Scan(t_end, robot, tuple(dets), t0)
