"""Protocol v2 (specified in ``firmware/PROTOCOL.md``): COBS frames, CRC-32, sequence numbers, clocks.

Wire format: ``0x00 COBS(frame) 0x00``. A decoded frame is::

    0  u8   version (2)
    1  u8   type (see :class:`MsgType`)
    2  u8   src node (robots 2..254, gateway 1, host 0)
    3  u8   dst node (0 = broadcast / host)
    4  u16  seq, per source, +1 per new frame (retransmissions repeat it)
    6  u32  t_us, source clock in microseconds since boot (wraps after 71.6 min)
    10 ...  payload (0..242 bytes)
    -4 u32  CRC-32 (ISO-HDLC, as zlib.crc32) of bytes 0..-5

All integers little-endian. :class:`V2Decoder` is sans-I/O and never raises on input bytes.
"""

from __future__ import annotations

import struct
import zlib
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum

from ..core.errors import ProtocolError
from . import cobs
from .legacy import EepromData

__all__ = [
    "VERSION",
    "HEADER_SIZE",
    "CRC_SIZE",
    "MAX_FRAME",
    "MAX_PAYLOAD",
    "MAX_DETECTIONS",
    "HOST_ID",
    "GATEWAY_ID",
    "MsgType",
    "AckStatus",
    "Frame",
    "Heartbeat",
    "Config",
    "V2Detection",
    "ScanReport",
    "OdometryReport",
    "CommandMsg",
    "Ack",
    "Message",
    "crc32",
    "build_frame",
    "encode_frame",
    "encode_message",
    "parse_frame",
    "parse_message",
    "pack_message",
    "V2Decoder",
    "ClockSync",
]

VERSION = 2
HEADER_SIZE = 10
CRC_SIZE = 4
MAX_FRAME = 256
MAX_PAYLOAD = MAX_FRAME - HEADER_SIZE - CRC_SIZE
MAX_DETECTIONS = 16
MAX_ENCODED = cobs.max_encoded_length(MAX_FRAME)
HOST_ID = 0
GATEWAY_ID = 1

_HEADER = struct.Struct("<BBBBHI")
_CRC = struct.Struct("<I")


class MsgType(IntEnum):
    """Frame types (byte 1)."""

    HEARTBEAT = 0x01  #: robot -> host, 1 Hz and at boot
    CONFIG = 0x02  #: robot -> host, reply to DUMP (36-byte EEPROM_DATA, legacy layout)
    SCAN = 0x10  #: robot -> host, one completed half-sweep
    ODOMETRY = 0x11  #: robot -> host, executed step counts and rates
    COMMAND = 0x20  #: host -> robot
    ACK = 0x21  #: robot -> host, answer to a COMMAND


class AckStatus(IntEnum):
    """ACK status byte."""

    OK = 0
    BAD_ARGS = 1
    UNSUPPORTED = 2


@dataclass(frozen=True, slots=True)
class Frame:
    """One CRC-checked v2 frame."""

    version: int
    type: int
    src: int
    dst: int
    seq: int
    t_us: int  #: source clock, microseconds since its boot, mod 2**32
    payload: bytes
    duplicate: bool = False  #: same seq as the previous frame of this source (a retransmission)


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Liveness and mode (also a clock sample when the robot has nothing else to say)."""

    firmware_version: int = 0x0200  #: u16
    auto: bool = False  #: running attraction/repulsion (AUTO) rather than manual DRIVE
    verbose: bool = True  #: streaming scans
    battery_mv: int = 0  #: u16, 0 = unknown


@dataclass(frozen=True, slots=True)
class Config:
    """The robot's EEPROM_DATA (reply to DUMP)."""

    data: EepromData


@dataclass(frozen=True, slots=True)
class V2Detection:
    """One peak of a sweep, firmware units."""

    dt_us: int  #: sample time of the peak centre after ``sweep_start_us``, u32 us
    range_mm: int  #: u16, 0 = no range (saturated or uncalibrated)
    direction_cdeg: int  #: clockwise hundredths of a degree from forward, 0..35999
    bin: int  #: beacon channel index, u8 (255 = unknown)
    quality: int  #: peak quality 0..255 (255 = clean isolated peak)
    magnitude: float  #: raw peak strength (f32)


@dataclass(frozen=True, slots=True)
class ScanReport:
    """A completed half-sweep with per-detection sample times."""

    sweep_id: int  #: u16, +1 per half-sweep
    sweep_start_us: int  #: robot clock at the first sample, u32 us
    forward: bool  #: servo travelled in +pos direction
    detections: tuple[V2Detection, ...] = ()
    more: bool = False  #: more SCAN frames of this sweep follow (a radio packet holds 3 detections)


