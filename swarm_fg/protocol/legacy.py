"""The original gateway's USB serial protocol (iandouglas96/swarm-thesis, 2018), byte-exact.

Gateway -> host (``controller.ino`` forwards each radio packet as ``[L][payload...]`` where
``L`` = total frame length including ``L`` itself):

* reply:  ``[L][sender][type 0x00|0x02][cmd][payload...]`` (DUMP replies are 0x02 = ACK requested)
* status: ``[L][sender][0x01][update][packet_number][last_packet_index][data...]``; a target
  list is 80 bytes (10 x ``<fhh`` = magnitude-as-cm, direction clockwise degrees, bin) sent as
  packet 0 (59 data bytes, L = 0x41) and packet 1 (21 data bytes, L = 0x1B), both with
  last index 1 (the firmware's ``numPackets`` is a last index, not a count).

Host -> gateway: ``[L = len(args)+3][target][cmd][args...]``; the gateway flushes a command when
``L`` bytes have arrived or the buffer reaches 63 bytes (so ``len(args) <= 60``).

There is no checksum, sequence number or timestamp: :class:`LegacyDecoder` validates headers
(known type, command and length combinations) and skips one byte at a time on anything that
does not fit, counting skipped bytes and resyncs. It never raises on input bytes.
"""

from __future__ import annotations

import math
import numbers
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from ..core.convert import FIRMWARE_MAX_SPEED_UNITS
from ..core.errors import ProtocolError

__all__ = [
    "REPLY_SIGNAL",
    "STATUS_SIGNAL",
    "REPLY_SIGNAL_ACK",
    "ACK_SIGNAL",
    "CONTROLLER_ID",
    "BROADCAST_ID",
    "TARGET_LIST",
    "MAX_TARGETS",
    "STATUS_DATA_PER_PACKET",
    "MAX_COMMAND_ARGS",
    "Cmd",
    "EepromData",
    "LegacyTarget",
    "ReplyFrame",
    "StatusFrame",
    "TargetList",
    "CommandFrame",
    "LegacyFrame",
    "encode_command",
    "encode_dump",
    "encode_drive",
    "encode_auto",
    "encode_stop",
    "encode_set_consts",
    "encode_set_id",
    "encode_verbose",
    "encode_set_const",
    "encode_set_channel",
    "encode_reply",
    "encode_status",
    "encode_target_list",
    "pack_targets",
    "unpack_targets",
    "validate_speed",
    "LegacyDecoder",
    "LegacyCommandDecoder",
]

REPLY_SIGNAL = 0x00
STATUS_SIGNAL = 0x01
REPLY_SIGNAL_ACK = 0x02
ACK_SIGNAL = 0x03  #: literal type of the gateway's radio ACK (never seen on USB)
CONTROLLER_ID = 1  #: the gateway's radio address
BROADCAST_ID = 0  #: the real broadcast address (comm_protocol.h's 255 is wrong and unused)
TARGET_LIST = 0x10  #: ``enum UPDATE`` value of a target-list status update
MAX_TARGETS = 10
STATUS_DATA_PER_PACKET = 59  #: 64-byte radio payload minus the 5-byte status header
MAX_COMMAND_ARGS = 60  #: the gateway flushes at 63 bytes = 3 header bytes + 60
_MAX_FRAME = 65  #: 64-byte radio payload + L


class Cmd(IntEnum):
    """``enum COMMAND`` of comm_protocol.h (consecutive from COMMAND_BEGINNING = 0x10)."""

    DUMP = 0x10
    SET_ID = 0x11
    VERBOSE = 0x12
    SET_CONSTS = 0x13
    SET_CONST = 0x14
    STOP = 0x15
    DRIVE = 0x16
    SET_CHANNEL = 0x17
    AUTO = 0x18


_KNOWN_CMDS = frozenset(int(c) for c in Cmd)
_TARGET = struct.Struct("<fhh")
#: EEPROM_DATA on the Teensy: u8, bool, 2 pad bytes, u32, 4 x f32, 3 x u32 = 36 bytes LE.
_EEPROM = struct.Struct("<B?xxIffffIII")
_DRIVE = struct.Struct("<ii")


