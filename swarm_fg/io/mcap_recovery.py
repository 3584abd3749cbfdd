"""Reading an MCAP file's data past damage.

:class:`DataScan` walks the data section record by record. Each Chunk is accepted only when
its framing agrees with itself (record length = header fields + data length), its data
decompresses and its uncompressed CRC checks; a chunk that fails is skipped whole. When a
record's framing (opcode, length) is damaged the walk resynchronises at the next chunk: from
the summary's ChunkIndex records when the summary is intact (its CRC checks and its offsets fit
this file), otherwise by scanning forward for a Chunk record that passes the same checks.
A clean file is read in one pass without any scan.

Everything here works on the file's bytes and raises nothing but :class:`RecordError` from its
helpers (caught inside); :class:`DataScan` itself never raises.

Why one module of ~650 lines: the record walk, the chunk checks and the two ways to resynchronise
are one state machine over the same byte offsets; split apart, each piece would need the others'
internals. Decoding the accepted records into events is io/log/reader.py's job.
"""

from __future__ import annotations

import bisect
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from mcap.records import Channel, Message, Schema

from ..core.run import Gap

__all__ = ["GoodChunk", "Summary", "DataScan", "read_summary", "summary_expected", "find_metadata", "MCAP_MAGIC"]

MCAP_MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_DATA_END = 0x07, 0x08, 0x0B, 0x0F
#: data-section records a reader of events passes over: attachments, metadata
_DATA_SKIPPABLE = frozenset({0x09, 0x0C})
#: records of the summary section (passed over when walking it)
_SUMMARY_RECORDS = frozenset({0x03, 0x04, 0x08, 0x0A, 0x0B, 0x0D, 0x0E})
_FOOTER_SIZE = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END_SIZE = 1 + 8 + 4
_CHUNK_FIXED = 1 + 8 + 8 + 8 + 8 + 4 + 4  # up to and including the compression name's length
_MAX_RATIO = 1000  # largest uncompressed/compressed size believed for a chunk
_COMPRESSIONS = ("zstd", "lz4", "")
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"

_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


class RecordError(ValueError):
    """A record that does not parse or whose checks fail; the message says which."""


@dataclass
class GoodChunk:
    """Records read from one chunk (or one top-level record) at file bytes [start, end)."""

    start: int
    end: int
    records: list[Any]  #: mcap Schema, Channel and Message records in file order
    t_min_ns: int | None  #: earliest message log time, ns (None: no messages)
    t_max_ns: int | None  #: latest message log time, ns


@dataclass
class ChunkIndexEntry:
    """What a summary's ChunkIndex record says of one chunk (byte offsets, ns)."""

    start: int
    length: int
    t_start_ns: int
    t_end_ns: int
    message_index_offsets: list[int]
    message_index_length: int


@dataclass
class Summary:
    """A summary section whose CRC checked (or that carries no CRC)."""

    start: int  #: byte offset of its first record
    schemas: list[Schema] = field(default_factory=list)
    channels: list[Channel] = field(default_factory=list)
    chunks: list[ChunkIndexEntry] = field(default_factory=list)
    message_count: int | None = None  #: from its Statistics record
    #: its chunk offsets fit this file (it sits where the footer says); False when the file
    #: has shifted (bytes inserted or removed before the summary)
    indexed: bool = True


def _str_at(buf: Any, off: int, end: int) -> tuple[str, int]:
    """A u32-length-prefixed UTF-8 string at ``off`` of ``buf`` (not past ``end``): (text, next offset)."""
    if off + 4 > end:
        raise RecordError("string length runs past its record")
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if off + n > end:
        raise RecordError("string runs past its record")
    try:
        return bytes(buf[off : off + n]).decode("utf-8"), off + n
    except UnicodeDecodeError:
        raise RecordError("string is not UTF-8") from None


