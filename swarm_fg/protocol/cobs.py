"""Consistent Overhead Byte Stuffing (Cheshire & Baker 1999): frames without 0x00 bytes.

``encode(data)`` never contains 0x00, so 0x00 can delimit frames on the wire; the overhead
is one byte per started 254-byte block (plus the delimiter the caller appends).
"""

from __future__ import annotations

__all__ = ["encode", "decode", "decode_chunk", "max_encoded_length"]


def max_encoded_length(n: int) -> int:
    """Largest COBS encoding of ``n`` bytes (without the delimiter)."""
    return n + n // 254 + 1


def encode(data: bytes) -> bytes:
    """COBS-encode ``data``; the result has no 0x00 byte (canonical form: no block after a final 0xFF block)."""
    out = bytearray()
    parts = bytes(data).split(b"\x00")
    last = len(parts) - 1
    for idx, part in enumerate(parts):
        while len(part) >= 254:
            out.append(0xFF)
            out += part[:254]
            part = part[254:]
            if not part and idx == last:
                return bytes(out)
        out.append(len(part) + 1)
        out += part
    return bytes(out)


def decode(data: bytes) -> bytes | None:
    """Inverse of :func:`encode`; None if ``data`` is not valid COBS (a 0x00 byte, a code past the end)."""
    out = bytearray()
    i = 0
    n = len(data)
    if n == 0:
        return None
    while i < n:
        code = data[i]
        if code == 0:
            return None
        end = i + code
        if end > n:
            return None
        block = data[i + 1 : end]
        if 0 in block:
            return None
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def decode_chunk(data: bytes) -> bytes | None:
    """:func:`decode` for bytes already split at 0x00 delimiters (so known to hold no 0x00)."""
    n = len(data)
    if n == 0:
        return None
    parts = []
    i = 0
    while True:
        code = data[i]
        end = i + code
        if end > n:
            return None
        parts.append(data[i + 1 : end])
        if end == n:
            return b"".join(parts) if code == 0xFF or len(parts) > 1 else parts[0]
        if code != 0xFF:
            parts.append(b"\x00")
        i = end
