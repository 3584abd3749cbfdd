"""Decoding throughput of both protocols vs what the links can carry.

Streams come from the simulator through the virtual gateway (5 robots, the flock scenario),
repeated to a few MB. Measured side by side in one run: the bare frame decoders, the full
StreamConverter (decode + SI events), and the v2 encoder. Writes
benchmarks/results/protocol.json and protocol.md.

    python benchmarks/bench_protocol.py [--seconds 120] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from swarm_fg.protocol import cobs, legacy, v2
from swarm_fg.protocol.stream import StreamConverter
from swarm_fg.sim import SimSettings, simulate
from swarm_fg.sim.virtual_gateway import encode_run

#: link capacities, bytes/s: the RFM69 air rate, the USB CDC serial line at 115200 8N1, USB full speed
LINKS = {"serial 115200 baud 8N1": 115200 / 10, "RFM69 300 kbit/s": 300e3 / 8, "USB full speed (~1 MB/s)": 1.0e6}


def _best(fn, repeat: int) -> float:
    """Best CPU time (process_time: robust on a shared, loaded machine) of ``repeat`` runs, s."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=120.0, help="simulated run length, s")
    ap.add_argument("--repeat", type=int, default=5, help="timing repetitions (best is kept)")
    ap.add_argument("--copies", type=int, default=8, help="the run's bytes are repeated this many times")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"), help="results folder")
    args = ap.parse_args()

    res = simulate(SimSettings("flock", 5, args.seconds, seed=1))
    rows = []
    results = {}
    for protocol in ("v2", "legacy"):
        raws = encode_run(res.config, res.events, protocol)
        one = b"".join(r.data for r in raws)
        data = one * args.copies
        chunks = [data[i : i + 4096] for i in range(0, len(data), 4096)]
        mb = len(data) / 1e6

        def bare():
            d = v2.V2Decoder() if protocol == "v2" else legacy.LegacyDecoder()
            for c in chunks:
                d.feed(c)

        def full():
            conv = StreamConverter(res.config, protocol)
            for i, c in enumerate(chunks):
                conv.feed(c, i * 1e-3)

        t_bare = _best(bare, args.repeat)
        t_full = _best(full, args.repeat)
        rate_per_run_s = len(one) / args.seconds  # bytes/s this swarm actually needs
        results[protocol] = {
            "bytes": len(data),
            "stream_bytes_per_s_needed": rate_per_run_s,
            "decode_MBps": mb / t_bare,
            "decode_and_convert_MBps": mb / t_full,
        }
        rows.append((f"{protocol} frame decoder", mb / t_bare, rate_per_run_s))
        rows.append((f"{protocol} decode + convert to SI events", mb / t_full, rate_per_run_s))

    frames = [v2.build_frame(0x10, 3, 0, i & 0xFFFF, i, bytes(range(200))) for i in range(20000)]
    t_cobs = _best(lambda: [cobs.encode(f) for f in frames], args.repeat)
    results["cobs_encode_MBps"] = sum(map(len, frames)) / 1e6 / t_cobs
    rows.append(("v2 COBS encoder (200-byte payloads)", results["cobs_encode_MBps"], None))
    results["links_Bps"] = LINKS
    results["python"] = platform.python_version()
    results["machine"] = platform.machine()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "protocol.json").write_text(json.dumps(results, indent=2))
    lines = [
        "# Protocol decoding throughput",
        "",
        f"5 robots, flock, {args.seconds:g} s simulated, stream repeated x{args.copies}; best CPU time of {args.repeat}; "
        f"Python {results['python']} on {results['machine']}.",
        "",
        "| what | MB/s | x the swarm's own data rate | x serial 115200 | x RFM69 300 kbit/s | x USB FS |",
        "|---|---|---|---|---|---|",
    ]
    for name, mbps, need in rows:
        bps = mbps * 1e6
        own = f"{bps / need:,.0f}" if need else "-"
        lines.append(f"| {name} | {mbps:.2f} | {own} | {bps / LINKS['serial 115200 baud 8N1']:,.0f} | "
                     f"{bps / LINKS['RFM69 300 kbit/s']:,.0f} | {bps / LINKS['USB full speed (~1 MB/s)']:.1f} |")
    lines += ["", f"Data rate the run needs: v2 {results['v2']['stream_bytes_per_s_needed']:.0f} B/s, "
              f"legacy {results['legacy']['stream_bytes_per_s_needed']:.0f} B/s."]
    (out / "protocol.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