def _schema(buf: Any, off: int, end: int) -> Schema:
    """The Schema record body at [off, end)."""
    if off + 2 > end:
        raise RecordError("schema record too short")
    (sid,) = struct.unpack_from("<H", buf, off)
    name, off = _str_at(buf, off + 2, end)
    encoding, off = _str_at(buf, off, end)
    if off + 4 > end:
        raise RecordError("schema record too short")
    (n,) = _U32.unpack_from(buf, off)
    if off + 4 + n != end:
        raise RecordError("schema data length disagrees with its record")
    return Schema(id=sid, name=name, encoding=encoding, data=bytes(buf[off + 4 : end]))


def _channel(buf: Any, off: int, end: int) -> Channel:
    """The Channel record body at [off, end)."""
    if off + 4 > end:
        raise RecordError("channel record too short")
    cid, sid = struct.unpack_from("<HH", buf, off)
    topic, off = _str_at(buf, off + 4, end)
    encoding, off = _str_at(buf, off, end)
    if off + 4 > end:
        raise RecordError("channel record too short")
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if off + n != end:
        raise RecordError("channel metadata length disagrees with its record")
    metadata = {}
    while off < end:
        key, off = _str_at(buf, off, end)
        metadata[key], off = _str_at(buf, off, end)
    return Channel(id=cid, topic=topic, message_encoding=encoding, metadata=metadata, schema_id=sid)


def chunk_records(data: bytes) -> tuple[list[Any], int | None, int | None]:
    """The records of a chunk's uncompressed ``data``: (Schema/Channel/Message records, earliest
    and latest message log time in ns or None). Raises RecordError when a record's framing fails."""
    out: list[Any] = []
    pos, n = 0, len(data)
    t_min = t_max = None
    while pos < n:
        if pos + 9 > n:
            raise RecordError("chunk ends inside a record header")
        op = data[pos]
        (length,) = _U64.unpack_from(data, pos + 1)
        body, end = pos + 9, pos + 9 + length
        if end > n:
            raise RecordError("record runs past its chunk")
        if op == OP_MESSAGE:
            if length < 22:
                raise RecordError("message record too short")
            ch, seq, lt, pt = _MSG_HEAD.unpack_from(data, body)
            out.append(Message(channel_id=ch, sequence=seq, log_time=lt, publish_time=pt, data=data[body + 22 : end]))
            if t_min is None or lt < t_min:
                t_min = lt
            if t_max is None or lt > t_max:
                t_max = lt
        elif op == OP_SCHEMA:
            out.append(_schema(data, body, end))
        elif op == OP_CHANNEL:
            out.append(_channel(data, body, end))
        pos = end
    return out, t_min, t_max


@dataclass
class _Frame:
    """A Chunk record whose framing agrees with itself (byte offsets into the file)."""

    start: int
    end: int
    compression: str
    data_start: int
    uncompressed_size: int
    crc: int


def chunk_frame(raw: bytes, pos: int, limit: int) -> _Frame | None:
    """The Chunk record at ``pos`` when its opcode, length and header fields agree and it ends
    by byte ``limit``; else None."""
    if pos + _CHUNK_FIXED > limit or raw[pos] != OP_CHUNK:
        return None
    (length,) = _U64.unpack_from(raw, pos + 1)
    end = pos + 9 + length
    if end > limit:
        return None
    usize, crc, name_len = struct.unpack_from("<QII", raw, pos + 25)
    if name_len > 16:
        return None
    name_end = pos + _CHUNK_FIXED + name_len
    if name_end + 8 > end:
        return None
    (data_len,) = _U64.unpack_from(raw, name_end)
    if name_end + 8 + data_len != end:
        return None
    compression = raw[pos + _CHUNK_FIXED : name_end].decode("ascii", "replace")
    return _Frame(pos, end, compression, name_end + 8, usize, crc)


def _decompress(raw: bytes, frame: _Frame) -> bytes:
    """A chunk's uncompressed data. Raises RecordError for an unknown compression or data
    that does not decompress."""
    data = raw[frame.data_start : frame.end]
    cap = max(1 << 20, _MAX_RATIO * len(data))
    if frame.compression == "":
        return data
    if frame.compression == "zstd":
        import zstandard

        if not data.startswith(_ZSTD_MAGIC):
            raise RecordError("chunk data is not a zstd frame")
        try:
            size = zstandard.frame_content_size(data)
            if size > cap or (size < 0 and frame.uncompressed_size > cap):
                raise RecordError("chunk's uncompressed size is implausible")
            return zstandard.decompress(data, max_output_size=frame.uncompressed_size if size < 0 else 0)
        except zstandard.ZstdError as exc:
            raise RecordError(f"zstd: {exc}") from None
    if frame.compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise RecordError("chunk is lz4-compressed and lz4 is not installed") from None
        try:
            return lz4.frame.decompress(data)
        except RuntimeError as exc:
            raise RecordError(f"lz4: {exc}") from None
    raise RecordError(f"unknown chunk compression {frame.compression!r}")


