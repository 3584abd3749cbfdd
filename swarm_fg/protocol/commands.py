"""Host commands for either protocol: validation, encoding, and v2's acknowledged delivery.

A :class:`swarm_fg.core.events.Command` (``drive``/``stop``/``auto``/``dump``/``set_consts``) becomes
the bytes the host writes to the gateway. Speeds outside what the firmware executes
(``|s| > 1024``) and invalid robot ids are refused with a :class:`ProtocolError`.

Legacy robots ignore STOP (not implemented in the 2018 firmware), so ``stop`` is sent as
DRIVE 0 0 there. v2 COMMAND frames are acknowledged; :class:`CommandLink` retransmits an
unacknowledged command (same sequence number, so the robot can drop duplicates) every
``timeout_s`` up to ``max_retries`` times, then gives up and counts it as failed. Broadcast
commands (robot 0) are sent once and not retried.
"""

from __future__ import annotations

import logging
import secrets
import struct
from dataclasses import dataclass

from ..core.errors import ProtocolError
from ..core.events import Command
from . import legacy, v2
from .legacy import Cmd, EepromData

__all__ = [
    "COMMAND_NAMES",
    "PROTOCOLS",
    "check_protocol",
    "CommandEncoder",
    "CommandLink",
    "DumpAnswers",
    "DumpResend",
    "acknowledging_robot",
    "random_first_seq",
    "command_from_v2",
    "command_from_legacy",
]

log = logging.getLogger(__name__)

COMMAND_NAMES = ("drive", "stop", "auto", "dump", "set_consts")
PROTOCOLS = ("legacy", "v2")
_CMD_OF_NAME = {"drive": Cmd.DRIVE, "stop": Cmd.STOP, "auto": Cmd.AUTO, "dump": Cmd.DUMP, "set_consts": Cmd.SET_CONSTS}
_NAME_OF_CMD = {int(v): k for k, v in _CMD_OF_NAME.items()}


def check_protocol(protocol: str) -> str:
    """Return ``protocol`` if known, else ProtocolError naming the valid ones."""
    if protocol not in PROTOCOLS:
        raise ProtocolError(f"unknown protocol {protocol!r}; use one of {', '.join(PROTOCOLS)}")
    return protocol


def random_first_seq() -> int:
    """A random first v2 host sequence number (u16). The firmware executes a command only when its
    sequence number differs from the last one it executed (an equal one is a retransmission: ACKed,
    not executed), and it remembers that across host sessions; a host that always started at 0
    would have its first command dropped after a session that sent one."""
    return secrets.randbelow(0x10000)


def acknowledging_robot(command: Command, eeprom: EepromData | None = None) -> int:
    """The robot id whose ACK answers ``command``: a SET_CONSTS that changes the robot's node id
    is acknowledged from its new address (the firmware re-addresses itself before it ACKs)."""
    if command.name == "set_consts" and eeprom is not None and eeprom.node_id != command.robot:
        return int(eeprom.node_id)
    return int(command.robot)


class CommandEncoder:
    """Turns Command events into wire bytes (keeps v2's host sequence counter)."""

    def __init__(self, protocol: str, first_seq: int = 0) -> None:
        self.protocol = check_protocol(protocol)
        self._seq = first_seq & 0xFFFF

    def encode(
        self, command: Command, eeprom: EepromData | None = None, t_host_s: float = 0.0
    ) -> tuple[bytes, int | None]:
        """(bytes, v2 sequence number or None) for ``command``; ProtocolError if invalid.

        ``eeprom`` is required for ``set_consts``; ``t_host_s`` stamps v2 frames (host clock).
        """
        name = command.name
        if name not in _CMD_OF_NAME:
            raise ProtocolError(f"unknown command {name!r}; valid commands: {', '.join(COMMAND_NAMES)}")
        robot = int(command.robot)
        if robot == legacy.CONTROLLER_ID or not 0 <= robot <= 254:
            raise ProtocolError(f"robot id {robot} is not a robot address (0 = broadcast, 2..254)")
        args = b""
        if name == "drive" or (name == "stop" and self.protocol == "legacy"):
            r = legacy.validate_speed(command.right_speed if name == "drive" else 0, "right speed")
            lft = legacy.validate_speed(command.left_speed if name == "drive" else 0, "left speed")
            args = struct.pack("<ii", r, lft)
            cmd = Cmd.DRIVE
        else:
            cmd = _CMD_OF_NAME[name]
        if name == "set_consts":
            if eeprom is None:
                raise ProtocolError("set_consts needs the robot's full EEPROM data (dump it first)")
            args = eeprom.pack()
        if self.protocol == "legacy":
            return legacy.encode_command(robot, cmd, args), None
        seq = self._seq
        self._seq = (self._seq + 1) & 0xFFFF
        t_us = int(round(t_host_s * 1e6)) & 0xFFFFFFFF
        return v2.encode_message(v2.CommandMsg(int(cmd), args), v2.HOST_ID, robot, seq, t_us), seq


def command_from_legacy(frame: legacy.CommandFrame, t: float) -> Command | None:
    """The Command event a legacy command frame carries (None for commands without one)."""
    return _command(frame.target, frame.cmd, frame.args, t)


def command_from_v2(msg: v2.CommandMsg, dst: int, t: float) -> Command | None:
    """The Command event a v2 COMMAND message carries."""
    return _command(dst, msg.cmd, msg.args, t)


def _command(robot: int, cmd: int, args: bytes, t: float) -> Command | None:
    name = _NAME_OF_CMD.get(cmd)
    if name is None:
        return None
    if name == "drive":
        speeds = legacy.decode_drive_args(args)
        if speeds is None:
            return None
        return Command(t, robot, "drive", speeds[0], speeds[1])
    return Command(t, robot, name)


