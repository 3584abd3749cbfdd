"""Golden vectors both ways: frames written by the firmware core's host build are decoded by
Python; the Python-encoded vectors the C tests decode are exactly what Python encodes now."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
from pathlib import Path

import pytest

from swarm_fg.protocol import v2

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
VECTORS = FIRMWARE / "vectors"


def _expected(path: Path) -> tuple[list[tuple], dict[str, int]]:
    frames, stats = [], {}
    for line in path.read_text().splitlines():
        if line.startswith("# frames="):
            stats = {k: int(v) for k, v in (kv.split("=") for kv in line[2:].split())}
        elif line and not line.startswith("#"):
            typ, src, dst, seq, t_us, hexp = line.split()
            frames.append((int(typ), int(src), int(dst), int(seq), int(t_us), b"" if hexp == "-" else bytes.fromhex(hexp)))
    return frames, stats


def test_c_golden_vectors_decode_in_python():
    expected, stats = _expected(VECTORS / "golden_c.txt")
    dec = v2.V2Decoder()
    frames = dec.feed((VECTORS / "golden_c.bin").read_bytes())
    assert [(f.type, f.src, f.dst, f.seq, f.t_us, f.payload) for f in frames] == expected
    s = dec.stats
    assert {k: s[k] for k in stats} == stats == {"frames": 8, "crc_errors": 1, "bytes_skipped": 40}
    assert s["sequence_gaps"] == 1  # robot 7 skipped seq 4
    msgs = [v2.parse_message(f) for f in frames]
    assert msgs[0] == v2.Heartbeat(0x0200, False, True, 5120)
    assert msgs[1].data.node_id == 7 and msgs[1].data.freq_hz == 1200 and msgs[1].data.attraction == 1.0
    assert msgs[2] == v2.OdometryReport(-123456, 7890123, -1666666666, 40960000)
    scan = msgs[3]
    assert (scan.sweep_id, scan.sweep_start_us, scan.forward) == (65535, 4294966000, True)
    assert scan.detections[0] == v2.V2Detection(1000, 612, 9000, 1, 240, 1.25)
    assert scan.detections[1] == v2.V2Detection(523000, 0, 35998, 255, 17, 0.0)
    assert scan.detections[2].range_mm == 65535 and scan.detections[2].magnitude == pytest.approx(3.5e-3)
    assert msgs[4] == v2.Ack(513, 0x16, 0)
    assert msgs[6] == v2.CommandMsg(0x16, (100).to_bytes(4, "little") + (-100).to_bytes(4, "little", signed=True))
    assert msgs[7] is None  # an empty HEARTBEAT payload is a valid frame but no message


def _python_generator():
    spec = importlib.util.spec_from_file_location("gen_python_vectors", VECTORS / "gen_python_vectors.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_python_vectors_are_current():
    data, text = _python_generator().build()
    assert (VECTORS / "python_v2.bin").read_bytes() == data, "run: make -C firmware python-vectors"
    assert (VECTORS / "python_v2.txt").read_text() == text


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None, reason="needs gcc and make")
def test_firmware_host_build_passes_and_reproduces_the_golden_vectors(tmp_path):
    build = tmp_path / "build"
    r = subprocess.run(["make", "-C", str(FIRMWARE), "test", f"BUILD={build}"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 failed" in r.stdout
    out = tmp_path / "vec"
    out.mkdir()
    r = subprocess.run(["make", "-C", str(FIRMWARE), f"BUILD={build}", f"{build}/gen_vectors"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    subprocess.run([str(build / "gen_vectors"), str(out)], check=True, capture_output=True, timeout=30)
    assert (out / "golden_c.bin").read_bytes() == (VECTORS / "golden_c.bin").read_bytes()
    assert (out / "golden_c.txt").read_text() == (VECTORS / "golden_c.txt").read_text()