def read_chunk(raw: bytes, frame: _Frame) -> GoodChunk:
    """Decompress, CRC-check (when the chunk has a CRC) and parse a framed chunk.
    Raises RecordError when any of that fails."""
    data = _decompress(raw, frame)
    if frame.crc != 0 and zlib.crc32(data) != frame.crc:
        raise RecordError("chunk CRC mismatch")
    records, t_min, t_max = chunk_records(data)
    return GoodChunk(frame.start, frame.end, records, t_min, t_max)


def _footer_at(raw: bytes) -> tuple[int, int, int] | None:
    """(summary_start, summary_offset_start, summary_crc) of the footer that ends the file, or
    None when the file does not end with a footer record and the magic."""
    n = len(raw)
    fpos = n - len(MCAP_MAGIC) - _FOOTER_SIZE
    if fpos < len(MCAP_MAGIC) or not raw.endswith(MCAP_MAGIC) or raw[fpos] != OP_FOOTER:
        return None
    if _U64.unpack_from(raw, fpos + 1)[0] != 20:
        return None
    return struct.unpack_from("<QQI", raw, fpos + 9)


def summary_expected(raw: bytes) -> bool:
    """Whether the file ends with a footer that says a summary section exists."""
    footer = _footer_at(raw)
    return footer is not None and footer[0] != 0


def _summary_crc_ok(raw: bytes, start: int, crc: int) -> bool:
    """Whether the summary starting at byte ``start`` matches the footer's ``crc``."""
    fpos = len(raw) - len(MCAP_MAGIC) - _FOOTER_SIZE
    view = memoryview(raw)
    return zlib.crc32(view[fpos : fpos + 25], zlib.crc32(view[start:fpos])) == crc


def _chunk_index(raw: bytes, off: int, end: int) -> ChunkIndexEntry:
    """The ChunkIndex record body at [off, end)."""
    if off + 36 > end:
        raise RecordError("chunk index too short")
    t0, t1, start, length, n = struct.unpack_from("<QQQQI", raw, off)
    off += 36
    if n % 10 or off + n + 8 > end:
        raise RecordError("chunk index offsets disagree with its record")
    offsets = [struct.unpack_from("<Q", raw, off + k + 2)[0] for k in range(0, n, 10)]
    (mi_len,) = _U64.unpack_from(raw, off + n)
    return ChunkIndexEntry(start, length, t0, t1, offsets, mi_len)


def _parse_summary(raw: bytes, start: int, end: int) -> Summary:
    """The records of a summary section at bytes [start, end). Raises RecordError."""
    out = Summary(start)
    pos = start
    while pos < end:
        if pos + 9 > end:
            raise RecordError("summary ends inside a record header")
        op = raw[pos]
        (length,) = _U64.unpack_from(raw, pos + 1)
        body, rec_end = pos + 9, pos + 9 + length
        if rec_end > end:
            raise RecordError("summary record runs past the footer")
        if op == OP_SCHEMA:
            out.schemas.append(_schema(raw, body, rec_end))
        elif op == OP_CHANNEL:
            out.channels.append(_channel(raw, body, rec_end))
        elif op == OP_CHUNK_INDEX:
            out.chunks.append(_chunk_index(raw, body, rec_end))
        elif op == OP_STATISTICS and length >= 8:
            out.message_count = _U64.unpack_from(raw, body)[0]
        pos = rec_end
    return out