@dataclass(frozen=True, slots=True)
class EepromData:
    """A robot's EEPROM_DATA (DUMP reply payload, SET_CONSTS argument), in firmware units."""

    node_id: int = 254  #: radio address (u8)
    verbose: bool = False  #: stream target lists over the radio
    target_separation_cm: int = 25  #: desired spacing, cm (u32)
    attraction: float = 1.0  #: AttractionConst (f32)
    repulsion: float = 2.0  #: RepulsionConst (f32)
    sensor_calib1: float = 1.0  #: A of the power law m = A d_cm^B (f32)
    sensor_calib2: float = 1.0  #: 1/B of the power law (f32)
    angular_velocity_const: int = 50  #: speed units per rad (u32)
    linear_velocity_const: int = 10  #: speed units per force unit (u32)
    freq_hz: int = 1000  #: beacon frequency, Hz (u32)

    SIZE = 36

    def pack(self) -> bytes:
        """The 36 little-endian bytes; ProtocolError if a field does not fit its C type."""
        if not 0 <= self.node_id <= 255:
            raise ProtocolError(f"node id {self.node_id} does not fit in a byte (0..255)")
        for name in ("target_separation_cm", "angular_velocity_const", "linear_velocity_const", "freq_hz"):
            v = getattr(self, name)
            if not 0 <= int(v) <= 0xFFFFFFFF:
                raise ProtocolError(f"{name} = {v} does not fit in an unsigned 32-bit field")
        return _EEPROM.pack(
            self.node_id,
            bool(self.verbose),
            int(self.target_separation_cm),
            self.attraction,
            self.repulsion,
            self.sensor_calib1,
            self.sensor_calib2,
            int(self.angular_velocity_const),
            int(self.linear_velocity_const),
            int(self.freq_hz),
        )

    @classmethod
    def unpack(cls, data: bytes) -> EepromData:
        """Parse 36 bytes (ProtocolError on a wrong length)."""
        if len(data) != _EEPROM.size:
            raise ProtocolError(f"EEPROM_DATA is {_EEPROM.size} bytes, got {len(data)}")
        return cls(*_EEPROM.unpack(data))


@dataclass(frozen=True, slots=True)
class LegacyTarget:
    """One slot of a target list as the firmware sends it (magnitude 0 = empty slot)."""

    magnitude_cm: float  #: after magToCm this holds a distance in cm
    direction_deg: int  #: clockwise degrees from forward, 0..358 in 2-degree steps
    bin: int  #: beacon channel index 0..4


@dataclass(frozen=True, slots=True)
class ReplyFrame:
    """A robot's reply to a command, forwarded by the gateway."""

    sender: int
    ack_requested: bool  #: type 0x02 (the gateway ACKs it over the radio)
    cmd: int
    payload: bytes
    raw: bytes = b""


@dataclass(frozen=True, slots=True)
class StatusFrame:
    """One packet of a (possibly multi-packet) status update."""

    sender: int
    update: int
    packet_number: int
    last_index: int
    data: bytes
    raw: bytes = b""


@dataclass(frozen=True, slots=True)
class TargetList:
    """A complete, reassembled target list (10 slots, empty ones included)."""

    sender: int
    targets: tuple[LegacyTarget, ...]

    @property
    def occupied(self) -> tuple[LegacyTarget, ...]:
        """Slots with a nonzero magnitude (the firmware's marker of a real peak)."""
        return tuple(t for t in self.targets if t.magnitude_cm != 0.0)


@dataclass(frozen=True, slots=True)
class CommandFrame:
    """A host -> gateway command frame as the gateway splits it."""

    target: int
    cmd: int
    args: bytes
    raw: bytes = b""


LegacyFrame = ReplyFrame | StatusFrame | TargetList


def validate_speed(speed: float, name: str = "speed") -> int:
    """Return ``speed`` as int if the firmware executes it; ProtocolError otherwise.

    ``|s| > 1024`` gives a stepper period of 0, which silently stops the motor, so such
    values are refused rather than sent.
    """
    integral = isinstance(speed, numbers.Integral) or (isinstance(speed, float) and speed.is_integer())
    if isinstance(speed, bool) or not integral:
        raise ProtocolError(f"{name} must be an integer number of speed units, got {speed!r}")
    s = int(speed)
    if abs(s) > FIRMWARE_MAX_SPEED_UNITS:
        raise ProtocolError(
            f"{name} {s} is outside -{FIRMWARE_MAX_SPEED_UNITS}..{FIRMWARE_MAX_SPEED_UNITS}: "
            "the firmware's stepper period would be 0 and the motor would stop"
        )
    return s


