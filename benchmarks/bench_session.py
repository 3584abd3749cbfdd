"""Commands through a running `swarm-fg track --port` session: from issuing a command until the
simulator's pty gateway has it, both protocols. Writes benchmarks/results/session.json and session.md.

A `track --port` subprocess runs against an in-process PtyGateway (5 robots, the flock scenario, real
time); commands are issued from this process in turn over the control socket
(`swarm_fg.io.control_socket.request`, what `swarm-fg send` does once parsed), through the whole
`swarm-fg send` command line in-process (`main([...])`: its parser built, the command validated, the
request made), and as a new `swarm-fg send` process (Python's start-up and the imports on top).

    python benchmarks/bench_session.py [--commands 60]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm_fg.cli.main import main as cli  # noqa: E402
from swarm_fg.io.control_socket import request  # noqa: E402
from tests.test_track_commands import _end, _Gateway, _track, _wait_for_session  # noqa: E402

OUT = Path(__file__).with_name("results")


def _measure(protocol: str, n: int) -> dict[str, list[float]]:
    tmp = Path(tempfile.mkdtemp())
    gw = _Gateway(tmp, protocol, duration_s=max(30.0, n * 0.25 + 20.0))
    track = _track(gw, tmp, protocol)
    out: dict[str, list[float]] = {"socket": [], "send": [], "process": []}
    script = Path(sys.executable).with_name("swarm-fg")
    entry = [str(script)] if script.exists() else [sys.executable, "-m", "swarm_fg.cli.main"]
    try:
        _wait_for_session(gw.device, track)
        time.sleep(1.0)
        for k in range(n):
            right = 100 + k
            kind = ("socket", "send", "process")[k % 3]
            argv = ["send", "--port", gw.device, "--protocol", protocol, "drive", "3", str(right), "100"]
            t0 = time.monotonic()
            if kind == "socket":
                assert request(gw.device, {"action": "drive", "robot": 3, "right": right, "left": 100})["ok"]
            elif kind == "send":
                with contextlib.redirect_stdout(io.StringIO()):
                    assert cli(argv) == 0
            else:
                proc = subprocess.Popen([*entry, *argv], stdout=subprocess.DEVNULL)
            got: list[float] = []
            while not got and time.monotonic() < t0 + 2.0:
                got = [t for t, c in gw.received if c.robot == 3 and c.right_speed == right and t >= t0]
                time.sleep(0.0005)
            if kind == "process":
                assert proc.wait(10) == 0
            out[kind].append(got[0] - t0)
            time.sleep(0.2)
    finally:
        _end(track)
        gw.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--commands", type=int, default=60, help="commands per protocol (a third of each kind)")
    args = ap.parse_args()
    rows = []
    for protocol in ("legacy", "v2"):
        for kind, lat in _measure(protocol, args.commands).items():
            ms = np.array(lat) * 1e3
            rows.append({"protocol": protocol, "issued by": kind, "commands": len(ms), "median_ms": float(np.median(ms)),
                         "p95_ms": float(np.percentile(ms, 95)), "max_ms": float(ms.max())})
    OUT.mkdir(exist_ok=True)
    (OUT / "session.json").write_text(json.dumps({"rows": rows, "machine": platform.platform()}, indent=2))
    lines = ["# Commands through a running track session", "",
             "From issuing a command until the simulator's pty gateway has it (5 robots, flock, real time; "
             "`track --port` in a subprocess, its default 3 s fixed lag). `socket`: the control-socket request "
             "`swarm-fg send` makes once its arguments are parsed; `send`: the whole `swarm-fg send` command line "
             "in-process (its parser built, the command validated, the request made); `process`: a new `swarm-fg send` "
             "process (Python's start-up and imports included).", "",
             "| protocol | issued by | commands | median ms | p95 ms | max ms |", "|---|---|---:|---:|---:|---:|"]
    lines += [f"| {r['protocol']} | {r['issued by']} | {r['commands']} | {r['median_ms']:.1f} | {r['p95_ms']:.1f} | "
              f"{r['max_ms']:.1f} |" for r in rows]
    (OUT / "session.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
