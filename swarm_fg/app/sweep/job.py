"""One sweep invocation: run a grid's pending runs (serial or Dask), then collect every stored run
of the grid into ``sweep.csv``, ``sweep.md``, the plots and ``sweep.json``."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .plots import write_plots
from .runners import SweepOutcome, run_dask, run_serial
from .spec import RunSpec, SweepGrid
from .store import ResultStore
from .tables import aggregate, write_tables

__all__ = ["SweepReport", "run_sweep", "plan"]


@dataclass
class SweepReport:
    """What :func:`run_sweep` did and wrote."""

    outcome: SweepOutcome  #: the execution
    where: str  #: "serial", "nothing to run", the scheduler address or "local cluster, N workers"
    records: list[dict[str, Any]]  #: every stored record of the grid
    errors: list[dict[str, Any]]  #: the stored records with errors
    tables: dict[str, Path]  #: "csv", "md"
    plots: list[Path] = field(default_factory=list)


def plan(specs: Sequence[RunSpec], store: ResultStore, retry_failed: bool = True) -> list[tuple[RunSpec, bool]]:
    """(spec, still to do) for every run of the grid, in grid order (a dry run)."""
    todo = {s.key for s in store.pending(specs, retry_failed=retry_failed)}
    return [(s, s.key in todo) for s in specs]


def run_sweep(
    grid: SweepGrid,
    specs: Sequence[RunSpec],
    out_dir: str | os.PathLike[str],
    *,
    serial: bool = False,
    workers: int = 2,
    scheduler: str | None = None,
    dashboard_address: str | None = None,
    retry_failed: bool = True,
    plots: bool = True,
    show_progress: bool = True,
) -> SweepReport:
    """Run the pending ``specs`` of ``grid`` and write the tables, plots and ``sweep.json`` into ``out_dir``."""
    from ...core.atomic import write_file

    store = ResultStore(out_dir)
    if serial:
        outcome = run_serial(specs, store, retry_failed=retry_failed, show_progress=show_progress)
    else:
        outcome = run_dask(
            specs,
            store,
            workers=workers,
            scheduler=scheduler,
            retry_failed=retry_failed,
            show_progress=show_progress,
            dashboard_address=dashboard_address,
        )
    records = store.records(specs)
    rows = aggregate(records)
    if outcome.executor == "serial":
        where = "serial"
    elif not outcome.ran:
        where = "nothing to run"
    else:
        where = scheduler or f"local cluster, {outcome.workers} workers"
    header = (
        f"{len(specs)} runs ({len(grid.scenarios)} scenarios x {len(grid.robots)} robot counts x "
        f"{len(grid.points())} parameter points x {len(grid.seeds)} seeds), {grid.duration_s:g} s each; "
        f"methods {', '.join(grid.methods)}."
    )
    paths = write_tables(rows, out_dir, header=header)
    figures = write_plots(rows, out_dir) if plots else []
    errors = [r for r in records if r.get("status") != "ok"]
    write_file(
        Path(out_dir) / "sweep.json",
        json.dumps(
            {
                "grid": {
                    "scenarios": grid.scenarios,
                    "robots": grid.robots,
                    "seeds": grid.seeds,
                    "duration_s": grid.duration_s,
                    "methods": grid.methods,
                    "params": {k: list(v) for k, v in grid.params},
                    "landmarks": grid.landmarks,
                    "dt_s": grid.dt_s,
                },
                "last_invocation": {
                    "executor": outcome.executor,
                    "where": where,
                    "ran": outcome.ran,
                    "skipped": outcome.skipped,
                    "failed": outcome.failed,
                    "wall_time_s": outcome.wall_time_s,
                },
                "runs": len(records),
                "errors": {r["key"]: r.get("error", "") for r in errors},
            },
            indent=1,
            default=str,
        ),
        "sweep-json",
    )
    return SweepReport(outcome, where, records, errors, paths, figures)
