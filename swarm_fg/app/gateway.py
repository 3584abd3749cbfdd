"""Commands to robots through the radio gateway: checks, EEPROM dumps and constant changes.

:class:`GatewayLink` is a minimal request/reply helper over an open serial port (no robot
registry needed): DUMP, and one command with v2 acknowledgement and retries.
:func:`check_command` refuses invalid values before anything is sent; :func:`set_constants`
dumps a robot, changes the given EEPROM fields and writes them back (SET_CONSTS);
:func:`push_sensor_calibration` does that for the range power law (``swarm-fg calibrate range --push``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from typing import Any

from ..core.errors import ProtocolError
from ..core.events import Command

__all__ = ["GatewayLink", "check_command", "set_constants", "push_sensor_calibration", "open_link"]


def check_command(
    action: str,
    robot: int,
    timeout_s: float,
    right: int | None = None,
    left: int | None = None,
    changes: Mapping[str, Any] | None = None,
) -> Command:
    """The Command of ``action`` for ``robot`` (drive/stop/auto/dump/set-consts); ProtocolError for a
    value the robots would misuse (``changes``: the EEPROM fields set-consts would write)."""
    from ..protocol.legacy import validate_speed

    if not (timeout_s > 0 and math.isfinite(timeout_s)):
        raise ProtocolError(f"--timeout must be a positive number of seconds, got {timeout_s}")
    if robot == 1 or not 0 <= robot <= 254:
        raise ProtocolError(f"robot id {robot} is not a robot address (0 = broadcast, 2..254)")
    if action == "drive":
        return Command(0.0, robot, "drive", validate_speed(right, "right speed"), validate_speed(left, "left speed"))
    if action == "set-consts":
        c = dict(changes or {})
        if robot == 0:
            raise ProtocolError("set-consts goes to one robot (its id, not 0)")
        if c.get("freq_hz") is not None and not 733 <= c["freq_hz"] <= 20000:
            raise ProtocolError(
                f"beacon frequency {c['freq_hz']} Hz is outside 733..20000 (the beacon timer is 16-bit)"
            )
        if c.get("node_id") is not None and not 2 <= c["node_id"] <= 254:
            raise ProtocolError(f"node id {c['node_id']} must be 2..254")
        # the firmware computes range = pow(m / SensorCalib1, SensorCalib2): 1, 1 is its "uncalibrated" identity
        if c.get("sensor_calib1") is not None and not c["sensor_calib1"] > 0:
            raise ProtocolError(f"--sensor-calib1 (A, cm) must be > 0, got {c['sensor_calib1']}")
        if c.get("sensor_calib2") is not None and c["sensor_calib2"] == 0:
            raise ProtocolError("--sensor-calib2 (1/B) must be nonzero (0 makes every range 1 cm)")
        for name in ("angular_velocity_const", "linear_velocity_const"):
            value = c.get(name)
            if value is not None and value <= 0:
                raise ProtocolError(
                    f"--{name.replace('_', '-')} must be > 0 (the behaviour would not move), got {value}"
                )
        return Command(0.0, robot, "set_consts")
    return Command(0.0, robot, action)


class GatewayLink:
    """Minimal request/reply helper over an open port (no registry needed)."""

    def __init__(self, ser: Any, protocol: str) -> None:
        from ..protocol import legacy, v2
        from ..protocol.commands import CommandEncoder, random_first_seq

        self.ser = ser
        self.protocol = protocol
        self.encoder = CommandEncoder(protocol, first_seq=random_first_seq())
        self.dec: Any = v2.V2Decoder() if protocol == "v2" else legacy.LegacyDecoder()

    def write(self, data: bytes) -> None:
        """Send ``data`` now."""
        self.ser.write(data)
        self.ser.flush()

    def read_frames(self, until: float) -> list[Any]:
        """The frames decoded from what arrives before monotonic time ``until`` (returns on the first)."""
        out: list[Any] = []
        while time.monotonic() < until:
            data = self.ser.read(max(1, self.ser.in_waiting))
            if data:
                out += self.dec.feed(data)
                if out:
                    return out
        return out

    def dump(self, robot: int, timeout_s: float, retries: int = 3) -> dict[int, Any]:
        """EEPROM constants per answering robot id (``robot`` 0 = every robot answering in ``timeout_s``).

        v2: a robot's answer is the CONFIG it sent right before its ACK of the DUMP
        (:class:`~swarm_fg.protocol.commands.DumpAnswers`), never a CONFIG already on its way. A
        DUMP to one robot is sent again, with a new sequence number, when that robot is silent for
        ``timeout_s / (retries + 1)`` or ACKs without its answer, at most ``retries`` times; no
        verified answer = no entry. A broadcast is sent once; a robot whose ACK was lost counts
        with its newest CONFIG since the DUMP. Legacy robots do not acknowledge: what was waiting
        on the port is discarded first, then the first reply of each robot is taken.
        """
        from ..protocol import legacy, v2
        from ..protocol.commands import DumpAnswers, DumpResend

        answers = DumpAnswers()

        def send() -> float:
            data, seq = self.encoder.encode(Command(0.0, robot, "dump"))
            if seq is not None:
                answers.expect(seq)
            self.write(data)
            return time.monotonic()

        if self.protocol == "legacy":
            reset = getattr(self.ser, "reset_input_buffer", None)
            if reset is not None:
                reset()
        legacy_found: dict[int, Any] = {}
        resend = DumpResend(robot, timeout_s, retries if self.protocol == "v2" else 0, send())
        end = resend.t_sent + timeout_s
        while time.monotonic() < end:
            for f in self.read_frames(min(end, resend.deadline)):
                if self.protocol == "legacy":
                    if isinstance(f, legacy.ReplyFrame) and f.cmd == legacy.Cmd.DUMP:
                        legacy_found.setdefault(f.sender, legacy.EepromData.unpack(f.payload))
                else:
                    answers.on_frame(f, v2.parse_message(f))
            if robot == 0:
                continue
            if robot in answers.answers or robot in legacy_found:
                break
            if resend.due(answers, time.monotonic()):
                resend.sent(send())
        return legacy_found if self.protocol == "legacy" else answers.result(robot)

    def command(self, cmd: Any, eeprom: Any, timeout_s: float, retries: int = 3) -> str:
        """Send ``cmd`` (with ``eeprom`` for SET_CONSTS); what happened, in words. ProtocolError if a
        v2 robot does not acknowledge after ``retries`` retries."""
        from ..protocol import v2
        from ..protocol.commands import CommandLink, acknowledging_robot

        data, seq = self.encoder.encode(cmd, eeprom)
        self.write(data)
        if self.protocol == "legacy":
            return "sent (legacy robots do not acknowledge)"
        if cmd.robot == 0:
            return "broadcast sent (broadcasts are not retried)"
        link = CommandLink(timeout_s=max(0.05, timeout_s / (retries + 1)), max_retries=retries)
        t0 = time.monotonic()
        link.sent(seq, acknowledging_robot(cmd, eeprom), data, 0.0)
        while link.pending:
            for again in link.poll(time.monotonic() - t0):
                self.write(again)
            for f in self.read_frames(time.monotonic() + 0.02):
                msg = v2.parse_message(f)
                if isinstance(msg, v2.Ack) and link.on_ack(f.src, msg):
                    status = v2.AckStatus(msg.status).name if msg.status in (0, 1, 2) else str(msg.status)
                    if msg.status != v2.AckStatus.OK:
                        raise ProtocolError(f"robot {f.src} refused {cmd.name} ({status}): nothing was changed")
                    return f"acknowledged by robot {f.src} ({status}, {link.counts['command_retries']} retries)"
        raise ProtocolError(f"robot {cmd.robot} did not acknowledge {cmd.name} after {retries} retries")


def open_link(port: str, protocol: str, baud: int = 115200) -> tuple[Any, GatewayLink]:
    """(the open serial port, a GatewayLink over it); close the port when done."""
    from ..io.serial_transport import open_serial

    ser = open_serial(port, baud, timeout_s=0.02)
    return ser, GatewayLink(ser, protocol)


def set_constants(link: GatewayLink, cmd: Command, changes: Mapping[str, Any], timeout_s: float) -> str:
    """Dump robot ``cmd.robot``, change the EEPROM fields ``changes`` and send ``cmd`` (SET_CONSTS)
    with the full data; what happened, in words. A new ``node_id`` another robot has is refused."""
    robot = cmd.robot
    current = link.dump(robot, timeout_s).get(robot)
    if current is None:
        raise ProtocolError(f"robot {robot} did not answer DUMP; cannot build its full EEPROM data")
    _check_node_id_free(link, robot, changes.get("node_id"), timeout_s)
    eeprom = dataclasses.replace(current, **changes)
    eeprom.pack()  # validates every field before sending
    return link.command(cmd, eeprom, timeout_s)


def _check_node_id_free(link: GatewayLink, robot: int, node_id: int | None, timeout_s: float) -> None:
    """Refuse a new node id that another robot answering a broadcast DUMP already has (two
    robots on one radio address could no longer be told apart)."""
    if node_id is None or node_id == robot:
        return
    if node_id in link.dump(0, timeout_s):
        raise ProtocolError(f"--node-id {node_id} is already robot {node_id}'s address; choose a free id")


def push_sensor_calibration(
    port: str,
    protocol: str,
    robot: int,
    sensor_calib1: float,
    sensor_calib2: float,
    timeout_s: float = 1.0,
    baud: int = 115200,
) -> str:
    """Write a range power law into robot ``robot``'s EEPROM (SensorCalib1 = A for cm, SensorCalib2 = 1/B)
    through the gateway at ``port``: dump, change the two fields, SET_CONSTS. What happened, in words."""
    from ..core.validate import float32

    changes = {
        "sensor_calib1": float32(sensor_calib1, "--sensor-calib1", error=ProtocolError),
        "sensor_calib2": float32(sensor_calib2, "--sensor-calib2", error=ProtocolError),
    }
    cmd = check_command("set-consts", robot, timeout_s, changes=changes)
    ser, link = open_link(port, protocol, baud)
    try:
        return set_constants(link, cmd, changes, timeout_s)
    finally:
        ser.close()
