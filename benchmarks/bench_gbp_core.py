"""The per-robot GBP core in C (firmware/core/gbp_core.c) beside the Python GBPNode it mirrors
(issue 27 item 5), on one recorded message sequence.

1. A simulated ``flock`` (``--robots``, ``--duration``, ``--seed``) runs through the decentralized
   runner; every call on the GBP nodes of the robots in ``--record`` is written to a script
   (firmware/vectors/gen_gbp_vectors.py), which also times the Python ``GBPNode.iterate`` calls.
2. The script is replayed through gbp_core on the host (gcc -O2; double, and the float build
   ``-DGBP_SINGLE``): the largest disagreement with Python and the time per GBP iteration
   (best of ``--repeats``). Python and C time the same iterations of the same nodes.
3. Cortex-M4 sizes for the Teensy 3.2 (MK20DX256: Cortex-M4 without FPU, ``-mfloat-abi=soft``,
   -Os): the core's flash linked into a minimal newlib-nano program (minus the same program
   without it), its RAM (one ``gbp_node`` at the compiled limits), the stack of gbp_iterate's
   deepest chain (-fstack-usage); beside an estimate of the existing robot firmware's RAM from its
   source (robot/robot.ino cannot be built here without Teensyduino).
4. If ``qemu-system-arm`` is installed: the same script replayed on an emulated Cortex-M4
   (mps2-an386, ``-icount shift=0``), SysTick ticks around gbp_iterate converted to executed
   instructions with a calibration loop of known length. QEMU does not model cycles: the figure is
   instructions, not cycles.

Writes benchmarks/results/NAME.json and NAME.md (``--name``, default gbp_core).

    python benchmarks/bench_gbp_core.py [--robots 20] [--duration 60] [--record 2 7 12 17] [--seed 1]
        [--repeats 3] [--no-qemu] [--name gbp_core]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from _machine import reference_loop_s

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware"
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
ARM = ["-std=c99", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-Wall", "-Wextra", "-Werror"]
ARM_SIZE = [
    *ARM,
    "-Os",
    "-ffunction-sections",
    "-fdata-sections",
    "--specs=nano.specs",
    "--specs=nosys.specs",
    "-Wl,--gc-sections",
]
TEENSY_RAM = 64 * 1024
TEENSY_FLASH = 256 * 1024

# The existing robot firmware's RAM, read off firmware/robot/robot.ino and the libraries it uses
# (bytes; an estimate, not a link map: the sketch needs Teensyduino to build).
FIRMWARE_RAM_ESTIMATE = [
    ("sweep buffers raw_data[181 x 5] float + row_time_us[181]", 181 * 5 * 4 + 181 * 4),
    ("other sketch globals (EEPROM config, state)", 128),
    ("2 x AudioAnalyzeFFT1024 (buffer[2048] int16, output[512] uint16, block list)", 2 * (4096 + 1024 + 64)),
    ("AudioMemory(20): 20 audio blocks of 128 samples", 20 * 260),
    ("AudioInputAnalogStereo DMA buffers", 2 * 2 * 128 * 2),
    ("plainRFM69 setBufferSize(10): 10 packets of 66 B", 10 * 66),
    ("Teensyduino core: USB buffers, serial, SPI, timers (approx.)", 2048),
    ("main stack: sendFrame raw[256] + frame parse + scan packet + ISRs (approx.)", 2048),
]


def _run(cmd: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)


def _stats(stdout: str) -> dict[str, float]:
    return {k: float(v) for k, v in re.findall(r"(\w+) ([-+0-9.e]+)", stdout)}


def _limits() -> dict[str, int]:
    h = (FW / "core" / "gbp_core.h").read_text()
    return {m: int(v) for m, v in re.findall(r"#define (GBP_MAX_\w+) (\d+)", h)}


def _size(elf: Path) -> dict[str, int]:
    out = _run(["arm-none-eabi-size", str(elf)]).stdout.splitlines()[-1].split()
    return {"text": int(out[0]), "data": int(out[1]), "bss": int(out[2])}


def _arm_sizes(tmp: Path) -> dict[str, Any]:
    core = str(FW / "core" / "gbp_core.c")
    probe = str(FW / "m4" / "size_probe.c")
    out: dict[str, Any] = {}
    base = tmp / "probe_none.elf"
    _run(["arm-none-eabi-gcc", *ARM_SIZE, "-DNO_GBP", "-o", str(base), probe, "-lm"])
    b = _size(base)
    for kind, flags in (("double", []), ("float", ["-DGBP_SINGLE"])):
        elf = tmp / f"probe_{kind}.elf"
        _run(["arm-none-eabi-gcc", *ARM_SIZE, *flags, "-o", str(elf), probe, core, "-lm"])
        s = _size(elf)
        obj = tmp / f"node_{kind}.o"
        _run(["arm-none-eabi-gcc", *ARM, "-Os", *flags, "-c", str(FW / "m4" / "node_ram.c"), "-o", str(obj)])
        su_obj = tmp / f"su_{kind}.o"
        _run(["arm-none-eabi-gcc", *ARM, "-Os", *flags, "-fstack-usage", "-c", core, "-o", str(su_obj)])
        frames = {}
        for line in su_obj.with_suffix(".su").read_text().splitlines():
            loc, n, _ = line.split("\t")
            frames[loc.rsplit(":", 1)[-1]] = int(n)
        chain = ["gbp_iterate", "update_factor", "incoming", "gbp_subtract", "from_information", "eig3"]
        out[kind] = {
            "flash_bytes": s["text"] + s["data"] - b["text"] - b["data"],
            "node_ram_bytes": _size(obj)["bss"],
            "iterate_stack_bytes": sum(frames.get(f, 0) for f in chain),
            "iterate_stack_frames": {f: frames[f] for f in chain if f in frames},
        }
    return out


def _qemu(tmp: Path, script: Path) -> dict[str, Any] | None:
    qemu = shutil.which("qemu-system-arm")
    if qemu is None:
        return None
    build = tmp / "m4"
    _run(["make", "-C", str(FW), "m4", f"BUILD={build}"])
    base = [qemu, "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none", "-icount", "shift=0"]

    def semi(elf: Path, *args: str) -> dict[str, float]:
        cfg = "enable=on,target=native,arg=m4" + "".join(f",arg={a}" for a in args)
        p = subprocess.run(
            [*base, "-kernel", str(elf), "-semihosting-config", cfg], capture_output=True, text=True, timeout=3600
        )
        return _stats(p.stdout) | {"rc": float(p.returncode)}

    loops = 10_000_000
    cal = semi(build / "m4_double.elf", "calibrate", str(loops))
    insn_per_tick = 2 * loops / cal["ticks"]
    out: dict[str, Any] = {
        "machine": "mps2-an386 (Cortex-M4), qemu -icount shift=0",
        "calibration": {
            "loops": loops,
            "instructions": 2 * loops,
            "ticks": cal["ticks"],
            "instructions_per_tick": insn_per_tick,
        },
        "version": _run([qemu, "--version"]).stdout.splitlines()[0],
    }
    for kind in ("double", "float"):
        r = semi(build / f"m4_{kind}.elf", str(script), "1" if kind == "float" else "2e-6")
        out[kind] = {
            "rc": r["rc"],
            "failures": r.get("failures"),
            "worst_mean_rel": r.get("worst_mean_rel"),
            "worst_lam_rel": r.get("worst_lam_rel"),
            "worst_belief_mahal": r.get("worst_belief_mahal"),
            "iterations": r.get("iterations"),
            "instructions_per_iteration": r["ticks_in_iterate"] * insn_per_tick / r["iterations"],
        }
        out[kind]["ms_per_iteration_at_96mhz_1ipc"] = out[kind]["instructions_per_iteration"] / 96e3
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=20, help="robots in the simulated flock")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    ap.add_argument("--record", type=int, nargs="+", default=[2, 7, 12, 17], help="robot ids whose nodes are recorded")
    ap.add_argument("--seed", type=int, default=1, help="simulation and radio seed")
    ap.add_argument("--repeats", type=int, default=3, help="host replays (best time kept)")
    ap.add_argument("--no-qemu", action="store_true", help="skip the emulated Cortex-M4 run")
    ap.add_argument("--name", default="gbp_core", help="results/NAME.{json,md}")
    ap.add_argument(
        "--script",
        type=Path,
        help="replay this recording (gen_gbp_vectors.py OUT --stats OUT.json, the run options as given here) "
        "instead of recording one",
    )
    a = ap.parse_args()
    ref0 = reference_loop_s()
    started = dt.datetime.now(dt.UTC)
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        script, stats_path = tmp / "script.txt", tmp / "stats.json"
        if a.script is not None:
            script, stats_path = a.script, a.script.with_suffix(".json")
        gen = [
            sys.executable,
            str(FW / "vectors" / "gen_gbp_vectors.py"),
            str(script),
            "--robots",
            str(a.robots),
            "--duration",
            str(a.duration),
            "--seed",
            str(a.seed),
            "--stats",
            str(stats_path),
            "--record",
            *map(str, a.record),
        ]
        if a.script is None:
            _run(gen, timeout=7200)
        per_robot = json.loads(stats_path.read_text())
        py_s = sum(r["iterate_s"] for r in per_robot.values())
        py_it = sum(r["iterations"] for r in per_robot.values())
        host: dict[str, Any] = {}
        for kind, flags in (("double", []), ("float", ["-DGBP_SINGLE"])):
            exe = tmp / f"replay_{kind}"
            _run(
                [
                    "gcc",
                    *CFLAGS,
                    *flags,
                    "-o",
                    str(exe),
                    str(FW / "tests" / "replay_gbp.c"),
                    str(FW / "core" / "gbp_core.c"),
                    "-lm",
                ]
            )
            runs = []
            for _ in range(a.repeats):
                p = subprocess.run(
                    [str(exe), str(script), "2e-6" if kind == "double" else "1"],
                    capture_output=True,
                    text=True,
                    timeout=3600,
                )
                runs.append(_stats(p.stdout) | {"rc": float(p.returncode)})
            best = min(runs, key=lambda r: r["us_per_iteration"])
            host[kind] = {
                k: best[k]
                for k in (
                    "rc",
                    "checks",
                    "failures",
                    "worst_mean_rel",
                    "worst_lam_rel",
                    "worst_belief_mahal",
                    "iterations",
                    "us_per_iteration",
                )
            }
        sizes = _arm_sizes(tmp)
        qemu = None if a.no_qemu else _qemu(tmp, script)
    ref1 = reference_loop_s()
    fw_ram = sum(n for _, n in FIRMWARE_RAM_ESTIMATE)
    python_us = 1e6 * py_s / py_it
    res: dict[str, Any] = {
        "measured_utc": started.strftime("%Y-%m-%d %H:%M UTC"),
        "command": "python benchmarks/bench_gbp_core.py " + " ".join(sys.argv[1:]),
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "reference_loop_s": [ref0, ref1],
            "load_avg": list(os.getloadavg()),
        },
        "run": {"robots": a.robots, "duration_s": a.duration, "seed": a.seed, "recorded": a.record},
        "limits": _limits(),
        "node_sizes_seen": per_robot,
        "python": {"iterations": py_it, "us_per_iteration": python_us},
        "host_c": host,
        "python_over_c": python_us / host["double"]["us_per_iteration"],
        "cortex_m4": sizes,
        "qemu": qemu,
        "firmware_ram_estimate": {"items": FIRMWARE_RAM_ESTIMATE, "total_bytes": fw_ram},
        "teensy32": {"ram_bytes": TEENSY_RAM, "flash_bytes": TEENSY_FLASH},
    }
    for kind in ("double", "float"):
        s = sizes[kind]
        res["cortex_m4"][kind]["ram_with_firmware_bytes"] = fw_ram + s["node_ram_bytes"] + s["iterate_stack_bytes"]
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{a.name}.json").write_text(json.dumps(res, indent=1) + "\n")
    (out / f"{a.name}.md").write_text(_markdown(res))
    print((out / f"{a.name}.md").read_text())


def _markdown(r: dict[str, Any]) -> str:
    h, q, m4 = r["host_c"], r["qemu"], r["cortex_m4"]
    lim = r["limits"]
    seen = r["node_sizes_seen"]
    mx = {
        k: max(int(v[k]) for v in seen.values()) for k in ("vars", "factors", "remote_vars", "remote_v2f", "remote_f2v")
    }
    fw = r["firmware_ram_estimate"]["total_bytes"]
    lines = [
        "# The per-robot GBP core in C (issue 27 item 5)",
        "",
        (
            f"Measured {r['measured_utc']}: `{r['command']}`; load average "
            f"{', '.join(f'{x:.1f}' for x in r['machine']['load_avg'])}, reference loop "
            f"{r['machine']['reference_loop_s'][0]:.2f} / {r['machine']['reference_loop_s'][1]:.2f} s (before / after)."
        ),
        (
            f"Flock of {r['run']['robots']} robots, {r['run']['duration_s']:.0f} s, seed {r['run']['seed']}; "
            f"the GBP nodes of robots {', '.join(map(str, r['run']['recorded']))} recorded and replayed."
        ),
        "",
        "## Agreement with the Python GBPNode and host speed",
        "",
        (
            "Error: max |C - Python| / max(1, max |Python|) over every mean and information matrix after every "
            "iterate call; belief sigmas: the largest Mahalanobis distance of a C belief mean from Python's."
        ),
        "",
        "| build | checks | failures | worst mean | worst information | worst belief (sigmas) | us per iteration |",
        "|---|---|---|---|---|---|---|",
        f"| Python GBPNode | | | | | | {r['python']['us_per_iteration']:.0f} |",
    ]
    for kind in ("double", "float"):
        x = h[kind]
        lines.append(
            f"| C {kind} (host gcc -O2) | {x['checks']:.0f} | {x['failures']:.0f} | {x['worst_mean_rel']:.2g} "
            f"| {x['worst_lam_rel']:.2g} | {x['worst_belief_mahal']:.2g} | {x['us_per_iteration']:.1f} |"
        )
    lines += [
        "",
        (
            f"Python / C (double) time per iteration on the same {r['python']['iterations']:.0f} iterations: "
            f"{r['python_over_c']:.0f}x. The float build's failures are against the double bound (2e-6); "
            "it is listed for its disagreement."
        ),
        "",
        "## Limits and the largest tables seen in this run",
        "",
        "| table | limit | largest seen |",
        "|---|---|---|",
        f"| own variables | {lim['GBP_MAX_VARS']} | {mx['vars']} |",
        f"| own factors | {lim['GBP_MAX_FACTORS']} | {mx['factors']} |",
        f"| remote variables | {lim['GBP_MAX_REMOTE_VARS']} | {mx['remote_vars']} |",
        f"| received v2f / f2v | {lim['GBP_MAX_REMOTE_MSGS']} each | {mx['remote_v2f']} / {mx['remote_f2v']} |",
        "",
        "## Teensy 3.2 (Cortex-M4 without FPU, 64 KB RAM, 256 KB flash)",
        "",
        (
            "| build | flash (core + soft-float + libm) | RAM: one gbp_node | stack of gbp_iterate | "
            "RAM with the firmware's (estimated) |"
        ),
        "|---|---|---|---|---|",
    ]
    for kind in ("double", "float"):
        s = m4[kind]
        lines.append(
            f"| {kind} | {s['flash_bytes']} B | {s['node_ram_bytes']} B | {s['iterate_stack_bytes']} B | "
            f"{s['ram_with_firmware_bytes']} B of {r['teensy32']['ram_bytes']} "
            f"({100 * s['ram_with_firmware_bytes'] / r['teensy32']['ram_bytes']:.0f} %) |"
        )
    lines += ["", f"The existing firmware's RAM, estimated from robot/robot.ino (not built here): {fw} B:", ""]
    lines += [f"- {name}: {n} B" for name, n in r["firmware_ram_estimate"]["items"]]
    lines += ["", "## Emulated Cortex-M4 (QEMU)", ""]
    if q is None:
        lines.append("qemu-system-arm not installed: not measured.")
    else:
        c = q["calibration"]
        lines += [
            (
                f"{q['version']}, {q['machine']}. Calibration: {c['instructions']} instructions of a two-instruction "
                f"loop took {c['ticks']:.0f} SysTick ticks, {c['instructions_per_tick']:.1f} instructions per tick. "
                "QEMU does not model cycles or the flash wait states: these are executed instructions; the time "
                "column assumes one instruction per cycle at 96 MHz (a lower bound on the time)."
            ),
            "",
            (
                "| build (-O2, soft float) | failures | worst mean | worst belief (sigmas) | instructions per iteration "
                "| ms per iteration at 96 MHz, 1 instruction/cycle |"
            ),
            "|---|---|---|---|---|---|",
        ]
        for kind in ("double", "float"):
            x = q[kind]
            lines.append(
                f"| {kind} | {x['failures']:.0f} | {x['worst_mean_rel']:.2g} | {x['worst_belief_mahal']:.2g} "
                f"| {x['instructions_per_iteration']:.3g} | {x['ms_per_iteration_at_96mhz_1ipc']:.1f} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