def _data_end_before(raw: bytes, start: int) -> bool:
    """Whether the DataEnd record's opcode sits where a DataEnd ending at byte ``start`` (where a
    summary section begins) would start."""
    pos = start - _DATA_END_SIZE
    return len(MCAP_MAGIC) <= pos < len(raw) and raw[pos] == OP_DATA_END


def read_summary(raw: bytes) -> Summary | None:
    """The file's summary section when it is intact, else None.

    The summary is taken from where the footer says it starts when its CRC checks there; else,
    right after a DataEnd record near the end (the file has shifted: its schemas, channels and
    statistics are good, its chunk offsets are not, so ``indexed`` is False).
    """
    footer = _footer_at(raw)
    if footer is None:
        return None
    start, _, crc = footer
    fpos = len(raw) - len(MCAP_MAGIC) - _FOOTER_SIZE
    if start == 0:
        return None
    candidates = []
    if len(MCAP_MAGIC) <= start <= fpos:
        candidates.append((start, True))
    if crc != 0:
        # a DataEnd record (opcode, length 4) right before the summary: the last few in the file
        pat = bytes([OP_DATA_END]) + _U64.pack(4)
        hit = fpos
        for _ in range(4):
            hit = raw.rfind(pat, len(MCAP_MAGIC), hit)
            if hit < 0:
                break
            if hit + _DATA_END_SIZE != start:
                candidates.append((hit + _DATA_END_SIZE, False))
    for s, at_footer in candidates:
        if crc != 0 and not _summary_crc_ok(raw, s, crc):
            continue
        try:
            summary = _parse_summary(raw, s, fpos)
        except RecordError:
            continue
        summary.indexed = at_footer and _data_end_before(raw, s)
        return summary
    return None


def _message_count(raw: bytes, entry: ChunkIndexEntry) -> int | None:
    """Messages in an indexed chunk, from its MessageIndex records; None when one does not parse."""
    total = 0
    for off in entry.message_index_offsets:
        if off + 15 > len(raw) or raw[off] != OP_MESSAGE_INDEX:
            return None
        (length,) = _U64.unpack_from(raw, off + 1)
        (n,) = _U32.unpack_from(raw, off + 11)
        if length != 6 + n or n % 16:
            return None
        total += n // 16
    return total


