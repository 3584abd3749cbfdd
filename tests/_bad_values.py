"""The bad-value table of ``swarm-fg``: every subcommand's numeric and path flags, the bad
values of each kind of flag, and a runner that says what a command did with one.

Used by tests/test_cli_bad_values.py (the basic values, in-process) and
benchmarks/bench_faults.py (more values and the reported reproductions, in-process and in
subprocesses). A case ends in one of:

* ``refused``: exit code != 0, exactly one line on stderr, no traceback;
* ``ok``: exit code 0 and no traceback (a value that is fine after all);
* ``traceback``: a Python traceback, an uncaught exception, or a crash (signal);
* ``hang``: not finished within the time limit;
* ``messy``: refused, but with more than one line on stderr (or none);
* ``data_loss``: a failing command changed a file that existed before (an output or an input).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

HUGE_INT = "99999999999999999999"

#: the bad values of each kind of flag (the test's set; the benchmark adds EXTRA)
BAD = {
    "pos": ["nan", "inf", "-inf", "-1", "0", "1e308", ""],
    "nonneg": ["nan", "inf", "-inf", "-1", "1e308", ""],
    "frac": ["nan", "inf", "-1", "2", "1e308", ""],
    "float": ["nan", "inf", "-inf", "1e308", ""],
    "int_pos": ["-1", "0", HUGE_INT, "1.5", "", "nan"],
    "int_nonneg": ["-1", HUGE_INT, "1.5", "", "nan"],
    "seed": ["-1", HUGE_INT, "1.5", "x"],
    "port": ["-1", "65536", HUGE_INT, "1.5", ""],
    "in": ["", "/dev/zero", "{tmp}/missing.mcap", "{tmp}", "{fifo}"],
    "in_dir": ["", "/dev/zero", "{tmp}/missing", "{fifo}"],
    "out": ["", "{tmp}", "{tmp}/nodir/x.out", "/dev/zero/x"],
    "out_dir": ["{keep}", "/dev/zero/x", "{keep}/sub"],
}

#: more bad values for the benchmark
EXTRA = {
    "pos": ["1e-300", "-0", "1e999", "NaN", "infinity", "0x10", "1,5"],
    "nonneg": ["-1e-300", "1e999", "NaN"],
    "frac": ["1.0000001", "-0.0000001", "NaN"],
    "float": ["1e999", "-1e308", "x"],
    "int_pos": ["-" + HUGE_INT, "1e3", "0x10", "2**64", str(2**63)],
    "int_nonneg": ["-" + HUGE_INT, "1e3", str(2**63)],
    "seed": ["-" + HUGE_INT, str(2**32), "nan", ""],
    "port": ["nan", "99999"],
    "in": ["/dev/null", "/proc/self/mem", "{tmp}/missing/dir/x"],
    "in_dir": ["/dev/null", "{tmp}/missing/dir"],
    "out": ["/dev/full/x", "{fifo}/x"],
    "out_dir": ["{fifo}"],
}

#: (name, argv with {v} where the value goes, kind of value). Paths: {run} a 3-robot run log,
#: {raw} its gateway bytes, {reg} its registry, {sweep} a range sweep CSV, {img} a frame,
#: {settings} an estimator settings file, {camjson} a camera file, {mrclam} a folder,
#: {noise} a noise-test run, {out} a swarm_fg log that exists (must survive a failure), {new} a
#: file name not taken yet, {keep} a folder that exists.
SIM = ("simulate", ["simulate", "--robots", "2", "--duration", "2", "--out", "{out}", "--no-progress"])
DEMO = ("demo", ["demo", "--out", "{keep}/demo", "--no-progress", "--no-calibration", "--robots", "2", "--duration", "10",
                 "--methods", "ukf"])
BATCH = ("batch", ["batch", "{run}", "--out", "{out}", "--no-progress", "--no-covariance"])
TRACK = ("track", ["track", "--replay", "{run}", "--out", "{out}", "--no-progress"])
UKF = ("ukf", ["ukf", "{run}", "--out", "{out}", "--no-progress"])
COMPARE = ("compare", ["compare", "{run}", "--methods", "ukf", "--report", "{keep}", "--no-progress"])
EXPORT = ("export", ["export", "{run}", "--tum", "{keep}/tum", "--no-progress"])
MRCLAM = ("import mrclam", ["import", "mrclam", "{mrclam}", "--out", "{out}", "--no-progress"])
RANGE = ("calibrate range", ["calibrate", "range", "{sweep}"])
NOISE = ("calibrate noise", ["calibrate", "noise", "{noise}"])
CAMERA = ("calibrate camera", ["calibrate", "camera", "{img}", "--out", "{new}"])
IMPORT_CAM = ("calibrate import-camera", ["calibrate", "import-camera", "{camjson}", "--out", "{new}"])
MOCAP = ("mocap", ["mocap", "{img}", "--json"])
SEND = ("send", ["send", "--port", "{tmp}/no-such-tty"])
SWEEP = ("sweep", ["sweep", "--out", "{keep}", "--dry-run", "--no-progress"])


Base = tuple[str, list[str]]


def _flag(base: Base, flag: str, kind: str, *extra: str) -> tuple[str, list[str], str]:
    """A case setting ``flag`` to the value on top of ``base`` = (label, argv) (``--flag=value``,
    so values starting with '-' stay values)."""
    label, argv = base
    return f"{label} {flag}", [*argv, *extra, f"{flag}={{v}}"], kind


def _positional(base: Base, index: int, name: str, kind: str) -> tuple[str, list[str], str]:
    """A case replacing argument ``index`` of ``base`` (a positional) with the value."""
    label, argv = base
    argv = list(argv)
    argv[index] = "{v}"
    return f"{label} {name}", argv, kind


def cases() -> list[tuple[str, list[str], str]]:
    """Every (name, argv, kind) of the table."""
    est = [("--sigma-range", "pos"), ("--sigma-bearing", "pos"), ("--huber-k", "pos"),
           ("--keyframe-interval", "pos"), ("--target-grid", "nonneg"), ("--settings", "in")]
    c = [
        *(_flag(SIM, f, k) for f, k in (
            ("--robots", "int_pos"), ("--duration", "pos"), ("--seed", "seed"), ("--outlier-rate", "frac"),
            ("--range-scale-error", "frac"), ("--range-scale-bias", "float"), ("--wheel-scale-error", "frac"),
            ("--servo-lag-error", "nonneg"), ("--bins", "int_pos"), ("--max-targets", "int_nonneg"),
            ("--speed", "pos"), ("--out", "out"), ("--raw-out", "out"), ("--registry-out", "out"))),
        *(_flag(DEMO, f, k)
          for f, k in (("--robots", "int_pos"), ("--duration", "pos"), ("--seed", "seed"))),
        *(_flag(BATCH, f, k) for f, k in est),
        _positional(BATCH, 1, "LOG", "in"),
        *(_flag(BATCH, f, k) for f, k in (("--out", "out"), ("--csv", "out_dir"), ("--tum", "out_dir"))),
        _flag(BATCH, "--write-calibration", "out", "--self-calibrate", "odometry"),
        *(_flag(TRACK, f, k) for f, k in est),
        *(_flag(TRACK, f, k) for f, k in (("--fixed-lag", "pos"), ("--replay", "in"), ("--robots", "in"),
                                          ("--out", "out"))),
        _flag(TRACK, "--foxglove-port", "port", "--foxglove"),
        *(_flag(TRACK, f, k) for f, k in (("--dead-man", "pos"), ("--script", "in"))),
        _flag(SIM, "--script", "in", "--scenario", "scripted"),
        *(_flag(UKF, f, k) for f, k in (("--sigma-range", "pos"), ("--sigma-range-per-m", "nonneg"),
                                        ("--sigma-bearing", "pos"), ("--output-interval", "pos"), ("--out", "out"))),
        _positional(UKF, 1, "LOG", "in"),
        *(_flag(COMPARE, f, k) for f, k in (("--dt", "pos"), ("--settings", "in"), ("--estimates", "in"),
                                            ("--report", "out_dir"))),
        _positional(COMPARE, 1, "LOG", "in"),
        _flag(COMPARE, "--estimate-time", "time_base"),
        *(_flag(EXPORT, f, k) for f, k in (("--tum", "out_dir"), ("--csv", "out_dir"))),
        _positional(EXPORT, 1, "LOG", "in"),
        *(_flag(MRCLAM, f, k) for f, k in (("--start", "nonneg"), ("--duration", "pos"), ("--out", "out"))),
        _positional(MRCLAM, 2, "FOLDER", "in_dir"),
        *(_flag(RANGE, f, k) for f, k in (("--robot", "int_pos"), ("--plateau-tol", "frac"),
                                          ("--knee-sigmas", "nonneg"), ("--out", "out"), ("--plot", "out"))),
        _positional(RANGE, 2, "SWEEP", "in"),
        *(_flag(NOISE, f, k) for f, k in (("--distance", "pos"), ("--observer", "int_nonneg"),
                                          ("--target", "int_nonneg"), ("--outlier-above", "pos"), ("--out", "out"),
                                          ("--plot", "out"))),
        _positional(NOISE, 2, "LOG", "in"),
        *(_flag(CAMERA, f, k) for f, k in (("--min-corners", "int_pos"), ("--board", "board"), ("--out", "out"))),
        _positional(CAMERA, 2, "IMAGE", "in"),
        *(_flag(IMPORT_CAM, f, k) for f, k in (("--size", "size"), ("--out", "out"))),
        _positional(IMPORT_CAM, 2, "SOURCE", "in"),
        *(_flag(MOCAP, f, k) for f, k in (
            ("--camera", "camera"), ("--marker-size", "pos"), ("--fps", "pos"), ("--t0", "float"),
            ("--height-m", "pos"), ("--frames", "int_pos"), ("--duration", "pos"), ("--video", "in"),
            ("--camera-calib", "in"), ("--markers", "in"))),
        _positional(MOCAP, 1, "IMAGE", "in"),
        _positional(("decode", ["decode", "{raw}"]), 1, "INPUT", "in"),
        _flag(("decode", ["decode", "{raw}"]), "--registry", "in"),
        _positional(("info", ["info", "{run}"]), 1, "LOG", "in"),
        *((f"send {f}", [*SEND[1], f"{f}={{v}}", "dump"], k) for f, k in (("--baud", "int_pos"), ("--timeout", "pos"))),
        *(_positional(("send drive", [*SEND[1], "drive", "3", "100", "100"]), i, n, k)
          for i, n, k in ((4, "ROBOT", "robot_id"), (5, "RIGHT", "speed"), (6, "LEFT", "speed"))),
        *(_flag(("send set-consts", [*SEND[1], "set-consts", "3"]), f, k) for f, k in (
            ("--node-id", "robot_id"), ("--attraction", "float32"), ("--repulsion", "float32"),
            ("--sensor-calib1", "float32"), ("--sensor-calib2", "float32"), ("--target-separation-cm", "int_nonneg"),
            ("--angular-velocity-const", "int_pos"), ("--linear-velocity-const", "int_pos"),
            ("--freq-hz", "int_pos"))),
        *(_flag(SWEEP, f, k) for f, k in (("--duration", "pos"), ("--dt", "pos"), ("--workers", "int_pos"),
                                          ("--seeds", "seed_list"), ("--robots", "int_list"), ("--grid", "in"),
                                          ("--out", "out_dir"))),
    ]
    return c


BAD.update({
    "board": ["100000x100000:0.03:0.01", "0x0:0.03:0.01", "5x7:nan:0.01", "5x7:inf:0.01", "5x7:-1:0.01", "",
              "30x30:0.03:0.01", "5x7:0.03:0.06"],
    "size": ["-1x5", "0x0", HUGE_INT + "x5", "", "nanxnan", "5"],
    "camera": ["-1", HUGE_INT, "1.5", ""],
    "robot_id": ["-1", "1", "255", HUGE_INT, "1.5", ""],
    "speed": ["-1025", "1025", HUGE_INT, "1.5", "", "nan"],
    "float32": ["nan", "inf", "-inf", "1e40", "-1e40", ""],
    "seed_list": ["-1", "1-1000000000", "", "x", HUGE_INT, "5-1"],
    "int_list": ["0", "-1", "1-1000000000", HUGE_INT, "", "x"],
    "time_base": ["", "utc", "nan"],
})
EXTRA.update({
    "board": ["2x2:1e308:1e307", "5x7:0.033:0.0165:DICT_NOPE", "101x2:0.03:0.01"],
    "size": ["1e3x5", "5x" + HUGE_INT],
    "camera": ["-" + HUGE_INT, "256"],
    "robot_id": ["-" + HUGE_INT, "nan"],
    "speed": ["-" + HUGE_INT, "inf"],
    "float32": ["3.5e38", "1e999"],
    "seed_list": ["0-4294967296", "1-100001"],
    "int_list": ["1001", "1-100001"],
})

#: settings, registry and grid files with bad values: (name, argv, file name, file text)
FILE_CASES = [
    (f"batch --settings {name}", [*BATCH[1], "--settings", "{file}"], "s.toml", f"[estimator]\n{text}\n")
    for name, text in (("sigma inf", "sigma_range_m = inf"), ("sigma nan", "sigma_range_m = nan"),
                       ("huber -inf", "huber_k = -inf"), ("sigma 1e-300", "sigma_bearing_rad = 1e-300"), ("keyframe 1e-6", "keyframe_interval_s = 1e-6"),
                       ("text sigma", 'sigma_range_m = "abc"'), ("bool sigma", "sigma_range_m = true"),
                       ("huge int", "batch_max_iterations = 9223372036854775807"),
                       ("zero iterations", "batch_max_iterations = 0"),
                       ("negative odometry", "odom_sigma_per_sqrt_m = -1"), ("lag inf", "fixed_lag_s = inf"),
                       ("odometry sigma 1e200", "odom_sigma_per_sqrt_m = 1e200"),
                       ("sigma 1e300", "sigma_range_m = 1e300"),
                       ("nested 5000 deep", "sigma_range_m = " + "[" * 5000 + "]" * 5000))
] + [
    (f"track --robots registry {name}", ["track", "--port", "{tmp}/no-tty", "--robots", "{file}"], "r.toml", text)
    for name, text in (("robots = 5", "robots = 5"), ("robots of numbers", "robots = [1, 2]"),
                       ("landmarks a table", "[[robots]]\nid = 2\n[landmarks]\nid = 100"),
                       ("nested 5000 deep", "x = " + "[" * 5000 + "]" * 5000))
] + [
    (f"track --robots registry {name}", ["track", "--port", "{tmp}/no-tty", "--robots", "{file}"], "r.toml",
     f"[[robots]]\nid = 2\n{text}\n")
    for name, text in (("range_a nan", "range_a = nan"), ("range_b text", 'range_b = "x"'),
                       ("wheel base inf", "wheel_base_m = inf"), ("calib1 -1", "sensor_calib1 = -1.0"),
                       ("beacon inf", "beacon_hz = inf"), ("bin huge", "bin = 9223372036854775807"))
] + [
    (f"sweep --grid {name}", [*SWEEP[1], "--grid", "{file}"], "g.toml", text)
    for name, text in (("duration inf", "duration_s = inf"), ("duration text", 'duration_s = "x"'),
                       ("dt 1e-9", "dt_s = 1e-9"), ("seeds huge", 'seeds = "1-1000000000"'),
                       ("robots 0", "robots = [0]"), ("param keyframe", "[params]\nkeyframe_interval_s = [1e-6]"),
                       ("param robots", "[params]\nrobots = [5]"), ("param outlier", '[params]\n"sim.outlier_rate" = [2.0]'),
                       ("nested 5000 deep", "x = " + "[" * 5000 + "]" * 5000))
] + [
    (f"mocap --{flag} nested 5000 deep", ["mocap", "{img}", f"--{flag}", "{file}", "--json"], "m.toml",
     "x = " + "[" * 5000 + "]" * 5000)
    for flag in ("markers", "camera-calib")
]

#: the reported reproductions: (name, argv); run as subprocesses by the benchmark
REPRODUCTIONS = [
    ("simulate --seed -1", ["simulate", "--seed", "-1", "--out", "{out}", "--no-progress"]),
    ("simulate --duration 1e308", ["simulate", "--duration", "1e308", "--out", "{out}", "--no-progress"]),
    ("simulate --robots 1e20", ["simulate", "--robots", HUGE_INT, "--out", "{out}", "--no-progress"]),
    ("import mrclam --start 1e308", ["import", "mrclam", "{mrclam}", "--start", "1e308", "--out", "{out}"]),
    ("send set-consts --attraction 1e40", ["send", "--port", "{tmp}/no-tty", "set-consts", "3", "--attraction", "1e40"]),
    ("batch --keyframe-interval 1e-6", ["batch", "{run}", "--out", "{out}", "--keyframe-interval", "1e-6", "--no-progress"]),
    ("compare --dt 1e-6", ["compare", "{run}", "--dt", "1e-6", "--report", "{keep}", "--no-progress"]),
    ("sweep --seeds 1-1000000000 --dry-run", ["sweep", "--seeds", "1-1000000000", "--dry-run", "--out", "{keep}"]),
    ("simulate --duration 1e9", ["simulate", "--duration", "1e9", "--out", "{out}", "--no-progress"]),
    ("simulate --serial-pty --speed inf", ["simulate", "--serial-pty", "--speed", "inf", "--duration", "2", "--out",
                                           "{out}", "--no-progress"]),
    ("simulate --serial-pty --speed 0", ["simulate", "--serial-pty", "--speed", "0", "--duration", "2", "--out",
                                         "{out}", "--no-progress"]),
    ("calibrate camera --board 100000x100000", ["calibrate", "camera", "{img}", "--board", "100000x100000:0.03:0.01",
                                                "--out", "{new}"]),
    ("info /dev/zero", ["info", "/dev/zero"]),
    ("decode /dev/zero", ["decode", "/dev/zero"]),
    ("info FIFO", ["info", "{fifo}"]),
    ("batch --sigma-range inf", ["batch", "{run}", "--out", "{out}", "--sigma-range", "inf", "--no-progress"]),
    ("ukf --sigma-range-per-m nan", ["ukf", "{run}", "--out", "{out}", "--sigma-range-per-m", "nan", "--no-progress"]),
    ("calibrate import-camera --size=-1x5", ["calibrate", "import-camera", "{camjson}", "--size=-1x5", "--out", "{new}"]),
    ("calibrate range nan row", ["calibrate", "range", "{badsweep}"]),
    ("unknown flag", ["simulate", "--no-such-flag"]),
    ("missing argument", ["batch"]),
    ("mocap --camera -1", ["mocap", "--camera", "-1", "--frames", "1", "--json"]),
    # found after issue 23 (tests/test_adversarial_23.py)
    ("simulate --out FIFO", ["simulate", "--duration", "5", "--out", "{fifo}", "--no-progress"]),
    ("batch --csv DIR holding a FIFO", ["batch", "{run}", "--out", "{out}", "--csv", "{fifodir}", "--no-progress"]),
    ("batch --tum DIR holding a FIFO", ["batch", "{run}", "--out", "{out}", "--tum", "{fifodir}", "--no-progress"]),
    ("compare --report DIR holding a FIFO", ["compare", "{run}", "--methods", "ukf", "--report", "{fifodir}",
                                            "--no-progress"]),
    ("simulate --out symlink loop", ["simulate", "--duration", "5", "--out", "{loop}", "--no-progress"]),
    ("simulate --out read-only log", ["simulate", "--duration", "5", "--out", "{ro}", "--no-progress"]),
    ("calibrate import-camera nested JSON", ["calibrate", "import-camera", "{deepjson}", "--out", "{new}"]),
    ("mocap decompression-bomb PNG", ["mocap", "{bomb}", "--json"]),
    ("calibrate camera decompression-bomb PNG", ["calibrate", "camera", "{bomb}", "{bomb}", "{bomb}", "--board",
                                                 "5x7:0.033:0.0165", "--out", "{new}"]),
    ("batch log: odometry v_mps text", ["batch", "{odo_text}", "--out", "{out}", "--no-progress"]),
    ("ukf log: odometry v_mps list", ["ukf", "{odo_list}", "--out", "{out}", "--no-progress"]),
    ("ukf log: scan t NaN", ["ukf", "{scan_nan}", "--out", "{out}", "--no-progress"]),
    ("compare log: scan t NaN", ["compare", "{scan_nan}", "--methods", "ukf,batch", "--report", "{tmp}/r",
                                 "--no-progress"]),
    ("batch log: range 1e308", ["batch", "{range_huge}", "--out", "{out}", "--no-progress"]),
    ("track log: range 1e308", ["track", "--replay", "{range_huge}", "--out", "{out}", "--no-progress"]),
    ("sweep --scheduler foo://::::", ["sweep", "--scheduler", "foo://::::", "--out", "{tmp}/sw", "--duration", "1"]),
    ("compare log: 20000 robots", ["compare", "{many_robots}", "--methods", "ukf", "--report", "{tmp}/r",
                                   "--no-progress"]),
]


@dataclass
class Outcome:
    """What one case did."""

    name: str
    value: str
    argv: list[str]
    result: str  #: refused | ok | traceback | hang | messy | data_loss
    rc: Optional[int]
    seconds: float
    stderr: str

    def to_dict(self) -> dict:
        """JSON-able form (stderr cut to its last 300 characters)."""
        return {"name": self.name, "value": self.value, "argv": self.argv, "result": self.result, "rc": self.rc,
                "seconds": round(self.seconds, 3), "stderr": self.stderr[-300:]}


def make_fixtures(root: Path) -> dict[str, str]:
    """The input files of the table under ``root``; returns the path of each placeholder."""
    import numpy as np

    from swarm_fg.cli.main import main

    root.mkdir(parents=True, exist_ok=True)
    paths = {k: str(root / n) for k, n in (("run", "run.mcap"), ("raw", "run.bin"), ("reg", "run.robots.toml"),
                                           ("sweep", "sweep.csv"), ("badsweep", "bad_sweep.csv"), ("img", "frame.png"),
                                           ("settings", "settings.toml"), ("camjson", "camera_calib.json"),
                                           ("mrclam", "mrclam"), ("fifo", "fifo"), ("noise", "noise.mcap"),
                                           ("fifodir", "fifodir"), ("loop", "loop1"), ("ro", "read_only.mcap"),
                                           ("deepjson", "camera_deep.json"), ("bomb", "bomb.png"),
                                           ("odo_text", "odo_text.mcap"), ("odo_list", "odo_list.mcap"),
                                           ("scan_nan", "scan_nan.mcap"), ("range_huge", "range_huge.mcap"),
                                           ("many_robots", "many_robots.mcap"))}
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = main(["simulate", "--robots", "3", "--duration", "5", "--out", paths["run"], "--raw-out", paths["raw"],
                   "--registry-out", paths["reg"], "--no-progress"])
        rc += main(["simulate", "--scenario", "noise_test", "--robots", "2", "--duration", "30", "--out",
                    paths["noise"], "--no-progress"])
    assert rc == 0
    from _mrclam_synth import write_run

    write_run(Path(paths["mrclam"]), duration_s=10.0)
    d = np.linspace(0.1, 1.0, 30)
    Path(paths["sweep"]).write_text("Dist (cm),Return strength\n" + "".join(f"{x * 100:.1f},{0.3 * x ** -1.9:.5f}\n" for x in d))
    Path(paths["badsweep"]).write_text("Dist (cm),Return strength\n10,30\n20,nan\n30,-1\n")
    import cv2

    cv2.imwrite(paths["img"], np.full((48, 64), 255, np.uint8))
    Path(paths["settings"]).write_text("[estimator]\nsigma_range_m = 0.1\n")
    Path(paths["camjson"]).write_text('{"Controller": {"camera_matrix": [[1000, 0, 960], [0, 1000, 540], [0, 0, 1]], '
                                      '"dist_coeffs_k1_k2_p1_p2_k3": [[0, 0, 0, 0, 0]]}}\n')
    if not os.path.exists(paths["fifo"]):
        os.mkfifo(paths["fifo"])
    _adversarial_fixtures(paths)
    return paths


def _adversarial_fixtures(paths: dict[str, str]) -> None:
    """The inputs of the reproductions found after issue 23: a folder of FIFOs named like the
    outputs, a symlink loop, a read-only log, nested JSON, a decompression-bomb PNG and logs with
    valid CRCs but bad values (one message per event, so single events can be altered)."""
    import struct
    import zlib

    from swarm_fg.io.log import LogWriter, read_log

    fifodir = Path(paths["fifodir"])
    fifodir.mkdir(exist_ok=True)
    for name in ("batch.csv", "batch_robot2.tum", "summary.json"):
        if not (fifodir / name).exists():
            os.mkfifo(fifodir / name)
    loop1, loop2 = Path(paths["loop"]), Path(paths["loop"]).with_name("loop2")
    if not loop1.is_symlink():
        os.symlink(loop2, loop1)
        os.symlink(loop1, loop2)
    Path(paths["ro"]).write_bytes(Path(paths["run"]).read_bytes())
    os.chmod(paths["ro"], 0o444)
    Path(paths["deepjson"]).write_text("[" * 100000 + "]" * 100000)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    Path(paths["bomb"]).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 100000, 100000, 8, 0, 0, 0, 0))
                                    + chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + chunk(b"IEND", b""))
    log = read_log(paths["run"])
    plain = Path(paths["run"]).with_name("plain.mcap")
    with LogWriter(plain, log.config) as w:
        w.write_all(sorted([*log.odometry, *log.scans, *log.ground_truth], key=lambda e: e.t))

    def once(topic, key, value):
        def m(t, d, st):
            if t == topic and (key != "range_m" or d.get("detections")) and not st.get(topic):
                st[topic] = 1
                if key == "range_m":
                    d["detections"][0]["range_m"] = value
                else:
                    d[key] = value
            return d
        return m

    def many(t, d, st):
        if t == "/config":
            d["robots"] = [dict(d["robots"][0], id=i, bin=i) for i in range(20000)]
        return d

    for key, mutate in (("odo_text", once("/odometry", "v_mps", "fast")), ("odo_list", once("/odometry", "v_mps", [1, 2])),
                        ("scan_nan", once("/scans", "t", float("nan"))), ("range_huge", once("/scans", "range_m", 1e308)),
                        ("many_robots", many)):
        crafted_log(plain, Path(paths[key]), mutate)


def expand(argv: list[str], value: str, paths: dict[str, str], case_dir: Path) -> list[str]:
    """``argv`` with the value and the placeholders filled in (value placeholders too)."""
    value = value.format(tmp=str(case_dir), keep=str(case_dir / "keep"), fifo=paths["fifo"])
    fill = dict(paths, tmp=str(case_dir), keep=str(case_dir / "keep"), out=str(case_dir / "out.mcap"),
                new=str(case_dir / "new.toml"), file=str(case_dir / "file.toml"))
    return [a.replace("{v}", value).format(**fill) if "{" in a else a for a in argv]


def prepare_case_dir(case_dir: Path, paths: dict[str, str], file_text: Optional[str] = None) -> None:
    """A fresh folder with the files a failing command must leave alone: ``out.mcap`` (a copy
    of the run log: an output swarm_fg may replace) and a ``keep/`` folder holding ``keep/note.txt``."""
    (case_dir / "keep").mkdir(parents=True, exist_ok=True)
    (case_dir / "out.mcap").write_bytes(Path(paths["run"]).read_bytes())
    (case_dir / "keep" / "note.txt").write_text("existing file\n")
    if file_text is not None:
        (case_dir / "file.toml").write_text(file_text)


def snapshot(paths: list[Path]) -> dict[str, Optional[str]]:
    """Content hash of each existing regular file under the given files/folders."""
    out: dict[str, Optional[str]] = {}
    for p in paths:
        files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else []
        for f in files:
            out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


class _Timeout(BaseException):
    """Raised in the main thread when a case runs past its limit."""


@contextlib.contextmanager
def _time_limit(seconds: float):
    """Raise _Timeout in the main thread after ``seconds`` (SIGALRM)."""
    def on_alarm(signum, frame):
        raise _Timeout()

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def classify(rc: Optional[int], stderr: str, timed_out: bool, changed: bool) -> str:
    """The result word of a finished (or timed-out) case."""
    if timed_out:
        return "hang"
    if "Traceback" in stderr or rc is None or rc < 0 or rc > 128 and rc != 130:
        return "traceback"
    if rc == 0:
        return "ok"
    if changed:
        return "data_loss"
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    return "refused" if len(lines) == 1 else "messy"


def run_in_process(argv: list[str], limit_s: float) -> tuple[Optional[int], str, bool]:
    """(exit code, stderr, timed out) of ``swarm_fg.cli.main.main(argv)`` run here; an
    uncaught exception is reported as a traceback on the captured stderr."""
    import traceback

    from swarm_fg.cli.main import main

    err = io.StringIO()
    rc: Optional[int] = None
    timed_out = False
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        try:
            with _time_limit(limit_s):
                rc = main(argv)
        except _Timeout:
            timed_out = True
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 2
        except BaseException:  # noqa: BLE001 - a bug: reported as a traceback
            traceback.print_exc(file=err)
    return rc, err.getvalue(), timed_out


def run_subprocess(argv: list[str], limit_s: float, cwd: Path) -> tuple[Optional[int], str, bool]:
    """(exit code, stderr, timed out) of ``python -m swarm_fg.cli.main argv`` (negative code: a signal)."""
    proc = subprocess.Popen([sys.executable, "-m", "swarm_fg.cli.main", *argv], cwd=cwd, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=limit_s)
        return proc.returncode, err, False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        return None, err, True


def run_case(name: str, argv: list[str], value: str, paths: dict[str, str], case_dir: Path, limit_s: float,
             file_text: Optional[str] = None, subprocess_mode: bool = False) -> Outcome:
    """Run one case in a fresh ``case_dir`` and classify it (a failing command must leave the
    existing output, the ``keep/`` folder and every input file as they were)."""
    prepare_case_dir(case_dir, paths, file_text)
    full = expand(argv, value, paths, case_dir)
    watched = [case_dir / "out.mcap", case_dir / "keep"] + [Path(paths[k]) for k in (
        "run", "raw", "reg", "sweep", "img", "settings", "camjson", "noise", "mrclam", "ro")]
    before = snapshot(watched)
    t0 = time.perf_counter()
    if subprocess_mode:
        rc, err, timed_out = run_subprocess(full, limit_s, case_dir)
    else:
        rc, err, timed_out = run_in_process(full, limit_s)
    seconds = time.perf_counter() - t0
    changed = before != {k: v for k, v in snapshot(watched).items() if k in before}
    return Outcome(name, value, full, classify(rc, err, timed_out, changed and rc != 0), rc, seconds, err)


def crafted_log(src: Path, dst: Path, mutate) -> Path:
    """A copy of log ``src`` with each message's JSON payload passed through ``mutate(topic, dict, state)``
    (valid CRCs, bad values: what a hand-made or buggy writer could produce)."""
    import copy
    import json

    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f:
        msgs = [(sc.name, sc.encoding, sc.data, ch.topic, ch.message_encoding, m.log_time, m.publish_time,
                 m.sequence, json.loads(m.data)) for sc, ch, m in make_reader(f).iter_messages()]
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="swarm_fg")
        sids: dict = {}
        cids: dict = {}
        state: dict = {}
        for sn, se, sd, topic, me, lt, pt, seq, d in msgs:
            if sn not in sids:
                sids[sn] = w.register_schema(sn, se, sd)
            if topic not in cids:
                cids[topic] = w.register_channel(topic, me, sids[sn])
            w.add_message(cids[topic], lt, json.dumps(mutate(topic, copy.deepcopy(d), state)).encode(), pt, seq)
        w.finish()
    return dst