def _check_node(target: int, allow_broadcast: bool = True) -> int:
    t = int(target)
    if not 0 <= t <= 255:
        raise ProtocolError(f"robot id {target} does not fit in a byte (0..255)")
    if t == CONTROLLER_ID:
        raise ProtocolError(f"robot id {CONTROLLER_ID} is the gateway's own address")
    if t == BROADCAST_ID and not allow_broadcast:
        raise ProtocolError("this command cannot be broadcast (robot id 0)")
    return t


def encode_command(target: int, cmd: int, args: bytes = b"") -> bytes:
    """Host -> gateway frame ``[len(args)+3][target][cmd][args]``."""
    t = _check_node(target)
    if len(args) > MAX_COMMAND_ARGS:
        raise ProtocolError(f"command arguments are {len(args)} bytes; the gateway forwards at most {MAX_COMMAND_ARGS}")
    if not 0 <= int(cmd) <= 255:
        raise ProtocolError(f"command byte {cmd} out of range")
    return bytes((len(args) + 3, t, int(cmd))) + bytes(args)


def encode_dump(target: int = BROADCAST_ID) -> bytes:
    """DUMP (0x10): every addressed robot replies with its EEPROM_DATA. ``03 00 10`` broadcast."""
    return encode_command(target, Cmd.DUMP)


def encode_drive(target: int, right_speed: int, left_speed: int) -> bytes:
    """DRIVE (0x16) with int32 RSpeed then LSpeed (speed units, positive = forward)."""
    r = validate_speed(right_speed, "right speed")
    lft = validate_speed(left_speed, "left speed")
    return encode_command(target, Cmd.DRIVE, _DRIVE.pack(r, lft))


def encode_auto(target: int) -> bytes:
    """AUTO (0x18): the robot stops and runs attraction/repulsion from its next sweep on."""
    return encode_command(target, Cmd.AUTO)


def encode_stop(target: int) -> bytes:
    """STOP (0x15, no arguments). Not implemented by the original firmware (ignored)."""
    return encode_command(target, Cmd.STOP)


def encode_set_consts(target: int, data: EepromData) -> bytes:
    """SET_CONSTS (0x13) with the 36-byte EEPROM_DATA (``27 <id> 13 ...``)."""
    return encode_command(target, Cmd.SET_CONSTS, data.pack())


def encode_set_id(target: int, new_id: int) -> bytes:
    """SET_ID (0x11, one byte: the new id). Not implemented by the original firmware (ignored)."""
    return encode_command(target, Cmd.SET_ID, bytes((_check_node(new_id, allow_broadcast=False),)))


def encode_verbose(target: int, on: bool) -> bytes:
    """VERBOSE (0x12, one byte 0/1). Not implemented by the original firmware (ignored)."""
    return encode_command(target, Cmd.VERBOSE, bytes((1 if on else 0,)))


def encode_set_const(target: int, offset: int, value: bytes) -> bytes:
    """SET_CONST (0x14: byte offset into EEPROM_DATA, then the field's bytes). Not implemented."""
    if not 0 <= offset < EepromData.SIZE or offset + len(value) > EepromData.SIZE:
        raise ProtocolError(f"field at offset {offset} (+{len(value)} bytes) is outside the 36-byte EEPROM_DATA")
    return encode_command(target, Cmd.SET_CONST, bytes((offset,)) + bytes(value))


def encode_set_channel(target: int, channel: int) -> bytes:
    """SET_CHANNEL (0x17, one byte: radio channel). Not implemented by the original firmware."""
    if not 0 <= channel <= 255:
        raise ProtocolError(f"channel {channel} does not fit in a byte")
    return encode_command(target, Cmd.SET_CHANNEL, bytes((channel,)))


