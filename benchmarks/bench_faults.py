"""Fault sweep of the ``swarm-fg`` command line: every numeric and path flag of every
subcommand with bad values (the test's set of tests/test_cli_bad_values.py plus more), bad
values inside settings, registry and grid files, and the reproductions reported in issue 23,
each run in a subprocess too. Writes benchmarks/results/faults.json and faults.md.

Counts: attempts, clean refusals (one line on stderr, exit code != 0), correct results (exit
code 0), tracebacks (or crashes by a signal), hangs (over the time limit), data-loss cases (an
existing output or input file changed by a failing command) and messy refusals (a failure
with more or less than one line on stderr). Controls: each command's base invocation with a
good value, which must not be refused, so that the refusals are the values' doing.

    python benchmarks/bench_faults.py [--limit S] [--quick]
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from _bad_values import BAD, EXTRA, FILE_CASES, REPRODUCTIONS, cases, make_fixtures, run_case  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
COUNTED = ("refused", "ok", "traceback", "hang", "data_loss", "messy")
#: a good value per kind of numeric flag (path kinds take the fixtures)
GOOD = {"pos": "1", "nonneg": "0", "frac": "0.5", "float": "0", "int_pos": "2", "int_nonneg": "2", "seed": "3",
        "port": "0", "robot_id": "3", "speed": "10", "float32": "1.5", "seed_list": "1-2", "int_list": "2",
        "board": "5x7:0.033:0.0165", "size": "640x480", "camera": None}
#: good values of flags whose kind's good value does not fit them; None: no control (calibrate
#: camera needs real board images, mocap --camera a camera, send a gateway)
GOOD_BY_NAME = {"track --fixed-lag": "3", "demo --duration": "10", "calibrate camera --min-corners": None,
                "calibrate camera --board": None}


def run_table(root: Path, paths: dict, limit_s: float, quick: bool) -> list:
    """Every flag x value of the table, in-process."""
    out = []
    i = 0
    for name, argv, kind in cases():
        for value in BAD[kind] + ([] if quick else EXTRA.get(kind, [])):
            i += 1
            out.append(run_case(name, argv, value, paths, root / f"t{i}", limit_s))
    return out


def run_files(root: Path, paths: dict, limit_s: float) -> list:
    """Bad values in settings, registry and grid files, in-process."""
    return [run_case(name, argv, "", paths, root / f"f{i}", limit_s, file_text=text)
            for i, (name, argv, _file, text) in enumerate(FILE_CASES)]


def run_reproductions(root: Path, paths: dict, limit_s: float) -> list:
    """The reported reproductions, each in its own process (a hang or a crash cannot take the
    sweep down, and what the console script does is what is measured)."""
    return [run_case(name, argv, "", paths, root / f"r{i}", limit_s, subprocess_mode=True)
            for i, (name, argv) in enumerate(REPRODUCTIONS)]


def run_subprocess_sample(root: Path, paths: dict, limit_s: float) -> list:
    """The first bad value of every flag again, in a subprocess (checks the in-process results
    hold for the console script)."""
    return [run_case(name, argv, BAD[kind][0], paths, root / f"s{i}", limit_s, subprocess_mode=True)
            for i, (name, argv, kind) in enumerate(cases())]


def run_controls(root: Path, paths: dict, limit_s: float) -> list:
    """Each numeric flag with a good value: must not be refused (see GOOD_BY_NAME for the
    flags without a control)."""
    out = []
    for i, (name, argv, kind) in enumerate(cases()):
        good = GOOD_BY_NAME.get(name, GOOD.get(kind))
        if good is None or name.startswith("send"):
            continue
        out.append(run_case(name, argv, good, paths, root / f"c{i}", limit_s))
    return out


def summary(outcomes: list) -> dict:
    """Counts per result word, and the attempts."""
    c = collections.Counter(o.result for o in outcomes)
    return {"attempts": len(outcomes), **{k: c.get(k, 0) for k in COUNTED}}


def write_markdown(path: Path, sections: dict, controls: list, wall_s: float, limit_s: float) -> None:
    """faults.md: the counts per section, the failures listed, the controls."""
    lines = ["# Fault sweep of the command line", "",
             f"`python benchmarks/bench_faults.py`: {wall_s:.0f} s wall, time limit {limit_s:g} s per case. "
             "A clean refusal is exit code != 0 with one line on stderr; a correct result exit code 0; data loss "
             "an existing file (output or input) changed by a failing command.", "",
             "| set | attempts | clean refusals | correct results | tracebacks | hangs | data loss | messy refusals |",
             "|---|---|---|---|---|---|---|---|"]
    total = []
    for name, outs in sections.items():
        s = summary(outs)
        total += outs
        lines.append(f"| {name} | {s['attempts']} | {s['refused']} | {s['ok']} | {s['traceback']} | {s['hang']} | "
                     f"{s['data_loss']} | {s['messy']} |")
    s = summary(total)
    lines.append(f"| **all** | {s['attempts']} | {s['refused']} | {s['ok']} | {s['traceback']} | {s['hang']} | "
                 f"{s['data_loss']} | {s['messy']} |")
    bad = [o for o in total if o.result not in ("refused", "ok")]
    lines += ["", f"## Failures ({len(bad)})", ""]
    lines += [f"- `{o.name}` = `{o.value}`: {o.result} (rc {o.rc}): {o.stderr.strip()[-200:]}" for o in bad] or ["none"]
    lines += ["", "## Reproductions of issue 23 (subprocess)", "", "| reproduction | result | exit code | stderr |",
              "|---|---|---|---|"]
    for o in sections.get("reproductions", []):
        msg = o.stderr.strip().splitlines()[-1] if o.stderr.strip() else ""
        lines.append(f"| `{o.name}` | {o.result} | {o.rc} | {msg.replace('|', '/')[:160]} |")
    refused = [o for o in controls if o.result != "ok"]
    lines += ["", f"## Controls: good values ({len(controls)}, {len(controls) - len(refused)} accepted)", ""]
    lines += [f"- `{o.name}` = `{o.value}`: {o.result}: {o.stderr.strip()[-200:]}" for o in refused] or ["all accepted"]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    """Run the sweep and write the results; exit code 1 when a traceback, hang or data loss was found."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--limit", type=float, default=30.0, help="time limit per case, s (default 30)")
    ap.add_argument("--quick", action="store_true", help="the test's values only, no subprocess sample")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_faults_") as tmp:
        root = Path(tmp)
        paths = make_fixtures(root / "inputs")
        sections = {"flags x bad values": run_table(root, paths, args.limit, args.quick),
                    "settings / registry / grid files": run_files(root, paths, args.limit),
                    "reproductions": run_reproductions(root, paths, args.limit)}
        if not args.quick:
            sections["subprocess sample"] = run_subprocess_sample(root, paths, args.limit)
        controls = run_controls(root, paths, args.limit)
    wall = time.perf_counter() - t0
    everything = [o for outs in sections.values() for o in outs]
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "faults.json").write_text(json.dumps({
        "limit_s": args.limit, "wall_s": round(wall, 1), "quick": args.quick,
        "summary": summary(everything), "sections": {k: summary(v) for k, v in sections.items()},
        "controls": summary(controls),
        "failures": [o.to_dict() for o in everything if o.result not in ("refused", "ok")],
        "reproductions": [o.to_dict() for o in sections["reproductions"]],
        "cases": [o.to_dict() for o in everything],
    }, indent=1))
    write_markdown(RESULTS / "faults.md", sections, controls, wall, args.limit)
    s = summary(everything)
    print(f"faults: {s['attempts']} attempts, {s['refused']} clean refusals, {s['ok']} correct results, "
          f"{s['traceback']} tracebacks, {s['hang']} hangs, {s['data_loss']} data loss, {s['messy']} messy; "
          f"controls {summary(controls)['ok']}/{len(controls)} accepted ({wall:.0f} s)")
    return 1 if s["traceback"] or s["hang"] or s["data_loss"] else 0


if __name__ == "__main__":
    sys.exit(main())