@dataclass(frozen=True, slots=True)
class OdometryReport:
    """Executed stepper motion at the frame's ``t_us`` (sent at 10 Hz and on every speed change)."""

    steps_right: int  #: cumulative executed steps since boot, i32, positive = forward
    steps_left: int
    rate_right_usps: int  #: executed step rate from t_us on, micro-steps per second, i32 (|rate| <= 2147 steps/s)
    rate_left_usps: int


@dataclass(frozen=True, slots=True)
class CommandMsg:
    """A host command; ``cmd`` and ``args`` use the legacy codes and layouts (legacy.Cmd)."""

    cmd: int
    args: bytes = b""


@dataclass(frozen=True, slots=True)
class Ack:
    """The robot's answer to the COMMAND frame with sequence number ``acked_seq``."""

    acked_seq: int
    cmd: int
    status: int = AckStatus.OK


Message = Heartbeat | Config | ScanReport | OdometryReport | CommandMsg | Ack

_HB = struct.Struct("<HBBH")
_SCAN_HEAD = struct.Struct("<HIBB")
_DET = struct.Struct("<IHHBBf")
_ODO = struct.Struct("<iiii")
_ACK = struct.Struct("<HBB")


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC (poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF) = zlib.crc32."""
    return zlib.crc32(data) & 0xFFFFFFFF


def build_frame(type_: int, src: int, dst: int, seq: int, t_us: int, payload: bytes = b"") -> bytes:
    """The unstuffed frame bytes (header + payload + CRC); ProtocolError if a field is out of range."""
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"v2 payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    for name, v, hi in (("type", type_, 0xFF), ("src", src, 0xFF), ("dst", dst, 0xFF), ("seq", seq, 0xFFFF)):
        if not 0 <= int(v) <= hi:
            raise ProtocolError(f"v2 {name} {v} out of range 0..{hi}")
    body = _HEADER.pack(VERSION, int(type_), int(src), int(dst), int(seq), int(t_us) & 0xFFFFFFFF) + bytes(payload)
    return body + _CRC.pack(crc32(body))


def encode_frame(type_: int, src: int, dst: int, seq: int, t_us: int, payload: bytes = b"") -> bytes:
    """Wire bytes of one frame: ``0x00 COBS(frame) 0x00``.

    The leading delimiter ends any garbage (or a truncated frame) the receiver holds, so a
    frame survives whatever preceded it; back-to-back delimiters cost nothing to a decoder.
    """
    return b"\x00" + cobs.encode(build_frame(type_, src, dst, seq, t_us, payload)) + b"\x00"


def pack_message(msg: Message) -> tuple[int, bytes]:
    """(type, payload bytes) of a message; ProtocolError on values that do not fit."""
    try:
        if isinstance(msg, Heartbeat):
            return MsgType.HEARTBEAT, _HB.pack(msg.firmware_version, int(msg.auto), int(msg.verbose), msg.battery_mv)
        if isinstance(msg, Config):
            return MsgType.CONFIG, msg.data.pack()
        if isinstance(msg, ScanReport):
            if len(msg.detections) > MAX_DETECTIONS:
                raise ProtocolError(f"a v2 scan carries at most {MAX_DETECTIONS} detections, got {len(msg.detections)}")
            out = bytearray(
                _SCAN_HEAD.pack(
                    msg.sweep_id & 0xFFFF,
                    msg.sweep_start_us & 0xFFFFFFFF,
                    int(msg.forward) | (int(msg.more) << 1),
                    len(msg.detections),
                )
            )
            for d in msg.detections:
                out += _DET.pack(d.dt_us, d.range_mm, d.direction_cdeg, d.bin, d.quality, d.magnitude)
            return MsgType.SCAN, bytes(out)
        if isinstance(msg, OdometryReport):
            return MsgType.ODOMETRY, _ODO.pack(msg.steps_right, msg.steps_left, msg.rate_right_usps, msg.rate_left_usps)
        if isinstance(msg, CommandMsg):
            return MsgType.COMMAND, bytes((msg.cmd,)) + bytes(msg.args)
        if isinstance(msg, Ack):
            return MsgType.ACK, _ACK.pack(msg.acked_seq, msg.cmd, msg.status)
    except (struct.error, ValueError) as exc:  # (bytes() raises ValueError for a command byte outside 0..255)
        raise ProtocolError(f"cannot encode {type(msg).__name__}: {exc}") from None
    raise ProtocolError(f"not a v2 message: {msg!r}")


def encode_message(msg: Message, src: int, dst: int, seq: int, t_us: int) -> bytes:
    """Wire bytes of one message."""
    typ, payload = pack_message(msg)
    return encode_frame(typ, src, dst, seq, t_us, payload)


def parse_frame(raw: bytes) -> Frame | None:
    """Check length, CRC and version of unstuffed bytes; the Frame or None."""
    if not HEADER_SIZE + CRC_SIZE <= len(raw) <= MAX_FRAME:
        return None
    if crc32(raw[:-CRC_SIZE]) != _CRC.unpack_from(raw, len(raw) - CRC_SIZE)[0]:
        return None
    ver, typ, src, dst, seq, t_us = _HEADER.unpack_from(raw)
    if ver != VERSION:
        return None
    return Frame(ver, typ, src, dst, seq, t_us, bytes(raw[HEADER_SIZE:-CRC_SIZE]))


def parse_message(frame: Frame) -> Message | None:
    """The typed payload of a frame, or None if the type is unknown or the payload malformed."""
    p = frame.payload
    t = frame.type
    try:
        if t == MsgType.HEARTBEAT and len(p) == _HB.size:
            fw, auto, verbose, mv = _HB.unpack(p)
            return Heartbeat(fw, bool(auto), bool(verbose), mv)
        if t == MsgType.CONFIG and len(p) == EepromData.SIZE:
            return Config(EepromData.unpack(p))
        if t == MsgType.SCAN and len(p) >= _SCAN_HEAD.size:
            sid, start, flags, n = _SCAN_HEAD.unpack_from(p)
            if n > MAX_DETECTIONS or len(p) != _SCAN_HEAD.size + n * _DET.size:
                return None
            dets = tuple(V2Detection(*_DET.unpack_from(p, _SCAN_HEAD.size + i * _DET.size)) for i in range(n))
            return ScanReport(sid, start, bool(flags & 1), dets, bool(flags & 2))
        if t == MsgType.ODOMETRY and len(p) == _ODO.size:
            return OdometryReport(*_ODO.unpack(p))
        if t == MsgType.COMMAND and len(p) >= 1:
            return CommandMsg(p[0], bytes(p[1:]))
        if t == MsgType.ACK and len(p) == _ACK.size:
            return Ack(*_ACK.unpack(p))
    except (struct.error, ProtocolError):
        return None
    return None


@dataclass
class _Counters:
    frames: int = 0
    crc_errors: int = 0
    cobs_errors: int = 0
    length_errors: int = 0
    version_errors: int = 0
    bytes_skipped: int = 0
    resyncs: int = 0
    sequence_gaps: int = 0
    duplicates: int = 0
    sequence_resets: int = 0
    last_seq: dict[int, int] = field(default_factory=dict)


class V2Decoder:
    """Sans-I/O v2 stream decoder: ``feed(bytes) -> list[Frame]``; never raises on input.

    Chunks between 0x00 delimiters are COBS-decoded and checked (length, CRC-32, version).
    A bad chunk costs its bytes (``bytes_skipped``); the next delimiter resynchronises, so at
    most the frame hit by the error (and, if a delimiter was hit, its neighbour) is lost.
    Sequence numbers are tracked per source: a jump of ``k > 1`` adds ``k - 1`` to
    ``sequence_gaps``; a repeat is a retransmission (``duplicate=True``, counted, still
    returned); a backward jump is a reboot (``sequence_resets``). The same bytes split at any
    boundaries give the same frames.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False
        self._in_sync = True
        self._c = _Counters()

    @property
    def stats(self) -> dict[str, int]:
        """Counters (frames, crc_errors, bytes_skipped, resyncs, sequence_gaps, ...)."""
        c = self._c
        return {
            "frames": c.frames,
            "crc_errors": c.crc_errors,
            "bytes_skipped": c.bytes_skipped,
            "resyncs": c.resyncs,
            "sequence_gaps": c.sequence_gaps,
            "cobs_errors": c.cobs_errors,
            "length_errors": c.length_errors,
            "version_errors": c.version_errors,
            "duplicates": c.duplicates,
            "sequence_resets": c.sequence_resets,
            "buffered_bytes": len(self._buf),
        }

    def _bad(self, n: int) -> None:
        self._c.bytes_skipped += n
        if self._in_sync:
            self._in_sync = False
            self._c.resyncs += 1

    def feed(self, data: bytes) -> list[Frame]:
        """Consume bytes; return the frames they complete."""
        out: list[Frame] = []
        buf = self._buf
        buf += data
        start = 0
        while True:
            idx = buf.find(0, start)
            if idx == -1:
                break
            chunk = bytes(buf[start:idx]) if idx > start else b""
            start = idx + 1
            if self._discarding:
                self._discarding = False
                self._bad(len(chunk) + 1)
                continue
            if not chunk:
                continue  # back-to-back delimiters are allowed (a sender may flush with 0x00)
            f = self._chunk(chunk)
            if f is not None:
                out.append(f)
        del buf[:start]
        if len(buf) > MAX_ENCODED:
            # no valid frame is this long: drop it now (bounded memory) and the rest up to the next 0x00; one
            # overlong run is one length error however it was split into feeds (as in the firmware's receiver)
            if not self._discarding:
                self._c.length_errors += 1
            self._bad(len(buf))
            buf.clear()
            self._discarding = True
        return out

    def _chunk(self, chunk: bytes) -> Frame | None:
        c = self._c
        if len(chunk) > MAX_ENCODED:
            c.length_errors += 1
            self._bad(len(chunk) + 1)
            return None
        raw = cobs.decode_chunk(chunk)
        if raw is None:
            c.cobs_errors += 1
            self._bad(len(chunk) + 1)
            return None
        if not HEADER_SIZE + CRC_SIZE <= len(raw) <= MAX_FRAME:
            c.length_errors += 1
            self._bad(len(chunk) + 1)
            return None
        if crc32(raw[:-CRC_SIZE]) != _CRC.unpack_from(raw, len(raw) - CRC_SIZE)[0]:
            c.crc_errors += 1
            self._bad(len(chunk) + 1)
            return None
        ver, typ, src, dst, seq, t_us = _HEADER.unpack_from(raw)
        if ver != VERSION:
            c.version_errors += 1
            self._bad(len(chunk) + 1)
            return None
        self._in_sync = True
        c.frames += 1
        dup = False
        last = c.last_seq.get(src)
        if last is not None:
            diff = (seq - last) & 0xFFFF
            if diff == 0:
                dup = True
                c.duplicates += 1
            elif diff < 0x8000:
                c.sequence_gaps += diff - 1
            else:
                c.sequence_resets += 1
        c.last_seq[src] = seq
        return Frame(ver, typ, src, dst, seq, t_us, raw[HEADER_SIZE:-CRC_SIZE], dup)