class DataScan:
    """The readable chunks of an MCAP file, in file order, and the gaps between them.

    Iterate once for :class:`GoodChunk` items; afterwards :attr:`gaps` lists what was lost,
    :attr:`truncated` says whether the data section was cut short (no DataEnd record reached),
    :attr:`bytes_read` is the end of the last record read, :attr:`footer_ok` whether the walk
    ended at the file's footer (or at the DataEnd an intact summary follows) and
    :attr:`data_crc_fault` a data-section CRC mismatch.
    Top-level Schema/Channel/Message records (a file without chunks) come as one-record items.
    """

    def __init__(self, raw: bytes, summary: Summary | None) -> None:
        self.raw = raw
        self.summary = summary
        self.gaps: list[Gap] = []
        self.truncated = True
        self.footer_ok = False
        self.bytes_read = len(MCAP_MAGIC)
        self.data_crc_fault = ""  #: set when DataEnd's data-section CRC does not match
        self._starts: list[int] = []
        self._data_end: int | None = None  # where DataEnd sits, known from an intact summary right after it
        if summary is not None and _data_end_before(raw, summary.start):
            self._data_end = summary.start - _DATA_END_SIZE
        self._indexed = summary is not None and summary.indexed and self._data_end is not None
        if self._indexed:
            self._starts = sorted({c.start for c in summary.chunks if len(MCAP_MAGIC) <= c.start < self._data_end})
        self._chunked = bool(self._starts)
        self._seen_data_end: int | None = None
        self._open_gap: Gap | None = None
        self._chunks_in_gap = 0
        self._scanned: tuple[int, GoodChunk] | None = None
        self._last_t_ns = -1  # latest message log time read so far, ns
        self._t_before_item = -1  # the same before the last item yielded

    # ------------------------------------------------------------------ walk
    def __iter__(self) -> Iterator[GoodChunk]:
        raw = self.raw
        n = len(raw)
        limit = self._data_end if self._data_end is not None else n
        pos = len(MCAP_MAGIC)
        while pos < n:
            if self._scanned is not None and self._scanned[0] == pos:
                good = self._scanned[1]
                self._scanned = None
                yield from self._accept(good)
                pos = good.end
                continue
            if self._data_end is not None and pos == self._data_end:
                if not self._end_of_data(pos):
                    # the intact summary says the data section ends here: only the DataEnd record is damaged
                    self._seen_data_end = pos
                    self.truncated = False
                    self._damage(pos, min(n, pos + _DATA_END_SIZE), f"damaged DataEnd record at byte {pos}", chunks=0)
                    self._finish(n)
                return
            kind, end, reason = self._step(pos, limit)
            if kind == "chunk":
                frame = chunk_frame(raw, pos, limit)
                assert frame is not None
                try:
                    good = read_chunk(raw, frame)
                except RecordError as exc:
                    self._damage(pos, frame.end, str(exc), chunks=1)
                    pos = frame.end
                    continue
                yield from self._accept(good)
                pos = good.end
            elif kind == "record":
                good = self._top_level(pos, end)
                if good is None:
                    self._damage(pos, end, f"record at byte {pos} does not parse", chunks=0)
                else:
                    yield from self._accept(good)
                self.bytes_read = pos = end
            elif kind == "skip":
                self.bytes_read = pos = end
            elif kind == "data_end":
                if self._end_of_data(pos):
                    return
                self.bytes_read = pos = end
            elif kind == "footer":
                self.footer_ok = True
                self._close_gap()
                self.bytes_read = n
                return
            else:
                nxt = self._resync(pos, limit)
                self._damage(pos, n if nxt is None else nxt, reason, chunks=0)
                if nxt is None:
                    break
                pos = nxt
        self._finish(n)

    def _step(self, pos: int, limit: int) -> tuple[str, int, str]:
        """Classify the record at ``pos``: (kind, end offset, reason when "broken")."""
        raw, n = self.raw, len(self.raw)
        if pos + 9 > n:
            return "broken", n, "file ends inside a record header"
        op = raw[pos]
        (length,) = _U64.unpack_from(raw, pos + 1)
        end = pos + 9 + length
        if end > n:
            return "broken", n, f"record at byte {pos} runs past the end of the file"
        nxt = self._next_start(pos + 1)
        if nxt is not None and end > nxt:
            return "broken", end, f"record at byte {pos} overlaps the chunk at byte {nxt}"
        if op != OP_CHUNK and self._next_start(pos) == pos != self._data_end:
            return "broken", end, f"damaged opcode 0x{op:02x} at the chunk at byte {pos}"
        if op == OP_CHUNK:
            if chunk_frame(raw, pos, limit) is None:
                return "broken", end, f"chunk at byte {pos} has inconsistent framing"
            return "chunk", end, ""
        if op == OP_MESSAGE_INDEX:
            ok = length >= 6 and (length - 6) % 16 == 0 and _U32.unpack_from(raw, pos + 11)[0] == length - 6
            return ("skip" if ok else "broken"), end, f"bad message index at byte {pos}"
        if op in _DATA_SKIPPABLE or (op == OP_HEADER and pos == len(MCAP_MAGIC)):
            return "skip", end, ""
        if self._seen_data_end is not None and op in _SUMMARY_RECORDS:
            return "skip", end, ""
        if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE) and not self._chunked and self._seen_data_end is None:
            return "record", end, ""
        if op == OP_DATA_END and length == 4:
            return "data_end", end, ""
        if op == OP_FOOTER and length == 20 and end == n - len(MCAP_MAGIC) and raw.endswith(MCAP_MAGIC):
            return "footer", end, ""
        return "broken", end, f"unknown record opcode 0x{op:02x} at byte {pos}"

    def _next_start(self, pos: int) -> int | None:
        """The first indexed chunk start at or after byte ``pos`` (None: none left or no index)."""
        k = bisect.bisect_left(self._starts, pos)
        if k < len(self._starts):
            return self._starts[k]
        return self._data_end

    def _top_level(self, pos: int, end: int) -> GoodChunk | None:
        """A top-level Schema/Channel/Message record as a one-record item (None when it does not parse)."""
        raw = self.raw
        try:
            op = raw[pos]
            if op == OP_MESSAGE:
                records, t0, t1 = chunk_records(raw[pos:end])
                return GoodChunk(pos, end, records, t0, t1)
            rec = _schema(raw, pos + 9, end) if op == OP_SCHEMA else _channel(raw, pos + 9, end)
            return GoodChunk(pos, end, [rec], None, None)
        except (RecordError, struct.error):
            return None

    def _accept(self, good: GoodChunk) -> Iterator[GoodChunk]:
        """Close any open gap before a good item, note where reading got to, yield the item."""
        if good.start >= len(MCAP_MAGIC) and self.raw[good.start] == OP_CHUNK:
            self._chunked = True
        if self._open_gap is not None:
            self._open_gap.t_after_s = None if good.t_min_ns is None else good.t_min_ns / 1e9
        self._close_gap()
        self._t_before_item = self._last_t_ns
        if good.t_max_ns is not None and good.t_max_ns > self._last_t_ns:
            self._last_t_ns = good.t_max_ns
        self.bytes_read = good.end
        yield good

    def _end_of_data(self, pos: int) -> bool:
        """At a DataEnd record: check the data-section CRC; True when the data section is over
        (the summary is known to follow), False to walk on (the summary cannot be trusted)."""
        raw = self.raw
        if pos + _DATA_END_SIZE > len(raw) or raw[pos] != OP_DATA_END:
            return False
        self.truncated = False
        self._seen_data_end = pos
        (crc,) = _U32.unpack_from(raw, pos + 9)
        if crc != 0 and zlib.crc32(memoryview(raw)[:pos]) != crc:
            self.data_crc_fault = f"CRCValidationError: data section CRC mismatch (expected {crc:#010x})"
        self.bytes_read = pos + _DATA_END_SIZE
        if self._data_end == pos:
            self.footer_ok = True
            self._close_gap()
            self._finish(len(raw))
            return True
        self._close_gap()
        return False

    @property
    def last_time_s(self) -> float | None:
        """Log time of the latest message read so far, s (None: none yet)."""
        return self._last_t_ns / 1e9 if self._last_t_ns >= 0 else None

    def reject(self, good: GoodChunk, reason: str) -> None:
        """Count the item just yielded as damaged after all (its content does not decode)."""
        self._last_t_ns = self._t_before_item
        self._damage(good.start, good.end, reason, chunks=1 if self.raw[good.start] == OP_CHUNK else 0)

    # ------------------------------------------------------------ damage
    def _damage(self, start: int, end: int, reason: str, chunks: int) -> None:
        """Record bytes [start, end) as unreadable (merged into the open gap when no good data came between)."""
        gap = self._open_gap
        if gap is None:
            gap = Gap(start, end, reason, chunks=0, in_summary=self._seen_data_end is not None)
            gap.t_before_s = self._last_t_ns / 1e9 if self._last_t_ns >= 0 else None
            self._open_gap = gap
        gap.end = max(gap.end, end)
        gap.chunks = (gap.chunks or 0) + chunks + self._chunks_in_gap
        self._chunks_in_gap = 0

    def _close_gap(self) -> None:
        """Finish the open gap (if any) and add it to :attr:`gaps`."""
        gap = self._open_gap
        if gap is None:
            return
        self._open_gap = None
        if self._indexed and not gap.in_summary:
            lost = [c for c in self.summary.chunks if gap.start <= c.start < gap.end]
            gap.chunks = len(lost)
            counts = [_message_count(self.raw, c) for c in lost]
            gap.messages = None if None in counts else sum(counts)  # type: ignore[arg-type]
            if lost and gap.t_before_s is None:
                gap.t_before_s = min(c.t_start_ns for c in lost) / 1e9
            if lost and gap.t_after_s is None and gap.end >= (self._data_end or 0):
                gap.t_after_s = max(c.t_end_ns for c in lost) / 1e9
        elif gap.in_summary:
            gap.chunks = gap.messages = 0
        elif gap.chunks == 0:
            # framing broke at this record: a chunk's when its opcode still says so; otherwise unknown
            gap.chunks = 1 if self.raw[gap.start] == OP_CHUNK else None
        self.gaps.append(gap)

    def _finish(self, n: int) -> None:
        """At the end of the walk: a gap still open at the end of a cut file is the truncation, not damage."""
        gap = self._open_gap
        if gap is not None and self.truncated and gap.end >= n and not gap.in_summary and self.summary is None:
            self.bytes_read = min(self.bytes_read, gap.start)
            self._open_gap = None
            if gap.chunks:
                self._open_gap = gap  # chunks were found damaged in it: that is damage too
        self._close_gap()

    # ------------------------------------------------------------ resync
    def _resync(self, pos: int, limit: int) -> int | None:
        """Byte offset where reading resumes after a broken record at ``pos``: the next indexed
        chunk (or DataEnd) when the summary's index is usable, else the next chunk found by
        scanning; None when nothing readable follows."""
        if self._indexed:
            k = bisect.bisect_right(self._starts, pos)
            if k < len(self._starts):
                return self._starts[k]
        else:
            found = self._scan(pos + 1, limit)
            if found is not None:
                return found
        if self._data_end is not None:
            return self._data_end if self._data_end > pos else None
        return self._find_data_end(pos + 1)

    def _find_data_end(self, pos: int) -> int | None:
        """The first DataEnd-like record (opcode, length 4) at or after ``pos``, or None: where
        a walk that found no further chunk goes on (the summary section follows it). Only in a
        file that ends with the magic: a cut file has no DataEnd to find."""
        if not self.raw.endswith(MCAP_MAGIC):
            return None
        hit = self.raw.find(bytes([OP_DATA_END]) + _U64.pack(4), pos)
        return None if hit < 0 else hit

    def _scan(self, pos: int, limit: int) -> int | None:
        """The first offset at or after ``pos`` holding a Chunk record that frames, decompresses
        and CRC-checks (decoded once: kept for the walk); None when there is none. Chunk
        headers that frame but fail are counted into the open gap."""
        raw = self.raw
        op = bytes([OP_CHUNK])
        while True:
            pos = raw.find(op, pos, limit)
            if pos < 0:
                return None
            frame = chunk_frame(raw, pos, limit)
            if frame is not None and frame.compression in _COMPRESSIONS:
                try:
                    good = read_chunk(raw, frame)
                except RecordError:
                    self._chunks_in_gap += 1
                else:
                    self._scanned = (pos, good)
                    return pos
            pos += 1


