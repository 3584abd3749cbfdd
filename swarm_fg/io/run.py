"""Open a run for the estimators: a swarm_fg log (.mcap) or, directly, an MRCLAM run folder.

Reading an MRCLAM folder in memory skips writing and re-reading an .mcap (``swarm-fg import
mrclam``), a sizeable share of a batch re-optimisation's time (figures: ``benchmarks/results/mrclam.md``).
"""

from __future__ import annotations

import os
from pathlib import Path

from ..core.progress import progress_bar
from ..core.run import RunLog
from .log import read_log
from .mrclam import import_mrclam_run, required_files

__all__ = ["read_run"]


def read_run(path: str | os.PathLike[str], show_progress: bool = False) -> RunLog:
    """A run log (.mcap file) or an MRCLAM run folder (imported whole, in memory, with the
    importer's defaults) as a :class:`RunLog`. Raises InputError / LogFormatError as
    :func:`read_log` and :func:`swarm_fg.io.mrclam.import_mrclam` do."""
    p = Path(path)
    if not p.is_dir():
        return read_log(p)

    with progress_bar(total=len(required_files()), desc="reading MRCLAM", enabled=show_progress, unit="file") as bar:
        run, _ = import_mrclam_run(p, progress=lambda _step: bar.update(1))
    return run