class ClockSync:
    """Host-clock offset of one source clock from (host arrival, source timestamp) pairs.

    The source clock (u32 microseconds) is unwrapped; the offset is the minimum of
    ``t_host - t_source`` over the last ``window`` samples: transport delay is positive, so
    the minimum is the fixed part of the delay plus the true offset, and a moving window
    follows the crystal's drift (50 ppm = 3 ms per minute). :meth:`to_host` maps any source
    timestamp (e.g. a detection's sample time) to host seconds.
    """

    def __init__(self, window: int = 64) -> None:
        self._samples: deque[float] = deque(maxlen=window)
        self._wraps = 0
        self._last_us: int | None = None
        self.offset_s: float | None = None

    def unwrap(self, t_us: int) -> float:
        """Source timestamp (u32 us) -> source seconds since boot, continuing across wraps."""
        if self._last_us is not None and t_us < self._last_us and self._last_us - t_us > 0x80000000:
            self._wraps += 1
        self._last_us = t_us
        return (self._wraps * 2**32 + t_us) * 1e-6

    def observe(self, t_host_s: float, t_us: int) -> float:
        """Add one sample; returns the source time in host seconds under the updated offset."""
        t_src = self.unwrap(t_us)
        self._samples.append(t_host_s - t_src)
        self.offset_s = min(self._samples)
        return t_src + self.offset_s

    def to_host(self, t_src_s: float) -> float:
        """Source seconds (unwrapped) -> host seconds (requires one observation first)."""
        return t_src_s + (self.offset_s or 0.0)

    def source_seconds(self, t_us: int) -> float:
        """Source u32 timestamp near the last observed one -> unwrapped source seconds (no state change)."""
        base = self._wraps * 2**32
        if self._last_us is not None:
            d = (t_us - self._last_us) & 0xFFFFFFFF
            delta = d - 2**32 if d >= 0x80000000 else d
            return (base + self._last_us + delta) * 1e-6
        return (base + t_us) * 1e-6
