"""Executing a sweep's pending runs: :func:`run_serial` (this process) and :func:`run_dask`
(``dask.distributed``: a ``LocalCluster`` of single-threaded worker processes, or an existing
scheduler). Both run the same task function and store each record as it arrives."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ...core.errors import InputError
from .spec import RunSpec
from .store import ResultStore
from .task import error_record, run_task

__all__ = ["SweepOutcome", "run_serial", "run_dask", "CONNECT_TIMEOUT_S"]

log = logging.getLogger(__name__)

#: how long to wait for an existing scheduler to answer, s (a server that accepts the connection
#: but does not speak Dask's protocol would otherwise hold the sweep forever)
CONNECT_TIMEOUT_S = 20.0


@dataclass
class SweepOutcome:
    """What one sweep invocation did."""

    total: int  #: runs in the grid
    skipped: int  #: runs already stored (not redone)
    ran: int  #: runs executed now
    failed: int  #: runs executed now that ended with an error
    wall_time_s: float  #: wall time of the execution (cluster start-up included for Dask), s
    executor: str  #: "serial" or "dask"
    workers: int = 1  #: worker processes used
    ran_keys: list[str] = field(default_factory=list)  #: keys executed now, in completion order


def _prepare(specs: Sequence[RunSpec], store: ResultStore, retry_failed: bool) -> list[RunSpec]:
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        raise InputError("the grid lists the same run twice (duplicate scenario/robots/seed/parameter values)")
    return store.pending(specs, retry_failed)


def run_serial(
    specs: Sequence[RunSpec],
    store: ResultStore,
    *,
    retry_failed: bool = True,
    show_progress: bool = True,
    task: Callable[[RunSpec], dict[str, Any]] = run_task,
) -> SweepOutcome:
    """Run the pending ``specs`` one after the other in this process, storing each record."""
    from ...core.progress import progress

    todo = _prepare(specs, store, retry_failed)
    t0 = time.perf_counter()
    failed = 0
    keys = []
    for spec in progress(todo, total=len(todo), desc="sweep", enabled=show_progress, unit="run"):
        rec = task(spec)
        store.save(rec)
        failed += rec.get("status") != "ok"
        keys.append(spec.key)
    return SweepOutcome(
        len(specs), len(specs) - len(todo), len(todo), failed, time.perf_counter() - t0, "serial", 1, keys
    )


def run_dask(
    specs: Sequence[RunSpec],
    store: ResultStore,
    *,
    workers: int = 2,
    scheduler: str | None = None,
    retry_failed: bool = True,
    show_progress: bool = True,
    dashboard_address: str | None = None,
    memory_limit: str | float | None = "auto",
    task: Callable[[RunSpec], dict[str, Any]] = run_task,
) -> SweepOutcome:
    """Run the pending ``specs`` on Dask, one task each, storing records here as they complete.

    Without ``scheduler`` a ``LocalCluster`` of ``workers`` single-threaded worker processes is
    started (and closed afterwards); with it (``"tcp://host:8786"``) the existing cluster is used,
    whose workers must have swarm_fg installed. A task lost with its worker (e.g. killed for
    memory) is recorded as failed.
    """
    # without the sweep extra this raises ModuleNotFoundError, which the CLI reports in one line
    # naming the extra (pip install 'swarm-fg[sweep]'; or use --serial)
    from distributed import Client, LocalCluster, as_completed

    from ...core.progress import progress

    if scheduler is None and workers < 1:
        raise InputError(f"workers must be >= 1, got {workers}")
    todo = _prepare(specs, store, retry_failed)
    t0 = time.perf_counter()
    if not todo:
        log.info("all %d runs are stored already: nothing to run", len(specs))
        return SweepOutcome(len(specs), len(specs), 0, 0, 0.0, "dask", 0)
    cluster = None
    try:
        if scheduler is None:
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=dashboard_address,
                memory_limit=memory_limit,
                silence_logs=logging.ERROR,
                # the scheduler's HTTP server always starts; a free port avoids clashes on :8787
                scheduler_kwargs=None if dashboard_address else {"dashboard_address": ":0"},
            )
            client = Client(cluster)
        else:
            client = _connect(Client, scheduler, CONNECT_TIMEOUT_S)
    except OSError as exc:
        if cluster is not None:
            cluster.close()
        raise InputError(f"cannot reach the Dask scheduler {scheduler or '(local cluster)'}: {exc}") from None
    failed = 0
    keys: list[str] = []
    try:
        n_workers = len(client.scheduler_info().get("workers", {}))
        futures = {}
        for spec in todo:
            fut = client.submit(task, spec, key=f"swarm-fg-sweep-{spec.key}", pure=False)
            futures[fut.key] = (fut, spec)
        for fut in progress(
            as_completed([f for f, _ in futures.values()]),
            total=len(todo),
            desc="sweep",
            enabled=show_progress,
            unit="run",
        ):
            spec = futures[fut.key][1]
            try:
                rec = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost connection...
                rec = error_record(spec, f"the task was lost: {type(exc).__name__}: {exc}")
            store.save(rec)
            failed += rec.get("status") != "ok"
            keys.append(spec.key)
            fut.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return SweepOutcome(
        len(specs), len(specs) - len(todo), len(todo), failed, time.perf_counter() - t0, "dask", n_workers, keys
    )


def _connect(client_type: Any, scheduler: str, timeout_s: float) -> Any:
    """A Dask client of the scheduler at ``scheduler``, or InputError when nothing answering Dask's
    protocol is there within ``timeout_s``. The connection is made in a daemon thread: a peer that
    accepts and then stays silent (or answers garbage) cannot hold this process."""
    box: dict[str, Any] = {}

    def connect() -> None:
        try:
            box["client"] = client_type(scheduler, timeout=f"{timeout_s:g}s")
        except BaseException as exc:  # noqa: BLE001 - handed to the caller below
            box["error"] = exc

    thread = threading.Thread(target=connect, name="dask-connect", daemon=True)
    thread.start()
    thread.join(timeout_s + 2.0)
    if thread.is_alive():
        raise InputError(f"no Dask scheduler answered at {scheduler} within {timeout_s:g} s (is it a Dask scheduler?)")
    error = box.get("error")
    if isinstance(error, (OSError, TimeoutError, MemoryError, ValueError, TypeError, EOFError)):
        raise InputError(f"cannot reach the Dask scheduler {scheduler}: {type(error).__name__}: {error}") from None
    if error is not None:
        raise error
    return box["client"]
