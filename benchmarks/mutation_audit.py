"""Mutation audit: put named, plausible defects into a copy of the product and check the tests see each.

Each defect ("mutant") lives in ``benchmarks/mutants/<area>.toml`` as a ``[[mutant]]`` table:

- ``name``: a short identifier (unique over all files);
- ``defect``: one sentence a reviewer understands (what a developer might plausibly get wrong);
- ``file``: the path of the source file, relative to the repository root;
- ``find`` / ``replace``: an exact text found exactly once in ``file`` and what replaces it;
- ``tests``: the pytest selection expected to kill it (paths or node ids). The README's test
  command runs a superset of every selection, so a mutant killed by its selection is killed by
  that command too; ``--full`` checks this directly by running the whole suite per mutant.

For every mutant the script copies the tracked tree into a scratch folder (beside a link to
``../shared``, so tests find the real data as in a checkout), applies the patch, runs pytest
with the copy first on ``PYTHONPATH`` (subprocesses started by tests import the mutated
package too), and records whether it failed. A baseline run of the unmutated copy over the
union of all selections must pass first, or no result would mean anything.

Usage::

    python benchmarks/mutation_audit.py            # every mutant, its own selection
    python benchmarks/mutation_audit.py --only NAME [--only NAME ...]
    python benchmarks/mutation_audit.py --full     # the README's whole suite per mutant (slow)

Writes ``benchmarks/results/mutation.md`` and ``mutation.json`` (not with ``--only``) and exits
1 when a mutant survives.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MUTANTS = ROOT / "benchmarks" / "mutants"
RESULTS = ROOT / "benchmarks" / "results"
SHARED = ROOT.parent / "shared"


@dataclass(frozen=True)
class Mutant:
    """One named defect: an exact text replacement in one source file."""

    name: str
    area: str
    defect: str
    file: str
    find: str
    replace: str
    tests: tuple[str, ...]


def load_mutants(folder: Path = MUTANTS) -> list[Mutant]:
    """Every ``[[mutant]]`` of every ``*.toml`` in ``folder``; the file stem is the area."""
    mutants: list[Mutant] = []
    for path in sorted(folder.glob("*.toml")):
        with path.open("rb") as fh:
            doc = tomllib.load(fh)
        for entry in doc.get("mutant", []):
            missing = {"name", "defect", "file", "find", "replace", "tests"} - entry.keys()
            if missing:
                raise SystemExit(f"{path.name}: mutant {entry.get('name', '?')} lacks {sorted(missing)}")
            mutants.append(
                Mutant(
                    name=entry["name"],
                    area=path.stem,
                    defect=entry["defect"],
                    file=entry["file"],
                    find=entry["find"],
                    replace=entry["replace"],
                    tests=tuple(entry["tests"]),
                )
            )
    names = [m.name for m in mutants]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise SystemExit(f"mutant names used twice: {dupes}")
    return mutants


def tracked_files(root: Path) -> list[str]:
    """The files git tracks plus untracked files it does not ignore, relative to ``root``."""
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=root, check=True, capture_output=True,
    ).stdout
    return [p for p in out.decode().split("\0") if p and (root / p).is_file()]


def make_copy(root: Path, scratch: Path) -> Path:
    """Copy the tree into ``scratch/main`` with ``scratch/shared`` linking to the real data."""
    dest = scratch / "main"
    for rel in tracked_files(root):
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, target)
    if SHARED.exists():
        (scratch / "shared").symlink_to(SHARED.resolve())
    return dest


def apply(copy: Path, mutant: Mutant) -> str:
    """Apply ``mutant`` inside ``copy``; return the original text to restore."""
    path = copy / mutant.file
    if not path.is_file():
        raise SystemExit(f"mutant {mutant.name}: no file {mutant.file}")
    text = path.read_text()
    count = text.count(mutant.find)
    if count != 1:
        raise SystemExit(f"mutant {mutant.name}: its 'find' text occurs {count} times in {mutant.file} (need 1)")
    path.write_text(text.replace(mutant.find, mutant.replace))
    return text


_FAILED = re.compile(r"^(?:FAILED|ERROR) (\S+)", re.MULTILINE)


def run_pytest(copy: Path, selection: list[str], timeout_s: float, workers: int) -> tuple[str, list[str], float, str]:
    """Run pytest in ``copy``; return (outcome, failing test ids, seconds, output tail).

    outcome is "passed", "failed" (a test failed or errored), "timeout" or "error" (pytest
    could not run the selection: usage error, nothing collected).
    """
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.pop("PYTEST_ADDOPTS", None)
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-rfE"]
    if workers > 1:
        cmd += ["-n", str(workers)]
    cmd += selection
    start = time.monotonic()
    try:
        proc = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return "timeout", [], time.monotonic() - start, ""
    seconds = time.monotonic() - start
    out = proc.stdout + proc.stderr
    failing = sorted(set(_FAILED.findall(out)))
    if proc.returncode == 0:
        outcome = "passed"
    elif proc.returncode == 1 or failing:
        outcome = "failed"
    else:
        outcome = "error"
    return outcome, failing, seconds, out[-3000:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", action="append", default=[], metavar="NAME", help="run only this mutant (repeatable)")
    parser.add_argument("--full", action="store_true", help="run the README's whole test suite per mutant instead of its selection")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run before it counts as a hang (default 900)")
    parser.add_argument("--workers", type=int, default=1, help="pytest-xdist workers per run (default 1; 2 with --full is sensible)")
    parser.add_argument("--keep", action="store_true", help="keep the scratch copy and print where it is")
    args = parser.parse_args(argv)

    mutants = load_mutants()
    if args.only:
        unknown = sorted(set(args.only) - {m.name for m in mutants})
        if unknown:
            parser.error(f"no mutant named {unknown}")
        mutants = [m for m in mutants if m.name in args.only]
    scratch = Path(tempfile.mkdtemp(prefix="swarm_fg_mutants_"))
    try:
        copy = make_copy(ROOT, scratch)
        for m in mutants:  # check every patch applies before spending time on tests
            original = apply(copy, m)
            (copy / m.file).write_text(original)

        union = sorted({t for m in mutants for t in m.tests})
        baseline_sel = [] if args.full else union
        outcome, failing, seconds, tail = run_pytest(copy, baseline_sel, args.timeout, args.workers)
        print(f"baseline ({'whole suite' if args.full else f'{len(union)} selections'}): {outcome} in {seconds:.0f} s", flush=True)
        if outcome != "passed":
            print(tail, file=sys.stderr)
            print("the unmutated tree does not pass; no mutant result would mean anything", file=sys.stderr)
            return 2

        rows = []
        for i, m in enumerate(mutants, 1):
            original = apply(copy, m)
            try:
                selection = [] if args.full else list(m.tests)
                outcome, failing, seconds, tail = run_pytest(copy, selection, args.timeout, args.workers)
            finally:
                (copy / m.file).write_text(original)
            killed = outcome in ("failed", "timeout")
            if outcome == "error":
                print(tail, file=sys.stderr)
            rows.append({
                "name": m.name, "area": m.area, "defect": m.defect, "file": m.file,
                "selection": list(m.tests), "outcome": outcome, "killed": killed,
                "killed_by": failing, "seconds": round(seconds, 1),
            })
            mark = "killed" if killed else ("SURVIVED" if outcome == "passed" else "ERROR")
            print(f"[{i}/{len(mutants)}] {m.name}: {mark} ({seconds:.0f} s) {' '.join(failing[:2])}", flush=True)
    finally:
        if args.keep:
            print(f"scratch copy kept in {scratch}")
        else:
            shutil.rmtree(scratch, ignore_errors=True)

    killed = sum(r["killed"] for r in rows)
    print(f"{killed} of {len(rows)} mutants killed")
    if not args.only:
        write_results(rows, full=args.full)
    return 0 if killed == len(rows) else 1


def write_results(rows: list[dict], full: bool) -> None:
    """Write ``mutation.json`` and ``mutation.md`` to ``benchmarks/results/``."""
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%MZ")
    killed = sum(r["killed"] for r in rows)
    doc = {"measured_utc": stamp, "mode": "full suite" if full else "selection", "killed": killed, "total": len(rows), "mutants": rows}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "mutation.json").write_text(json.dumps(doc, indent=2) + "\n")
    lines = [
        "# Mutation audit",
        "",
        f"`python benchmarks/mutation_audit.py{' --full' if full else ''}`, {stamp}: **{killed} of {len(rows)} killed**"
        f" ({100.0 * killed / max(len(rows), 1):.0f} %). Each defect is put into a copy of the tree and the tests"
        f" {'(the whole suite)' if full else '(its selection, a subset of the README test command)'} run on it.",
        "",
        "| area | defect | file | killed by | s |",
        "|---|---|---|---|---:|",
    ]
    for r in rows:
        by = ", ".join(f"`{t}`" for t in r["killed_by"][:2]) or ("timeout" if r["outcome"] == "timeout" else "**survived**")
        lines.append(f"| {r['area']} | {r['defect']} (`{r['name']}`) | `{r['file']}` | {by} | {r['seconds']:.0f} |")
    (RESULTS / "mutation.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