def encode_reply(sender: int, cmd: int, payload: bytes, ack_requested: bool = True) -> bytes:
    """Gateway -> host reply frame ``[len+4][sender][0x02|0x00][cmd][payload]``."""
    if len(payload) + 4 > _MAX_FRAME:
        raise ProtocolError(f"reply payload of {len(payload)} bytes exceeds one radio packet")
    typ = REPLY_SIGNAL_ACK if ack_requested else REPLY_SIGNAL
    return bytes((len(payload) + 4, sender & 0xFF, typ, cmd & 0xFF)) + bytes(payload)


def encode_status(sender: int, update: int, packet_number: int, last_index: int, data: bytes) -> bytes:
    """Gateway -> host status packet ``[len+6][sender][0x01][update][number][last][data]``."""
    if len(data) > STATUS_DATA_PER_PACKET:
        raise ProtocolError(f"status data of {len(data)} bytes exceeds {STATUS_DATA_PER_PACKET} per packet")
    if not (0 <= packet_number <= 255 and 0 <= last_index <= 255):
        raise ProtocolError(f"status packet number {packet_number} / last index {last_index} must be bytes (0..255)")
    return bytes((len(data) + 6, sender & 0xFF, STATUS_SIGNAL, update & 0xFF, packet_number, last_index)) + bytes(data)


def pack_targets(targets: Sequence[LegacyTarget]) -> bytes:
    """80 bytes: exactly 10 slots (missing ones are empty: magnitude 0, direction 0, bin 0)."""
    if len(targets) > MAX_TARGETS:
        raise ProtocolError(f"a target list has {MAX_TARGETS} slots, got {len(targets)} targets")
    slots = list(targets) + [LegacyTarget(0.0, 0, 0)] * (MAX_TARGETS - len(targets))
    out = bytearray()
    for t in slots:
        if not (-32768 <= t.direction_deg <= 32767 and -32768 <= t.bin <= 32767):
            raise ProtocolError(f"target {t} does not fit the int16 direction/bin fields")
        out += _TARGET.pack(t.magnitude_cm, int(t.direction_deg), int(t.bin))
    return bytes(out)


