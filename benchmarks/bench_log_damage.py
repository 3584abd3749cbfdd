"""Fault injection into run logs: how much survives damage, and whether reading ever fails badly.

A simulated log (5 robots, flock, 30 s, seed 1: the issue's reproduction) is damaged in one
of these ways and read back with :func:`swarm_fg.io.log.read_log`:

* ``bit flip``: one bit anywhere (positions drawn per region: header, each chunk's header and
  compressed body, message indexes, DataEnd, summary, footer);
* ``truncation``: the file cut at a random offset;
* ``garbage``: 1-1000 random bytes inserted at a random offset;
* ``1 % scattered``: 1 % of the bytes, drawn at random, replaced by random bytes;
* ``1 % bursts``: 1 % of the bytes replaced in three random runs.

A read *loses more than it should* when an event of a chunk the damage did not touch is
missing, or an event read was not in the clean log (changed or invented). A chunk is touched
when a damaged byte lies in it (for a truncation: when it does not end before the cut). The
only exceptions allowed are LogFormatError, and only when the chunk holding ``/config`` is
touched. Writes benchmarks/results/log_damage.json and .md (per kind: attempts, reads that
lost more than they should, exceptions, worst messages lost, slowest read) and the reading
speed of the clean log by the reader before this change and now, side by side.

    python benchmarks/bench_log_damage.py [--flips 2000] [--truncations 200] [--garbage 200] [--percent 20]

The functions here are also the fault model of tests/test_log_faults.py.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import subprocess
import sys
import tempfile
import time
import types
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from swarm_fg.core.errors import LogFormatError, SwarmFGError
from swarm_fg.core.events import RunConfig
from swarm_fg.core.run import RunLog
from swarm_fg.io.log import LogWriter, read_log
from swarm_fg.io.log.reader import Collector
from swarm_fg.io.mcap_recovery import DataScan, read_summary

ROOT = Path(__file__).resolve().parent.parent
#: the commit whose reader is timed as "before" (the last one before the resynchronising reader)
BASELINE_COMMIT = "68d3bc4"


def make_log(path: Path, duration_s: float = 30.0, robots: int = 5, seed: int = 1,
             chunk_size: int = 64 * 1024) -> bytes:
    """Simulate a run (flock scenario) and write it to ``path`` as ``swarm-fg simulate`` does
    (``chunk_size``: the writer's uncompressed chunk size, bytes); returns the file's bytes."""
    from swarm_fg.sim import SimSettings, simulate

    result = simulate(SimSettings(scenario="flock", robots=robots, duration_s=duration_s, seed=seed))
    with LogWriter(path, result.config, chunk_size=chunk_size) as w:
        w.write_all(list(result.events))
    return path.read_bytes()


def run_events(run: RunLog) -> Counter:
    """Every event of a run (streams and estimates) as a multiset."""
    out: Counter = Counter()
    for stream in (run.odometry, run.scans, run.ground_truth, run.commands, run.raw_serial,
                   *run.estimates.values()):
        out.update(stream)
    return out


@dataclass
class Layout:
    """Where things are in a clean log (byte offsets) and which events each chunk holds."""

    raw: bytes
    config: RunConfig
    chunks: list[tuple[int, int]]  #: (start, end) of every chunk record
    chunk_events: list[Counter]  #: events of each chunk
    config_chunk: int  #: index of the chunk holding /config
    regions: dict[str, list[tuple[int, int]]] = field(default_factory=dict)  #: name -> [start, end) ranges
    all_events: Counter = field(default_factory=Counter)
    messages: int = 0


def layout(raw: bytes, path: Path) -> Layout:
    """The layout of the clean log ``raw`` (also at ``path``)."""
    clean = read_log(path)
    summary = read_summary(raw)
    chunks, chunk_events, config_chunk = [], [], -1
    for good in DataScan(raw, summary):
        got = Collector(path, RunLog(config=RunConfig(robots=())))
        for record in (*summary.schemas, *summary.channels):
            got.define(record)
        assert got.take(good.records)
        got.finish()
        if got.config is not None:
            config_chunk = len(chunks)
        chunks.append((good.start, good.end))
        chunk_events.append(run_events(got.out))
    data_end = summary.start - 13
    footer = len(raw) - 37
    regions = {"header": [(0, chunks[0][0])],
               "chunk header": [(a, a + 50) for a, _ in chunks],
               "chunk body": [(a + 50, b) for a, b in chunks],
               "message indexes": [(b, chunks[k + 1][0] if k + 1 < len(chunks) else data_end)
                                   for k, (_, b) in enumerate(chunks)],
               "data end": [(data_end, summary.start)],
               "summary": [(summary.start, footer)],
               "footer": [(footer, len(raw))]}
    out = Layout(raw, clean.config, chunks, chunk_events, config_chunk, regions, run_events(clean),
                 clean.recovery.messages)
    assert sum(chunk_events, Counter()) == out.all_events
    return out


def touched_chunks(lay: Layout, lo: int, hi: int) -> set[int]:
    """Indexes of the chunks overlapping file bytes [lo, hi)."""
    return {k for k, (a, b) in enumerate(lay.chunks) if a < hi and lo < b}


# ----------------------------------------------------------------------- injections
Injection = tuple[bytes, set[int], str]  # damaged bytes, touched chunk indexes, where (for the report)


def flip_bit(lay: Layout, rng: random.Random) -> Injection:
    """One flipped bit: a region drawn at random, then a byte in it and a bit."""
    name = rng.choice(sorted(lay.regions))
    a, b = rng.choice(lay.regions[name])
    pos = rng.randrange(a, b)
    d = bytearray(lay.raw)
    d[pos] ^= 1 << rng.randrange(8)
    return bytes(d), touched_chunks(lay, pos, pos + 1), f"{name} @{pos}"


def truncate(lay: Layout, rng: random.Random) -> Injection:
    """The file cut at a random offset (at least one byte kept)."""
    cut = rng.randrange(1, len(lay.raw))
    return lay.raw[:cut], {k for k, (_, b) in enumerate(lay.chunks) if b > cut}, f"cut @{cut}"


def insert_garbage(lay: Layout, rng: random.Random) -> Injection:
    """1-1000 random bytes inserted at a random offset."""
    pos = rng.randrange(0, len(lay.raw) + 1)
    junk = rng.randbytes(rng.randint(1, 1000))
    touched = {k for k, (a, b) in enumerate(lay.chunks) if a < pos < b}
    return lay.raw[:pos] + junk + lay.raw[pos:], touched, f"{len(junk)} bytes @{pos}"


def damage_scattered(lay: Layout, rng: random.Random, share: float = 0.01) -> Injection:
    """``share`` of the bytes, drawn at random, replaced by random values."""
    d = bytearray(lay.raw)
    touched: set[int] = set()
    for pos in rng.sample(range(len(d)), max(1, int(share * len(d)))):
        d[pos] = rng.randrange(256)
        touched |= touched_chunks(lay, pos, pos + 1)
    return bytes(d), touched, "scattered"


def damage_bursts(lay: Layout, rng: random.Random, share: float = 0.01, bursts: int = 3) -> Injection:
    """``share`` of the bytes replaced by random bytes in ``bursts`` runs at random offsets."""
    d = bytearray(lay.raw)
    n = max(1, int(share * len(d)) // bursts)
    touched: set[int] = set()
    where = []
    for _ in range(bursts):
        pos = rng.randrange(0, len(d) - n)
        d[pos:pos + n] = rng.randbytes(n)
        touched |= touched_chunks(lay, pos, pos + n)
        where.append(pos)
    return bytes(d), touched, f"{bursts} x {n} bytes @{where}"


KINDS: dict[str, Callable[[Layout, random.Random], Injection]] = {
    "bit flip": flip_bit, "truncation": truncate, "garbage": insert_garbage,
    "1 % scattered": damage_scattered, "1 % bursts": damage_bursts,
}


@dataclass
class Outcome:
    """One damaged read: what was lost and whether that was more than the damage allows."""

    where: str
    excess: bool  #: an untouched chunk's event missing, or an event read that was not written
    exception: str  #: a disallowed exception's type and message ("" when none)
    messages_lost: int  #: clean messages minus messages read (all of them when the read failed)
    seconds: float  #: wall time of the read, s
    describe: str = ""


def check(lay: Layout, damaged: bytes, touched: set[int], where: str, path: Path) -> Outcome:
    """Read ``damaged`` (written to ``path``) and judge it against the clean layout."""
    path.write_bytes(damaged)
    t0 = time.perf_counter()
    try:
        run = read_log(path)
    except LogFormatError as exc:
        dt = time.perf_counter() - t0
        allowed = lay.config_chunk in touched
        return Outcome(where, False, "" if allowed else f"LogFormatError: {exc}", lay.messages, dt,
                       f"LogFormatError: {exc}")
    except SwarmFGError as exc:  # the documented family, but not expected for a damaged log
        return Outcome(where, True, f"{type(exc).__name__}: {exc}", lay.messages, time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - the point: anything else is a bug
        return Outcome(where, True, f"{type(exc).__name__}: {exc}", lay.messages, time.perf_counter() - t0)
    dt = time.perf_counter() - t0
    got = run_events(run)
    required = lay.all_events.copy()
    for k in touched:
        required -= lay.chunk_events[k]
    excess = bool(got - lay.all_events) or bool(required - got) or run.config != lay.config
    return Outcome(where, excess, "", lay.messages - run.recovery.messages, dt, run.recovery.describe())


def campaign(lay: Layout, kind: str, attempts: int, seed: int, workdir: Path) -> list[Outcome]:
    """``attempts`` injections of ``kind`` (seeded), each checked."""
    rng = random.Random(f"{kind}/{seed}")
    inject = KINDS[kind]
    path = workdir / "damaged.mcap"
    return [check(lay, *inject(lay, rng), path) for _ in range(attempts)]


def summarise(outcomes: list[Outcome]) -> dict:
    """Per-kind figures: attempts, excess losses, exceptions, worst messages lost, slowest read."""
    read = sorted(o.messages_lost for o in outcomes if not o.describe.startswith("LogFormatError"))
    return {"attempts": len(outcomes),
            "lost_more_than_damaged_chunk": sum(o.excess for o in outcomes),
            "exceptions": sum(bool(o.exception) for o in outcomes),
            "config_chunk_lost": len(outcomes) - len(read),
            "worst_messages_lost": read[-1] if read else None,
            "median_messages_lost": read[len(read) // 2] if read else None,
            "median_read_s": round(sorted(o.seconds for o in outcomes)[len(outcomes) // 2], 4) if outcomes else None,
            "slowest_read_s": round(max((o.seconds for o in outcomes), default=0.0), 4),
            "failures": [{"where": o.where, "exception": o.exception, "describe": o.describe}
                         for o in outcomes if o.excess or o.exception][:10]}


# ----------------------------------------------------------------------- speed
def baseline_reader() -> Callable | None:
    """``read_log`` of :data:`BASELINE_COMMIT`'s swarm_fg/io/log.py (loaded beside the current one), or None."""
    try:
        src = subprocess.run(["git", "show", f"{BASELINE_COMMIT}:swarm_fg/io/log.py"], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    mod = types.ModuleType("swarm_fg.io._log_baseline")
    mod.__package__ = "swarm_fg.io"
    sys.modules[mod.__name__] = mod
    try:
        exec(compile(src, f"{BASELINE_COMMIT}:swarm_fg/io/log.py", "exec"), mod.__dict__)  # noqa: S102
    except ImportError:  # that reader's own imports have moved since: no side-by-side figure
        return None
    return mod.read_log


def read_speed(path: Path, repeat: int) -> dict:
    """Best CPU time of reading ``path`` by the baseline and the current reader, interleaved, s."""
    readers = {"before": baseline_reader(), "now": read_log}
    best = {k: float("inf") for k, f in readers.items() if f is not None}
    for _ in range(repeat):
        for name in best:
            t0 = time.process_time()
            readers[name](path)
            best[name] = min(best[name], time.process_time() - t0)
    return {k: round(v, 4) for k, v in best.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--flips", type=int, default=2000)
    ap.add_argument("--truncations", type=int, default=200)
    ap.add_argument("--garbage", type=int, default=200)
    ap.add_argument("--percent", type=int, default=20, help="injections of each 1 %% kind")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=7, help="timing repeats of the clean read")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _machine import reference_loop_s

    counts = {"bit flip": args.flips, "truncation": args.truncations, "garbage": args.garbage,
              "1 % scattered": args.percent, "1 % bursts": args.percent}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        clean = work / "base.mcap"
        raw = make_log(clean)
        lay = layout(raw, clean)
        speed = read_speed(clean, args.repeat)
        results = {}
        for kind, n in counts.items():
            t0 = time.perf_counter()
            results[kind] = summarise(campaign(lay, kind, n, args.seed, work))
            print(f"{kind}: {json.dumps({k: v for k, v in results[kind].items() if k != 'failures'})} "
                  f"({time.perf_counter() - t0:.1f} s)", flush=True)
    report = {"log": {"robots": 5, "scenario": "flock", "duration_s": 30.0, "seed": 1, "bytes": len(raw),
                      "chunks": len(lay.chunks), "messages": lay.messages},
              "seed": args.seed, "kinds": results,
              "clean_read_cpu_s": speed, "baseline_commit": BASELINE_COMMIT,
              "reference_loop_s": round(reference_loop_s(), 3),
              "machine": {"python": platform.python_version(), "cpus": os.cpu_count()}}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "log_damage.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out / "log_damage.md").write_text(_markdown(report))
    print(_markdown(report))
    return 0 if all(r["lost_more_than_damaged_chunk"] == 0 and r["exceptions"] == 0 for r in results.values()) else 1


def _markdown(report: dict) -> str:
    """The report as a Markdown page."""
    lg = report["log"]
    lines = ["# Log damage: fault injection into a run log", "",
             f"Log: {lg['robots']} robots, {lg['scenario']}, {lg['duration_s']:g} s, seed {lg['seed']}: "
             f"{lg['bytes']:,} bytes, {lg['chunks']} chunks, {lg['messages']:,} messages. "
             f"Injection seed {report['seed']}. Written by benchmarks/bench_log_damage.py.", "",
             "A read loses more than it should when an event of a chunk the damage did not touch is missing or an "
             "event read was not written; the only exception allowed is LogFormatError when the /config chunk is "
             "touched (the read then fails as a one-line error: counted under \"/config chunk lost\"). Messages "
             "lost are over the reads that returned.", "",
             "| damage | attempts | lost more than the damaged chunks | exceptions | /config chunk lost "
             "| worst messages lost | median messages lost | median read, s | slowest read, s |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for kind, r in report["kinds"].items():
        lines.append(f"| {kind} | {r['attempts']} | {r['lost_more_than_damaged_chunk']} | {r['exceptions']} | "
                     f"{r['config_chunk_lost']} | {r['worst_messages_lost']} | {r['median_messages_lost']} | "
                     f"{r['median_read_s']} | {r['slowest_read_s']} |")
    sp = report["clean_read_cpu_s"]
    lines += ["", "Clean log read (best CPU time of interleaved runs): "
              + ", ".join(f"{k} {v} s" for k, v in sp.items())
              + (f" (before = reader of commit {report['baseline_commit']})" if "before" in sp else "") + "; "
              f"reference loop {report['reference_loop_s']} s. Read times in the table are wall clock on the "
              "shared 2-core machine (a read that fails counts too).", ""]
    for kind, r in report["kinds"].items():
        for f in r["failures"]:
            lines.append(f"- {kind} {f['where']}: {f['exception'] or f['describe']}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