@dataclass
class _Pending:
    robot: int
    data: bytes
    t_sent: float
    retries: int = 0


class CommandLink:
    """Sans-I/O acknowledged delivery of v2 commands: ``sent`` / ``on_ack`` / ``poll``."""

    def __init__(self, timeout_s: float = 0.25, max_retries: int = 3) -> None:
        self.timeout_s = timeout_s
        self.max_retries = max_retries
        self._pending: dict[int, _Pending] = {}
        self.counts = {"commands_sent": 0, "commands_acked": 0, "command_retries": 0, "commands_failed": 0}
        self.failed: list[int] = []  #: sequence numbers given up on

    def sent(self, seq: int, robot: int, data: bytes, t_s: float) -> None:
        """Register a command just written (broadcasts are not tracked)."""
        self.counts["commands_sent"] += 1
        if robot != 0:
            self._pending[seq] = _Pending(robot, data, t_s)

    def on_ack(self, src: int, ack: v2.Ack) -> bool:
        """Record an ACK from robot ``src``; True if it completed a pending command."""
        p = self._pending.get(ack.acked_seq)
        if p is None or p.robot != src:
            return False
        del self._pending[ack.acked_seq]
        self.counts["commands_acked"] += 1
        if ack.status != v2.AckStatus.OK:
            log.warning("robot %d rejected command seq %d (status %d)", src, ack.acked_seq, ack.status)
        return True

    def poll(self, t_s: float) -> list[bytes]:
        """Frames to retransmit now; commands out of retries are dropped and counted as failed."""
        out = []
        for seq, p in list(self._pending.items()):
            if t_s - p.t_sent < self.timeout_s:
                continue
            if p.retries >= self.max_retries:
                del self._pending[seq]
                self.counts["commands_failed"] += 1
                self.failed.append(seq)
                log.warning("robot %d never acknowledged command seq %d (%d retries)", p.robot, seq, p.retries)
                continue
            p.retries += 1
            p.t_sent = t_s
            self.counts["command_retries"] += 1
            out.append(p.data)
        return out

    @property
    def pending(self) -> int:
        """Commands still waiting for their ACK."""
        return len(self._pending)


class DumpAnswers:
    """Sans-I/O: which CONFIG frame answers a v2 DUMP.

    The firmware answers a DUMP with CONFIG and then the ACK of the DUMP's sequence number, back
    to back, so the answer is the robot's CONFIG whose frame sequence number is the ACK frame's
    minus one. A CONFIG already on its way (a boot, another host's DUMP) is not that one; when the
    answer itself was lost, the robot ACKed without a matching CONFIG (:attr:`lost`) and the DUMP
    has to be sent again (with a new sequence number: a retransmission is only ACKed).
    """

    def __init__(self) -> None:
        self.expected: set[int] = set()  #: sequence numbers of the DUMPs sent
        self.answers: dict[int, EepromData] = {}  #: robot -> the constants it answered with
        self.newest: dict[int, EepromData] = {}  #: robot -> its newest CONFIG since the first DUMP (unverified)
        self.lost: set[int] = set()  #: robots that ACKed a DUMP whose answer CONFIG did not arrive
        self._last_config: dict[int, tuple[int, EepromData]] = {}

    def expect(self, seq: int) -> None:
        """A DUMP with sequence number ``seq`` was just written."""
        self.expected.add(seq)

    def on_frame(self, frame: v2.Frame, msg: v2.Message | None) -> None:
        """Feed every decoded robot frame with its parsed message (``v2.parse_message``)."""
        if isinstance(msg, v2.Config):
            self._last_config[frame.src] = (frame.seq, msg.data)
            self.newest[frame.src] = msg.data
        elif isinstance(msg, v2.Ack) and msg.cmd == Cmd.DUMP and msg.acked_seq in self.expected:
            last = self._last_config.get(frame.src)
            if last is not None and last[0] == (frame.seq - 1) & 0xFFFF:
                self.answers[frame.src] = last[1]
                self.lost.discard(frame.src)
            elif frame.src not in self.answers:
                self.lost.add(frame.src)

    def result(self, robot: int) -> dict[int, EepromData]:
        """What a DUMP to ``robot`` (0 = broadcast) found: one robot's verified answer (or nothing);
        for a broadcast every verified answer, and the newest CONFIG of each robot whose ACK was lost."""
        if robot != 0:
            return {robot: self.answers[robot]} if robot in self.answers else {}
        unverified = {r: e for r, e in self.newest.items() if r not in self.lost}
        return {**unverified, **self.answers}


class DumpResend:
    """When a DUMP to one robot is sent again (sans-I/O; times in s on the caller's clock): when
    the robot ACKed without its answer (:attr:`DumpAnswers.lost`) or was silent for
    ``timeout_s / (retries + 1)``, at most ``retries`` times. A broadcast (robot 0) is never re-sent
    and waits the whole ``timeout_s``."""

    def __init__(self, robot: int, timeout_s: float, retries: int, t_sent: float) -> None:
        self.robot = robot
        self.retries = retries
        self.per_try_s = timeout_s if robot == 0 else max(0.05, timeout_s / (retries + 1))
        self.t_sent = t_sent
        self.tries = 0

    @property
    def deadline(self) -> float:
        """When the current try is given up on."""
        return self.t_sent + self.per_try_s

    def due(self, answers: DumpAnswers, now: float) -> bool:
        """True (and the robot's lost mark cleared) when the DUMP should be sent again now."""
        if self.robot == 0 or self.tries >= self.retries:
            return False
        if self.robot in answers.lost or now >= self.deadline:
            answers.lost.discard(self.robot)
            return True
        return False

    def sent(self, now: float) -> None:
        """The DUMP was just sent again."""
        self.tries += 1
        self.t_sent = now
