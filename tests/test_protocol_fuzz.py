"""Fuzzing the decoders: byte flips, drops, insertions, truncation and garbage.

v2 claims (checked on 12 000 seeded cases): the decoder never raises; every frame whose own
``0x00 COBS 0x00`` bytes survived is recovered; no frame that differs from a sent one is
accepted; so after any damage it is back in sync at the next intact frame. Splitting a
stream at any byte boundaries gives the same frames and counters (hypothesis).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_fg.protocol import legacy, v2
from swarm_fg.protocol.legacy import LegacyTarget

N_CASES = 12_000
OPS = ("flip", "drop", "insert", "truncate", "garbage")


def _random_frame(rng: np.random.Generator, seq: int) -> bytes:
    n = (0, 4, 16, 40, 100, v2.MAX_PAYLOAD)[int(rng.integers(6))]
    vals = rng.integers(0, 256, n, dtype=np.uint8)
    vals[rng.random(n) < 0.3] = 0  # many zeros: COBS has work to do
    payload = vals.tobytes()
    return v2.build_frame((1, 2, 16, 17, 33)[int(rng.integers(5))], int(rng.integers(2, 8)), 0, seq, int(rng.integers(0, 2**32)), payload)


def _damage(rng: np.random.Generator, wire: bytes, op: str) -> bytes:
    w = bytearray(wire)
    k = int(rng.integers(1, 4))
    if op == "flip":
        for _ in range(k):
            i = int(rng.integers(1, len(w) - 1))
            w[i] ^= int(rng.integers(1, 256))
    elif op == "drop":
        for _ in range(k):
            del w[int(rng.integers(0, len(w)))]
    elif op == "insert":
        for _ in range(k):
            w.insert(int(rng.integers(0, len(w) + 1)), int(rng.integers(0, 256)))
    elif op == "truncate":
        w = w[: int(rng.integers(1, len(w)))]
        if rng.random() < 0.5:
            w.append(0)
    elif op == "garbage":
        w = bytearray(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()) + w
    return bytes(w)


def test_v2_decoder_under_random_damage():
    rng = np.random.default_rng(20261214)
    lost_intact = accepted_bad = total_frames = damaged = 0
    for case in range(N_CASES):
        n = int(rng.integers(1, 7))
        raws = [_random_frame(rng, (case * 8 + i) & 0xFFFF) for i in range(n)]
        stream = bytearray()
        intact = []
        for raw in raws:
            clean = wire = b"\x00" + v2.cobs.encode(raw) + b"\x00"
            if rng.random() < 0.45:
                wire = _damage(rng, wire, OPS[int(rng.integers(len(OPS)))])
                damaged += 1
            intact.append(wire.find(clean) >= 0)
            stream += wire
        dec = v2.V2Decoder()
        got = []
        pos = 0
        while pos < len(stream):  # random read sizes, as from a serial port
            step = int(rng.integers(1, 300))
            got += dec.feed(bytes(stream[pos : pos + step]))
            pos += step
        sent = {r: i for i, r in enumerate(raws)}
        got_idx = []
        for f in got:
            raw = v2.build_frame(f.type, f.src, f.dst, f.seq, f.t_us, f.payload)
            if raw not in sent:
                accepted_bad += 1
            else:
                got_idx.append(sent[raw])
        assert got_idx == sorted(got_idx)  # in order, each at most once
        lost_intact += sum(1 for i, ok in enumerate(intact) if ok and i not in got_idx)
        total_frames += n
    assert accepted_bad == 0
    assert lost_intact == 0
    assert damaged > 0.4 * total_frames * 0.9  # the fuzzer really damaged frames


def _stream_for(seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    out = bytearray()
    for i in range(12):
        raw = _random_frame(rng, i)
        wire = b"\x00" + v2.cobs.encode(raw) + b"\x00"
        if rng.random() < 0.4:
            wire = _damage(rng, wire, OPS[int(rng.integers(len(OPS)))])
        out += wire
    out += rng.integers(1, 256, 300, dtype=np.uint8).tobytes()  # an over-long run: discarded
    out += b"\x00" + v2.cobs.encode(_random_frame(rng, 99)) + b"\x00"
    return bytes(out)


_KEYS = ("frames", "crc_errors", "bytes_skipped", "resyncs", "sequence_gaps", "cobs_errors", "length_errors", "duplicates")


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 10_000), cuts=st.lists(st.integers(0, 10_000), max_size=40))
def test_v2_any_split_gives_the_same_frames(seed, cuts):
    data = _stream_for(seed)
    whole = v2.V2Decoder()
    ref = whole.feed(data)
    parts = v2.V2Decoder()
    got = []
    prev = 0
    for c in sorted(c % (len(data) + 1) for c in cuts) + [len(data)]:
        got += parts.feed(data[prev:c])
        prev = c
    assert got == ref
    assert {k: parts.stats[k] for k in _KEYS} == {k: whole.stats[k] for k in _KEYS}


def test_v2_byte_at_a_time_equals_one_chunk():
    data = _stream_for(7)
    a = v2.V2Decoder()
    ref = a.feed(data)
    b = v2.V2Decoder()
    got = [f for i in range(len(data)) for f in b.feed(data[i : i + 1])]
    assert got == ref and len(ref) > 0


def test_v2_an_overlong_garbage_run_is_one_length_error_however_it_is_fed():
    data = bytes([0x55]) * 600 + b"\x00" + v2.encode_frame(1, 2, 0, 0, 0, b"")
    a, b = v2.V2Decoder(), v2.V2Decoder()
    ref = a.feed(data)
    got = [f for i in range(len(data)) for f in b.feed(data[i : i + 1])]
    assert got == ref and len(ref) == 1
    assert a.stats["length_errors"] == b.stats["length_errors"] == 1
    assert a.stats["bytes_skipped"] == b.stats["bytes_skipped"] == 601


def test_encoders_raise_protocol_error_for_values_that_are_not_bytes():
    from swarm_fg.core.errors import ProtocolError
    from swarm_fg.protocol import legacy

    for msg in (v2.CommandMsg(256), v2.CommandMsg(-1), v2.CommandMsg(0x16, [300])):
        with pytest.raises(ProtocolError):
            v2.encode_message(msg, 0, 5, 1, 0)
    with pytest.raises(ProtocolError):
        legacy.encode_status(1, 0, 256, 0, b"")


@settings(max_examples=100, deadline=None)
@given(noise=st.binary(max_size=400), cuts=st.lists(st.integers(0, 2000), max_size=30), seed=st.integers(0, 1000))
def test_legacy_decoder_never_raises_and_is_split_invariant(noise, cuts, seed):
    rng = np.random.default_rng(seed)
    data = bytearray()
    for _ in range(3):
        data += noise[: int(rng.integers(0, len(noise) + 1))]
        for f in legacy.encode_target_list(int(rng.integers(2, 6)), [LegacyTarget(float(rng.uniform(1, 99)), 2 * int(rng.integers(180)), int(rng.integers(5)))]):
            data += f
    data = bytes(data)
    ref = legacy.LegacyDecoder().feed(data)
    d = legacy.LegacyDecoder()
    got = []
    prev = 0
    for c in sorted(c % (len(data) + 1) for c in cuts) + [len(data)]:
        got += d.feed(data[prev:c])
        prev = c
    assert got == ref


def test_legacy_resyncs_after_a_lost_byte():
    """One lost byte desynchronised the original controller for good; the header checks find the next list."""
    lists = [legacy.encode_target_list(3, [LegacyTarget(20.0 + i, 2 * i, 1)]) for i in range(6)]
    data = bytearray(b"".join(p0 + p1 for p0, p1 in lists))
    del data[70]  # a byte inside the first list's packet 1
    d = legacy.LegacyDecoder()
    got = [f for f in d.feed(bytes(data)) if isinstance(f, legacy.TargetList)]
    assert [f.occupied[0].magnitude_cm for f in got] == [21.0, 22.0, 23.0, 24.0, 25.0]
    assert d.stats["bytes_skipped"] > 0
