"""The C per-robot GBP core (firmware/core/gbp_core.c) against the Python GBPNode on the same
message sequences: a fresh decentralized flock run is recorded call by call
(firmware/vectors/gen_gbp_vectors.py, in its own process: it wraps GBPNode's methods) and
replayed through gbp_core by firmware/tests/replay_gbp.c, which compares every belief,
linearization point and outgoing message after every iterate call."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

FW = Path(__file__).resolve().parents[1] / "firmware"
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
# The replay's bound on every mean and information matrix, max |C - Python| / max(1, max |Python|):
# 1.5x the worst of flock seeds 1-6 (4 robots, 15 s, robots 2-4): 1.3e-6, reached after messages
# with condition numbers near the 1e9 the pseudo-inverse keeps (the other seeds: 7e-11 to 7e-9)
TOL = "2e-6"


def _build(tmp: Path, core: Path, name: str) -> Path:
    exe = tmp / name
    subprocess.run(
        ["gcc", *CFLAGS, f"-I{FW / 'core'}", "-o", str(exe), str(FW / "tests" / "replay_gbp.c"), str(core), "-lm"],
        check=True,
        capture_output=True,
    )
    return exe


def _replay(exe: Path, script: Path) -> tuple[int, dict[str, float]]:
    p = subprocess.run([str(exe), str(script), TOL], capture_output=True, text=True, timeout=300)
    stats = {k: float(v) for k, v in re.findall(r"(\w+) ([-+0-9.e]+)", p.stdout)}
    return p.returncode, stats


@pytest.fixture(scope="module")
def replay(tmp_path_factory) -> Path:
    return _build(tmp_path_factory.mktemp("gbp"), FW / "core" / "gbp_core.c", "replay_gbp")


def test_c_core_matches_the_python_node_on_a_fresh_flock_run(replay, tmp_path):
    script = tmp_path / "run.txt"
    gen = FW / "vectors" / "gen_gbp_vectors.py"
    args = ["--robots", "4", "--duration", "15", "--record", "2", "3", "4", "--seed", "2"]
    subprocess.run([sys.executable, str(gen), str(script), *args], check=True, capture_output=True, timeout=600)
    text = script.read_text()
    assert text.count("\nI ") > 60 and "\nX " in text and "\nRF " in text and "\nRV " in text
    rc, stats = _replay(replay, script)
    assert rc == 0, stats
    assert stats["failures"] == 0 and stats["checks"] > 3000
    # beliefs' mean disagreement in their own sigmas: measured 2e-12 to 3.5e-7 over seeds 1-6
    assert stats["worst_belief_mahal"] < 5e-7


@pytest.mark.parametrize(
    "old, new",
    [
        ("        j[2] = d1;\n", "        j[2] = -d1;\n"),  # odometry Jacobian: d(x residual)/d(theta_a)
        ("dd[2] = d1 - (c * -v1 + s * v0);", "dd[2] = d1 + (c * -v1 + s * v0);"),  # detection's sensor offset
        ("? 1 : f->huber_k / mahal;", "? 1 : 1;"),  # no Huber kernel
    ],
)
def test_the_replay_fails_on_a_broken_core(tmp_path, old, new):
    src = (FW / "core" / "gbp_core.c").read_text()
    assert src.count(old) == 1
    broken = tmp_path / "gbp_core.c"
    broken.write_text(src.replace(old, new))
    exe = _build(tmp_path, broken, "replay_broken")
    rc, stats = _replay(exe, FW / "vectors" / "gbp_flock.txt")
    assert rc != 0 and stats["failures"] > 0