def unpack_targets(data: bytes) -> tuple[LegacyTarget, ...]:
    """Inverse of :func:`pack_targets` (80 bytes -> 10 slots)."""
    return tuple(LegacyTarget(*_TARGET.unpack_from(data, 8 * i)) for i in range(len(data) // 8))


def encode_target_list(sender: int, targets: Sequence[LegacyTarget]) -> list[bytes]:
    """The two gateway frames of one target list (``41 <id> 01 10 00 01 ...``, ``1B <id> 01 10 01 01 ...``)."""
    data = pack_targets(targets)
    n = STATUS_DATA_PER_PACKET
    return [encode_status(sender, TARGET_LIST, 0, 1, data[:n]), encode_status(sender, TARGET_LIST, 1, 1, data[n:])]


@dataclass
class _Stats:
    frames: int = 0
    bytes_skipped: int = 0
    resyncs: int = 0
    target_lists: int = 0
    incomplete_updates: int = 0
    invalid_target_lists: int = 0


class LegacyDecoder:
    """Sans-I/O decoder of the gateway -> host byte stream.

    ``feed(data)`` returns complete :class:`ReplyFrame` and :class:`TargetList` objects (and,
    with ``emit_status=True``, every :class:`StatusFrame`). Target-list packets are reassembled
    per sender (the original PC code did not check that both packets came from one robot).
    Header checks: ``4 <= L <= 65``; type in {0, 1, 2}; reply commands known, DUMP replies
    exactly 40 bytes; status packets ``packet_number <= last_index <= 4``; target-list packets
    exactly (0, 1, L=65) or (1, 1, L=27). Anything else skips one byte.
    """

    def __init__(self, emit_status: bool = False) -> None:
        self._buf = bytearray()
        self._emit_status = emit_status
        self._pending: dict[int, bytes] = {}
        self._in_sync = True
        self._st = _Stats()

    @property
    def stats(self) -> dict[str, int]:
        """Counters: frames, crc_errors (always 0: no CRC), bytes_skipped, resyncs, sequence_gaps
        (target lists whose second packet never came), target_lists, invalid_target_lists."""
        s = self._st
        return {
            "frames": s.frames,
            "crc_errors": 0,
            "bytes_skipped": s.bytes_skipped,
            "resyncs": s.resyncs,
            "sequence_gaps": s.incomplete_updates,
            "target_lists": s.target_lists,
            "invalid_target_lists": s.invalid_target_lists,
            "buffered_bytes": len(self._buf),
        }

    def _header_ok(self, b: bytearray) -> bool | None:
        """True/False when decidable from the bytes present, None when more bytes are needed."""
        n = len(b)
        L = b[0]
        if not 4 <= L <= _MAX_FRAME:
            return False
        if n < 3:
            return None
        typ = b[2]
        if typ in (REPLY_SIGNAL, REPLY_SIGNAL_ACK):
            if n < 4:
                return None
            cmd = b[3]
            if cmd not in _KNOWN_CMDS:
                return False
            if cmd == Cmd.DUMP and L != EepromData.SIZE + 4:
                return False
            return True
        if typ == STATUS_SIGNAL:
            if L < 6:
                return False
            if n < 6:
                return None
            update, number, last = b[3], b[4], b[5]
            if update == TARGET_LIST:
                return (number, last, L) in (
                    (0, 1, STATUS_DATA_PER_PACKET + 6),
                    (1, 1, 80 - STATUS_DATA_PER_PACKET + 6),
                )
            return number <= last <= 4
        return False

    def _skip(self) -> None:
        del self._buf[0]
        self._st.bytes_skipped += 1
        if self._in_sync:
            self._in_sync = False
            self._st.resyncs += 1

    def feed(self, data: bytes) -> list[LegacyFrame | StatusFrame]:
        """Consume bytes; return the frames completed by them (never raises on bad bytes)."""
        self._buf += data
        out: list[LegacyFrame | StatusFrame] = []
        b = self._buf
        while b:
            ok = self._header_ok(b)
            if ok is None:
                break
            if not ok:
                self._skip()
                continue
            L = b[0]
            if len(b) < L:
                break
            raw = bytes(b[:L])
            del b[:L]
            self._in_sync = True
            self._st.frames += 1
            if raw[2] == STATUS_SIGNAL:
                sf = StatusFrame(raw[1], raw[3], raw[4], raw[5], raw[6:], raw)
                if self._emit_status:
                    out.append(sf)
                tl = self._assemble(sf)
                if tl is not None:
                    out.append(tl)
            else:
                out.append(ReplyFrame(raw[1], raw[2] == REPLY_SIGNAL_ACK, raw[3], raw[4:], raw))
        return out

    def _assemble(self, sf: StatusFrame) -> TargetList | None:
        if sf.update != TARGET_LIST:
            return None
        if sf.packet_number == 0:
            if sf.sender in self._pending:
                self._st.incomplete_updates += 1
            self._pending[sf.sender] = sf.data
            return None
        first = self._pending.pop(sf.sender, None)
        if first is None:
            self._st.incomplete_updates += 1
            return None
        targets = unpack_targets(first + sf.data)
        if not all(math.isfinite(t.magnitude_cm) and t.magnitude_cm >= 0.0 for t in targets):
            self._st.invalid_target_lists += 1
            return None
        self._st.target_lists += 1
        return TargetList(sf.sender, targets)


class LegacyCommandDecoder:
    """Host -> gateway command stream, split exactly as ``controller.ino`` does.

    The gateway appends bytes to ``Command[64]`` and flushes when the count equals
    ``Command[0]`` or reaches 63; the radio packet is ``Command[1:count]`` sent to address
    ``Command[1]``. Flushes shorter than 3 bytes carry no command and are counted as runts.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.runts = 0

    def feed(self, data: bytes) -> list[CommandFrame]:
        """Consume bytes; return the command frames the gateway would forward."""
        out: list[CommandFrame] = []
        for byte in data:
            self._buf.append(byte)
            n = len(self._buf)
            if n == self._buf[0] or n == 63:
                raw = bytes(self._buf)
                self._buf.clear()
                if n < 3:
                    self.runts += 1
                    continue
                self.frames += 1
                out.append(CommandFrame(raw[1], raw[2], raw[3:], raw))
        return out


def decode_drive_args(args: bytes) -> tuple[int, int] | None:
    """(right, left) speed units of a DRIVE frame, or None if the firmware would reject it."""
    if len(args) != _DRIVE.size:
        return None
    return _DRIVE.unpack(args)


__all__.append("decode_drive_args")
