"""Fault injection into run logs: a damaged log loses at most the chunks the damage touched.

The fault model (injections, what counts as touched, the check of every event read) is
benchmarks/bench_log_damage.py's; here at small counts on a short log, seeded.
"""

from __future__ import annotations

import importlib.util
import os
import random
import sys
import time
from pathlib import Path

import pytest

from swarm_fg.core.errors import InputError, LogFormatError
from swarm_fg.io import mcap_recovery
from swarm_fg.io.log import read_log

_BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_log_damage.py"


def _harness():
    spec = importlib.util.spec_from_file_location("bench_log_damage", _BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


bench = _harness()


@pytest.fixture(scope="module")
def lay(tmp_path_factory):
    """A 4 s, 5-robot log in small chunks (~20 of them) and its layout."""
    path = tmp_path_factory.mktemp("faults") / "base.mcap"
    raw = bench.make_log(path, duration_s=4.0, chunk_size=8 * 1024)
    out = bench.layout(raw, path)
    assert len(out.chunks) >= 10
    return out


def _campaign(lay, kind, n, tmp_path):
    outcomes = bench.campaign(lay, kind, n, seed=0, workdir=tmp_path)
    bad = [(o.where, o.exception or o.describe) for o in outcomes if o.excess or o.exception]
    assert not bad, bad[:5]
    assert max(o.seconds for o in outcomes) < 2.0  # no read hangs or crawls
    return outcomes


def test_a_single_flipped_bit_anywhere_loses_at_most_its_chunk(lay, tmp_path):
    outcomes = _campaign(lay, "bit flip", 300, tmp_path)
    regions = {o.where.split(" @")[0] for o in outcomes}
    assert regions == set(lay.regions)  # every region was hit
    # a flip outside the chunks loses nothing
    outside = [o for o in outcomes if o.where.split(" @")[0] in ("message indexes", "data end", "summary", "footer")]
    assert outside and all(o.messages_lost == 0 for o in outside)


def test_a_truncated_log_keeps_every_chunk_before_the_cut(lay, tmp_path):
    _campaign(lay, "truncation", 40, tmp_path)


def test_inserted_garbage_loses_at_most_the_chunk_it_lands_in(lay, tmp_path):
    _campaign(lay, "garbage", 40, tmp_path)


@pytest.mark.parametrize("kind", ["1 % scattered", "1 % bursts"])
def test_one_percent_of_bytes_damaged_keeps_every_undamaged_chunk(lay, tmp_path, kind):
    _campaign(lay, kind, 10, tmp_path)


def _length_flip(lay, k: int, summary_too: bool = False) -> bytes:
    """The log with the top byte of chunk ``k``'s record length flipped (and a summary byte when asked)."""
    d = bytearray(lay.raw)
    start = lay.chunks[k][0]
    d[start + 8] ^= 1
    if summary_too:
        d[lay.regions["summary"][0][0] + 20] ^= 4
    return bytes(d)


@pytest.mark.parametrize("summary_too", [False, True], ids=["summary intact", "summary damaged"])
def test_a_damaged_chunk_length_is_skipped_and_reported(lay, tmp_path, summary_too):
    k = len(lay.chunks) // 2
    start = lay.chunks[k][0]
    p = tmp_path / "bad.mcap"
    p.write_bytes(_length_flip(lay, k, summary_too))
    run = read_log(p)
    got = bench.run_events(run)
    assert got == lay.all_events - lay.chunk_events[k]
    rec = run.recovery
    assert not rec.complete and not rec.truncated
    assert rec.damaged_chunks == 1 and len(rec.data_gaps) == 1
    gap = rec.data_gaps[0]
    assert gap.start == start and gap.end == lay.chunks[k + 1][0]
    assert rec.damaged_bytes == gap.length
    # the lost time is bracketed by the neighbouring chunks' messages
    before = max(e.t for e in lay.chunk_events[k - 1])
    after = min(e.t for e in lay.chunk_events[k + 1])
    assert gap.t_before_s == pytest.approx(before, abs=1e-6) and gap.t_after_s == pytest.approx(after, abs=1e-6)
    assert rec.seconds_lost == pytest.approx(after - before, abs=1e-6)
    text = rec.describe()
    assert text.startswith("damaged log: 1 damaged chunk (") and f"bytes at {start}) skipped" in text
    assert f"({before:.1f}-{after:.1f} s)" in text
    if summary_too:
        assert rec.summary_damaged and "summary section damaged" in text
    else:
        assert rec.messages_lost == lay.messages - rec.messages > 0
        assert gap.messages == rec.messages_lost


def test_garbage_after_the_last_chunk_loses_nothing_and_is_no_truncation(lay, tmp_path):
    # the file shifts: the summary is found after its DataEnd but its chunk offsets no longer fit
    pos = lay.regions["message indexes"][-1][0] + 3
    p = tmp_path / "shifted.mcap"
    p.write_bytes(lay.raw[:pos] + random.Random(2).randbytes(100) + lay.raw[pos:])
    run = read_log(p)
    rec = run.recovery
    assert bench.run_events(run) == lay.all_events
    assert not rec.truncated and not rec.complete and rec.messages_lost == 0
    assert [g.start for g in rec.data_gaps] == [pos - 3] and rec.data_gaps[0].lost_s < 0.1
    assert rec.describe().startswith("damaged log: 1 damaged region (")


def test_a_clean_log_is_read_without_scanning(lay, tmp_path, monkeypatch):
    def no_scan(self, pos, limit):
        raise AssertionError("scanned a clean file")

    monkeypatch.setattr(mcap_recovery.DataScan, "_scan", no_scan)
    p = tmp_path / "clean.mcap"
    p.write_bytes(lay.raw)
    run = read_log(p)
    assert run.recovery.complete and bench.run_events(run) == lay.all_events
    # without the summary's index too (a file whose summary is damaged reads by walking, scanning nothing)
    d = bytearray(lay.raw)
    d[lay.regions["summary"][0][0] + 20] ^= 4
    p.write_bytes(bytes(d))
    run = read_log(p)
    assert bench.run_events(run) == lay.all_events and run.recovery.summary_damaged
    assert run.recovery.describe().startswith("damaged log: summary section damaged, every chunk read")


def _one_line_error(exc_type, path: Path, limit_s: float = 1.0) -> str:
    t0 = time.perf_counter()
    with pytest.raises(exc_type) as info:
        read_log(path)
    assert time.perf_counter() - t0 < limit_s
    text = str(info.value)
    assert text and "\n" not in text
    return text


def test_files_that_are_not_mcap_are_one_line_errors(tmp_path):
    rng = random.Random(5)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert "not an MCAP log" in _one_line_error(LogFormatError, empty)
    noise = tmp_path / "noise.mcap"
    noise.write_bytes(rng.randbytes(1 << 20))
    assert "not an MCAP log" in _one_line_error(LogFormatError, noise)
    # the magic followed by noise: every record broken, no chunk to resynchronise at
    fake = tmp_path / "fake.mcap"
    fake.write_bytes(mcap_recovery.MCAP_MAGIC + rng.randbytes(1 << 20) + mcap_recovery.MCAP_MAGIC)
    assert "no readable /config" in _one_line_error(LogFormatError, fake)
    assert "no such log file" in _one_line_error(InputError, tmp_path / "missing.mcap")
    assert "not a regular file" in _one_line_error(InputError, tmp_path)


@pytest.mark.skipif(not os.path.exists("/dev/zero") or not hasattr(os, "mkfifo"), reason="needs /dev/zero and FIFOs")
def test_devices_and_fifos_are_refused_before_reading(tmp_path):
    assert "not a regular file" in _one_line_error(InputError, Path("/dev/zero"))
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    assert "not a regular file" in _one_line_error(InputError, fifo)


def test_a_damaged_config_chunk_keeps_the_run_through_its_metadata_copy(tmp_path):
    """The writer stores a copy of /config in a Metadata record outside every chunk: a log whose
    first chunk (the one holding /config) is damaged still reads, with every later event."""
    from swarm_fg.core.run import RunLog
    from swarm_fg.io.log import read_log, write_log
    from swarm_fg.sim import SimSettings, simulate

    sim = simulate(SimSettings("flock", 3, 10.0, seed=1))
    path = tmp_path / "run.mcap"
    write_log(path, sim.config, sim.events)
    raw = bytearray(path.read_bytes())
    first_chunk = raw.index(b"\x06", 8)  # the header record comes first, then the /config chunk
    raw[first_chunk + 60] ^= 0xFF
    path.write_bytes(bytes(raw))
    log = read_log(path)
    assert log.config == sim.config
    assert log.recovery.damaged_chunks == 1
    fresh = RunLog.from_events(sim.config, sim.events)
    assert len(log.odometry) == len(fresh.odometry) and len(log.scans) == len(fresh.scans)
