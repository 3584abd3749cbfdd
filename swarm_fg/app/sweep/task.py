"""The task of one sweep run: simulate, compare its methods, return a JSON-able record (never raises)."""

from __future__ import annotations

import logging
import os
import socket
import time
import traceback
from collections.abc import Sequence
from typing import Any

from ...core.errors import SwarmFGError
from ...core.run import RunLog
from .spec import KEY_VERSION, RunSpec

__all__ = ["run_task", "error_record"]

log = logging.getLogger(__name__)


def error_record(spec: RunSpec, message: str, tb: str = "", wall_time_s: float | None = None) -> dict[str, Any]:
    """The record of a run that failed with ``message`` (and traceback ``tb``)."""
    return {
        "key": spec.key,
        "spec": spec.to_dict(),
        "status": "error",
        "error": message,
        "traceback": tb,
        "summary": None,
        "wall_time_s": wall_time_s,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "finished_unix_s": time.time(),
        "key_version": KEY_VERSION,
    }


def _warm_imports(methods: Sequence[str]) -> None:
    """Import what the methods need before they are timed (a fresh worker pays ~seconds once)."""
    import importlib

    mods = {
        "ukf": ("filterpy.kalman", "swarm_fg.init", "swarm_fg.baseline.ukf"),
        "isam2": ("swarm_fg.solvers",),
        "batch": ("swarm_fg.solvers",),
        "direct": ("swarm_fg.init",),
    }
    for m in methods:
        for name in mods.get(m, ()):
            importlib.import_module(name)


def run_task(spec: RunSpec) -> dict[str, Any]:
    """Simulate one run, compare its methods, and return its record (JSON-able; never raises).

    Record: ``key``, ``spec`` (:meth:`RunSpec.to_dict`), ``status`` ("ok" or "error"),
    ``error`` (message, "" when ok), ``summary`` (:meth:`swarm_fg.app.compare.Comparison.summary`),
    ``sim_time_s`` / ``compare_time_s`` / ``wall_time_s`` (s), ``events``, ``host``, ``pid``.
    The methods' modules are imported before anything is timed, so a method's ``runtime_s``
    does not depend on whether it is the first run in its process.
    """
    from ... import __version__
    from ...sim import simulate
    from ..compare import compare_run

    t0 = time.perf_counter()
    try:
        _warm_imports(spec.methods)
        sim_settings, est, ukf = spec.settings()
        result = simulate(sim_settings)
        t1 = time.perf_counter()
        comparison = compare_run(
            RunLog.from_events(result.config, result.events),
            spec.methods,
            landmarks=spec.landmarks,
            dt_s=spec.dt_s,
            estimator_settings=est,
            ukf_settings=ukf,
        )
        summary = comparison.summary()
        t2 = time.perf_counter()
    except Exception as exc:  # noqa: BLE001 - a failing run is recorded, never stops the sweep
        log.warning("run %s failed: %s", spec.key, exc)
        kind = "" if isinstance(exc, SwarmFGError) else f"{type(exc).__name__}: "
        return error_record(spec, f"{kind}{exc}", traceback.format_exc(limit=8), time.perf_counter() - t0)
    return {
        "key": spec.key,
        "spec": spec.to_dict(),
        "status": "ok",
        "error": "",
        "summary": summary,
        "sim_time_s": t1 - t0,
        "compare_time_s": t2 - t1,
        "wall_time_s": t2 - t0,
        "events": len(result.events),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "finished_unix_s": time.time(),
        "key_version": KEY_VERSION,
        "swarm_fg_version": __version__,
    }