def find_metadata(raw: bytes, name: str) -> dict[str, str] | None:
    """The key-value map of the first intact Metadata record called ``name`` anywhere in ``raw``.

    Found by its name's bytes, not by walking the file, so it works whatever else is damaged: a
    candidate counts only when the opcode, record length, name and map lengths all agree and every
    string decodes.
    """
    needle = struct.pack("<I", len(name.encode())) + name.encode()
    pos = raw.find(needle)
    while pos >= 0:
        start = pos - 9
        if start >= 0 and raw[start] == 0x0C:
            parsed = _metadata_at(raw, start, len(needle))
            if parsed is not None:
                return parsed
        pos = raw.find(needle, pos + 1)
    return None


def _metadata_at(raw: bytes, start: int, name_bytes: int) -> dict[str, str] | None:
    """The map of a Metadata record at ``start`` whose name field is ``name_bytes`` long, or None."""
    (length,) = struct.unpack_from("<Q", raw, start + 1)
    body = start + 9
    end = body + length
    if end > len(raw) or length < name_bytes + 4:
        return None
    (map_len,) = struct.unpack_from("<I", raw, body + name_bytes)
    at, map_end = body + name_bytes + 4, body + name_bytes + 4 + map_len
    if map_end != end:
        return None
    out: dict[str, str] = {}
    try:
        while at < map_end:
            strings = []
            for _ in range(2):
                (n,) = struct.unpack_from("<I", raw, at)
                if at + 4 + n > map_end:
                    return None
                strings.append(raw[at + 4 : at + 4 + n].decode())
                at += 4 + n
            out[strings[0]] = strings[1]
    except (struct.error, UnicodeDecodeError):
        return None
    return out
