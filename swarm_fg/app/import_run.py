"""The import job: a public dataset run (MRCLAM) read and written as a swarm_fg log (``swarm-fg import``)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

__all__ = ["ImportedLog", "import_mrclam_to_log"]


@dataclass
class ImportedLog:
    """What :func:`import_mrclam_to_log` read and wrote."""

    run: Any  #: the imported :class:`~swarm_fg.io.log.RunLog`
    stats: Any  #: the importer's :class:`~swarm_fg.io.mrclam.ImportStats`
    events: int  #: events written
    messages: int  #: log messages written
    read_s: float  #: wall time of the import, s
    total_s: float  #: wall time of import and write, s


def import_mrclam_to_log(
    folder: str, out: str, start_s: float | None = None, duration_s: float | None = None, show_progress: bool = True
) -> ImportedLog:
    """Import the MRCLAM run ``folder`` (window ``start_s`` + ``duration_s``) and write it to the log ``out``."""
    from ..core.progress import progress_bar
    from ..io.log import write_run
    from ..io.mrclam import import_mrclam_run, required_files

    t0 = time.perf_counter()
    with progress_bar(total=len(required_files()), desc="reading MRCLAM", enabled=show_progress, unit="file") as bar:
        run, stats = import_mrclam_run(folder, start_s, duration_s, progress=lambda _s: bar.update(1))
    t_read = time.perf_counter() - t0
    n_events = len(run.odometry) + len(run.scans) + len(run.ground_truth)
    with progress_bar(total=n_events, desc="writing log", enabled=show_progress, unit="ev") as bar:
        n_messages = write_run(out, run, progress=bar.update)
    return ImportedLog(run, stats, n_events, n_messages, t_read, time.perf_counter() - t0)
