"""Parameter sweeps: a grid of simulated runs, each scored by :mod:`swarm_fg.app.compare`, resumably.

A :class:`SweepGrid` (scenarios x robot counts x seeds x parameter values, one duration, one set
of methods) expands to :class:`RunSpec` s, one per simulated run. :func:`run_task` is the task
function (simulate with :func:`swarm_fg.sim.simulate`, then :func:`swarm_fg.app.compare.compare_run`
on all the methods at once, so they share the simulation and the UKF's initialisation); it never
raises: a failure becomes a record with ``status == "error"`` and its message.

Every finished run is one JSON file ``<out>/runs/<run-key>.json`` (:class:`ResultStore`), where
the key is a hash of the run's full settings (:attr:`RunSpec.key`): a rerun of the same grid
skips the runs already stored (failed ones are tried again unless told otherwise), and growing
a grid (more seeds, another parameter value) only runs what is new. Records are written by the
process that drives the sweep, as they arrive, so a remote cluster needs no shared folder and a
killed sweep loses only the runs in flight.

:func:`run_serial` and :func:`run_dask` (``dask.distributed``: a ``LocalCluster`` of
single-threaded worker processes, or an existing scheduler) execute the same task function.
:func:`aggregate` reduces records to one row per (scenario, robots, parameters, method) with
mean and standard deviation over seeds; :func:`write_tables` and :func:`write_plots` turn the
rows into ``sweep.csv``, ``sweep.md`` and PNG figures.

Parameters (``name=value`` pairs) go to the settings that have a field of that name:
``sim.<field>`` (:class:`~swarm_fg.sim.SimSettings`), ``estimator.<field>``
(:class:`~swarm_fg.solvers.EstimatorSettings`, used by isam2 and batch) or ``ukf.<field>``
(:class:`~swarm_fg.baseline.ukf.UKFSettings`). A bare name goes to every one of the estimator
and UKF settings that has it (``sigma_range_m`` sets the sensor model of both), or else to the
simulator.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import logging
import math
import os
import socket
import time
import traceback
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ..core.errors import ConfigError, InputError, SwarmFGError
from ..core.tomlfile import read_toml
from ..core.validate import (MAX_LIST_ITEMS, MAX_SWEEP_RUNS, check_keyframes, check_sim_work, check_time_bins,
                       check_ukf_outputs, check_work, positive, seed)

__all__ = [
    "KEY_VERSION",
    "METRICS",
    "RunSpec",
    "SweepGrid",
    "SweepOutcome",
    "ResultStore",
    "parse_seeds",
    "parse_int_list",
    "parse_names",
    "parse_param",
    "parse_value",
    "grid_from_toml",
    "resolve_param",
    "run_task",
    "run_serial",
    "run_dask",
    "comparable",
    "aggregate",
    "write_tables",
    "write_plots",
]

log = logging.getLogger(__name__)

#: Bumped when the meaning of a run's settings changes, so old stored runs are not reused.
KEY_VERSION = 1

#: Per-method numbers of a comparison summary that are averaged over seeds (m, rad, -, s).
METRICS: tuple[str, ...] = (
    "mean_position_error_m",
    "rmse_position_error_m",
    "p95_position_error_m",
    "max_position_error_m",
    "mean_heading_error_rad",
    "mean_pairwise_distance_error_m",
    "nees_mean",
    "runtime_s",
)

#: Fields that are axes of the grid, not parameters.
_AXES = ("scenario", "robots", "duration_s", "seed", "behaviour")
_TARGETS = ("sim", "estimator", "ukf")


# ---------------------------------------------------------------------------------- parsing


def parse_value(text: str) -> Any:
    """A parameter value from text: int, float, true/false, none (-> None), else the string."""
    t = text.strip()
    low = t.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for cast in (int, float):
        try:
            return cast(t)
        except ValueError:
            pass
    return t


def parse_int_list(text: str, what: str = "value") -> tuple[int, ...]:
    """``"1-3,7"`` -> (1, 2, 3, 7): comma-separated integers and inclusive ranges, in order, unique."""
    out: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part[1:]:
                i = part.index("-", 1)
                lo, hi = int(part[:i]), int(part[i + 1:])
                if hi < lo:
                    raise InputError(f"{what} range {part!r} runs backwards")
                check_work(f"the {what} list {text!r} (items)", len(out) + hi - lo + 1, MAX_LIST_ITEMS)
                out.extend(range(lo, hi + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise InputError(f"bad {what} {part!r}: expected integers or ranges like 1-10") from None
    if not out:
        raise InputError(f"no {what}s given")
    return tuple(dict.fromkeys(out))


def parse_seeds(text: str | int | Sequence[int]) -> tuple[int, ...]:
    """Seeds from ``"1-10"``, ``"1,4,9"``, an int or a list of ints."""
    if isinstance(text, bool):
        raise InputError(f"bad seeds {text!r}")
    if isinstance(text, int):
        return (text,)
    if isinstance(text, str):
        return parse_int_list(text, "seed")
    return tuple(dict.fromkeys(int(s) for s in text))


def parse_names(text: str | Sequence[str], what: str, allowed: Sequence[str]) -> tuple[str, ...]:
    """``"flock,line"`` (or a list) -> ("flock", "line"); InputError for a name not in ``allowed``."""
    items = text.split(",") if isinstance(text, str) else list(text)
    names = tuple(dict.fromkeys(str(n).strip() for n in items if str(n).strip()))
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise InputError(f"unknown {what}(s) {', '.join(bad) or '(none)'}; choose from {', '.join(allowed)}")
    return names


def parse_param(text: str) -> tuple[str, tuple[Any, ...]]:
    """``"sigma_range_m=0.1,0.15"`` -> ("sigma_range_m", (0.1, 0.15)); InputError if malformed."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not name or not values.strip():
        raise InputError(f"bad --param {text!r}: expected NAME=VALUE[,VALUE...]")
    return name, tuple(parse_value(v) for v in values.split(",") if v.strip())


def _settings_fields() -> dict[str, set[str]]:
    """Field names of each settings class a parameter may go to."""
    from ..baseline.ukf import UKFSettings
    from ..sim import SimSettings
    from ..solvers import EstimatorSettings

    return {
        "sim": {f.name for f in dataclasses.fields(SimSettings)} - set(_AXES),
        "estimator": set(EstimatorSettings.flat_names()),
        "ukf": {f.name for f in dataclasses.fields(UKFSettings)},
    }


def resolve_param(name: str) -> tuple[tuple[str, ...], str]:
    """Which settings a parameter name sets: (("estimator", "ukf"), "sigma_range_m") etc.

    ``target.field`` names one target; a bare field goes to every estimator/UKF setting that
    has it, else to the simulator. InputError for a name no settings class has.
    """
    fields = _settings_fields()
    target, dot, fname = name.rpartition(".")
    if dot:
        if target not in _TARGETS:
            raise InputError(f"unknown parameter target {target!r} in {name!r}; use one of {', '.join(_TARGETS)}")
        if fname not in fields[target]:
            raise InputError(f"{target} settings have no field {fname!r}")
        return (target,), fname
    hits = tuple(t for t in ("estimator", "ukf") if name in fields[t])
    if not hits and name in fields["sim"]:
        hits = ("sim",)
    if not hits:
        if name in _AXES:
            raise InputError(f"{name!r} is an axis of the grid (use --scenarios/--robots/--seeds/--duration), not a --param")
        raise InputError(f"unknown parameter {name!r}: no simulator, estimator or UKF setting has that name")
    return hits, name


def _key_value(v: Any) -> Any:
    """A value as it enters the run key (numbers as floats: 3 and 3.0 are the same setting)."""
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, (int, float, np.integer, np.floating)):
        return float(v)
    if isinstance(v, (list, tuple)):
        return [_key_value(x) for x in v]
    return str(v)


# ---------------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class RunSpec:
    """One simulated run of a sweep and the methods compared on it."""

    scenario: str  #: simulator scenario name
    robots: int  #: number of robots
    seed: int  #: simulator seed
    duration_s: float  #: simulated time, s
    methods: tuple[str, ...]  #: compare methods run on it (ukf, isam2, batch, direct)
    params: tuple[tuple[str, Any], ...] = ()  #: (name, value) pairs, sorted by name
    landmarks: bool = False  #: compare in landmark mode (anchors used, absolute error)
    dt_s: float = 1.0  #: evaluation interval of the metrics, s

    def to_dict(self) -> dict[str, Any]:
        """JSON-able settings (``params`` as a name -> value mapping)."""
        return {"scenario": self.scenario, "robots": self.robots, "seed": self.seed, "duration_s": self.duration_s,
                "methods": list(self.methods), "params": dict(self.params), "landmarks": self.landmarks,
                "dt_s": self.dt_s}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RunSpec":
        """Inverse of :meth:`to_dict`."""
        return cls(str(d["scenario"]), int(d["robots"]), int(d["seed"]), float(d["duration_s"]),
                   tuple(d["methods"]), tuple(sorted(dict(d.get("params", {})).items())),
                   bool(d.get("landmarks", False)), float(d.get("dt_s", 1.0)))

    @property
    def key(self) -> str:
        """Stable file-name-safe key: readable prefix + 16 hex digits of a SHA-256 of every setting."""
        canon = {"v": KEY_VERSION, "scenario": self.scenario, "robots": int(self.robots), "seed": int(self.seed),
                 "duration_s": float(self.duration_s), "methods": list(self.methods),
                 "params": {k: _key_value(v) for k, v in self.params}, "landmarks": bool(self.landmarks),
                 "dt_s": float(self.dt_s)}
        digest = hashlib.sha256(json.dumps(canon, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
        return f"{self.scenario}-r{self.robots}-s{self.seed}-{digest[:16]}"

    @property
    def cell(self) -> tuple[Any, ...]:
        """Everything but the seed: runs with the same cell are averaged together."""
        return (self.scenario, self.robots, self.duration_s, self.methods, self.params, self.landmarks, self.dt_s)

    def settings(self) -> tuple[Any, Any, Any]:
        """(SimSettings, EstimatorSettings, UKFSettings) of this run; InputError/ConfigError on bad values."""
        from ..baseline.ukf import UKFSettings
        from ..sim import SimSettings
        from ..solvers import EstimatorSettings

        kw: dict[str, dict[str, Any]] = {t: {} for t in _TARGETS}
        for name, value in self.params:
            targets, fname = resolve_param(name)
            for t in targets:
                kw[t][fname] = value
        try:
            sim = SimSettings(scenario=self.scenario, robots=self.robots, duration_s=self.duration_s, seed=self.seed,
                              **kw["sim"])
            est = EstimatorSettings(**kw["estimator"])
            ukf = UKFSettings(**kw["ukf"])
        except TypeError as exc:
            raise InputError(f"bad parameter value in {dict(self.params)}: {exc}") from None
        sim.validate()
        check_keyframes(self.robots, self.duration_s, est.odometry.keyframe_interval_s)
        check_ukf_outputs(self.robots, self.duration_s, ukf.output_interval_s)
        return sim, est, ukf


@dataclass(frozen=True)
class SweepGrid:
    """A full-factorial grid of runs: scenarios x robots x parameter values x seeds."""

    scenarios: tuple[str, ...]  #: simulator scenarios
    robots: tuple[int, ...]  #: robot counts
    seeds: tuple[int, ...]  #: simulator seeds (the repetitions averaged per cell)
    duration_s: float = 60.0  #: simulated time of every run, s
    methods: tuple[str, ...] = ("ukf", "isam2", "batch")  #: compare methods run on each run
    params: tuple[tuple[str, tuple[Any, ...]], ...] = ()  #: (name, values) per swept parameter
    landmarks: bool = False  #: landmark mode of compare
    dt_s: float = 1.0  #: evaluation interval, s

    def points(self) -> list[tuple[tuple[str, Any], ...]]:
        """Every combination of parameter values, as sorted (name, value) tuples."""
        if not self.params:
            return [()]
        names = [n for n, _ in self.params]
        return [tuple(sorted(zip(names, combo))) for combo in product(*(v for _, v in self.params))]

    def check_size(self) -> None:
        """Refuse, before anything is expanded, a grid of more than MAX_SWEEP_RUNS runs, seeds
        outside 0..MAX_SEED, and runs or evaluations beyond the simulation and time-bin limits."""
        n_points = math.prod(len(v) for _, v in self.params)
        n_runs = len(self.scenarios) * len(self.robots) * n_points * len(self.seeds)
        check_work("the sweep grid (runs)", n_runs, MAX_SWEEP_RUNS, "sweep fewer seeds, robot counts or values")
        for s in self.seeds:
            seed(s)
        for n in self.robots:
            check_sim_work(n, self.duration_s)
        positive(self.dt_s, "dt (s)")
        check_time_bins(self.duration_s, self.dt_s)

    def expand(self, validate: bool = True) -> list[RunSpec]:
        """All runs, in grid order (scenario, robots, parameters, seed); settings checked once per cell."""
        from .compare import METHODS

        if not (self.scenarios and self.robots and self.seeds and self.methods):
            raise InputError("the grid is empty: give at least one scenario, robot count, seed and method")
        parse_names(self.methods, "method", METHODS)
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise InputError(f"duration must be > 0 s, got {self.duration_s}")
        for name, values in self.params:
            resolve_param(name)
            if not values:
                raise InputError(f"parameter {name!r} has no values")
        self.check_size()
        specs = []
        for scenario, n, point in product(self.scenarios, self.robots, self.points()):
            for i, seed in enumerate(self.seeds):
                spec = RunSpec(scenario, int(n), int(seed), float(self.duration_s), tuple(self.methods), point,
                               bool(self.landmarks), float(self.dt_s))
                if validate and i == 0:
                    try:
                        spec.settings()
                    except ConfigError as exc:
                        raise InputError(f"{scenario} x{n} {dict(point)}: {exc}") from None
                specs.append(spec)
        return specs


def grid_from_toml(path: str | os.PathLike[str], **overrides: Any) -> SweepGrid:
    """Read a grid file; ``overrides`` (non-None) replace its values.

    Keys: ``scenarios`` (list or "a,b"), ``robots`` (list or "5,10"), ``seeds`` (list or "1-10"),
    ``duration_s``, ``methods``, ``landmarks``, ``dt_s`` and a ``[params]`` table of
    ``name = [values]`` (or one value); dotted names must be quoted (``"sim.outlier_rate" = [0.1]``).
    """
    from .compare import METHODS
    from ..sim import SCENARIOS

    p = Path(path)
    d = read_toml(p, "grid file")
    known = {"scenarios", "robots", "seeds", "duration_s", "methods", "landmarks", "dt_s", "params"}
    unknown = set(d) - known
    if unknown:
        raise ConfigError(f"grid file {p}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
    params = d.get("params", {})
    if not isinstance(params, dict):
        raise ConfigError(f"grid file {p}: [params] must be a table of name = [values]")
    kw: dict[str, Any] = {
        "scenarios": parse_names(d.get("scenarios", "flock"), "scenario", SCENARIOS),
        "robots": parse_int_list(",".join(map(str, d["robots"])) if isinstance(d.get("robots"), list) else str(d.get("robots", 5)), "robot count"),
        "seeds": parse_seeds(d.get("seeds", 1)),
        "duration_s": positive(d.get("duration_s", 60.0), f"grid file {p}: duration_s", error=ConfigError),
        "methods": parse_names(d.get("methods", "ukf,isam2,batch"), "method", METHODS),
        "landmarks": bool(d.get("landmarks", False)),
        "dt_s": positive(d.get("dt_s", 1.0), f"grid file {p}: dt_s", error=ConfigError),
        "params": tuple((str(k), tuple(v) if isinstance(v, list) else (v,)) for k, v in params.items()),
    }
    kw.update({k: v for k, v in overrides.items() if v is not None})
    return SweepGrid(**kw)


# ---------------------------------------------------------------------------------- task


def _run_log(result: Any) -> Any:
    """A RunLog (what compare consumes) of a SimResult's events."""
    from ..core.events import Command, GroundTruth, Odometry, Scan
    from ..io.log import RunLog

    odo, scans, truth, cmds = [], [], [], []
    for e in result.events:
        if isinstance(e, Odometry):
            odo.append(e)
        elif isinstance(e, Scan):
            scans.append(e)
        elif isinstance(e, GroundTruth):
            truth.append(e)
        elif isinstance(e, Command):
            cmds.append(e)
    return RunLog(config=result.config, odometry=odo, scans=scans, ground_truth=truth, commands=cmds)


def _error_record(spec: RunSpec, message: str, tb: str = "", wall_time_s: float | None = None) -> dict[str, Any]:
    return {"key": spec.key, "spec": spec.to_dict(), "status": "error", "error": message, "traceback": tb,
            "summary": None, "wall_time_s": wall_time_s, "host": socket.gethostname(), "pid": os.getpid(),
            "finished_unix_s": time.time(), "key_version": KEY_VERSION}


def _warm_imports(methods: Sequence[str]) -> None:
    """Import what the methods need before they are timed (a fresh worker pays ~seconds once)."""
    import importlib

    mods = {"ukf": ("filterpy.kalman", "swarm_fg.init", "swarm_fg.baseline.ukf"),
            "isam2": ("swarm_fg.solvers",), "batch": ("swarm_fg.solvers",), "direct": ("swarm_fg.init",)}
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
    from .. import __version__
    from .compare import compare_run
    from ..sim import simulate

    t0 = time.perf_counter()
    try:
        _warm_imports(spec.methods)
        sim_settings, est, ukf = spec.settings()
        result = simulate(sim_settings)
        t1 = time.perf_counter()
        comparison = compare_run(_run_log(result), spec.methods, landmarks=spec.landmarks, dt_s=spec.dt_s,
                                 estimator_settings=est, ukf_settings=ukf)
        summary = comparison.summary()
        t2 = time.perf_counter()
    except Exception as exc:  # noqa: BLE001 - a failing run is recorded, never stops the sweep
        log.warning("run %s failed: %s", spec.key, exc)
        kind = "" if isinstance(exc, SwarmFGError) else f"{type(exc).__name__}: "
        return _error_record(spec, f"{kind}{exc}", traceback.format_exc(limit=8), time.perf_counter() - t0)
    return {"key": spec.key, "spec": spec.to_dict(), "status": "ok", "error": "", "summary": summary,
            "sim_time_s": t1 - t0, "compare_time_s": t2 - t1, "wall_time_s": t2 - t0, "events": len(result.events),
            "host": socket.gethostname(), "pid": os.getpid(), "finished_unix_s": time.time(),
            "key_version": KEY_VERSION, "swarm_fg_version": __version__}


# ---------------------------------------------------------------------------------- store


class ResultStore:
    """One JSON record per finished run in ``<out>/runs/<key>.json``, written atomically."""

    def __init__(self, out_dir: str | os.PathLike[str]) -> None:
        self.out_dir = Path(out_dir)
        self.runs_dir = self.out_dir / "runs"

    def path(self, key: str) -> Path:
        """File of the run with ``key``."""
        return self.runs_dir / f"{key}.json"

    def load(self, key: str) -> dict[str, Any] | None:
        """The stored record, or None if absent or unreadable (a half-written file counts as absent)."""
        try:
            rec = json.loads(self.path(key).read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            log.warning("ignoring unreadable run record %s: %s", self.path(key), exc)
            return None
        return rec if isinstance(rec, dict) and rec.get("key") == key else None

    def save(self, record: Mapping[str, Any]) -> Path:
        """Write ``record`` (its ``key`` names the file) atomically (:func:`swarm_fg.core.atomic.write_file`)."""
        from ..core.atomic import write_file

        return write_file(self.path(record["key"]), json.dumps(record, indent=1, allow_nan=False, default=str),
                          "run-json", make_parents=True)

    def pending(self, specs: Sequence[RunSpec], retry_failed: bool = True) -> list[RunSpec]:
        """The specs still to run: no record, or (with ``retry_failed``) a failed one."""
        out = []
        for s in specs:
            rec = self.load(s.key)
            if rec is None or (retry_failed and rec.get("status") != "ok"):
                out.append(s)
        return out

    def records(self, specs: Sequence[RunSpec]) -> list[dict[str, Any]]:
        """The stored records of ``specs``, in their order (missing ones left out)."""
        return [r for r in (self.load(s.key) for s in specs) if r is not None]


# ---------------------------------------------------------------------------------- execution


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


def run_serial(specs: Sequence[RunSpec], store: ResultStore, *, retry_failed: bool = True, show_progress: bool = True,
               task: Callable[[RunSpec], dict[str, Any]] = run_task) -> SweepOutcome:
    """Run the pending ``specs`` one after the other in this process, storing each record."""
    from ..core.progress import progress

    todo = _prepare(specs, store, retry_failed)
    t0 = time.perf_counter()
    failed = 0
    keys = []
    for spec in progress(todo, total=len(todo), desc="sweep", enabled=show_progress, unit="run"):
        rec = task(spec)
        store.save(rec)
        failed += rec.get("status") != "ok"
        keys.append(spec.key)
    return SweepOutcome(len(specs), len(specs) - len(todo), len(todo), failed, time.perf_counter() - t0, "serial", 1, keys)


def run_dask(specs: Sequence[RunSpec], store: ResultStore, *, workers: int = 2, scheduler: str | None = None,
             retry_failed: bool = True, show_progress: bool = True, dashboard_address: str | None = None,
             memory_limit: str | float | None = "auto",
             task: Callable[[RunSpec], dict[str, Any]] = run_task) -> SweepOutcome:
    """Run the pending ``specs`` on Dask, one task each, storing records here as they complete.

    Without ``scheduler`` a ``LocalCluster`` of ``workers`` single-threaded worker processes is
    started (and closed afterwards); with it (``"tcp://host:8786"``) the existing cluster is used,
    whose workers must have swarm_fg installed. A task lost with its worker (e.g. killed for
    memory) is recorded as failed.
    """
    from ..core.progress import progress

    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError('sweeps on Dask need dask.distributed: pip install "dask[distributed]" (or use --serial)') from None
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
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=dashboard_address, memory_limit=memory_limit,
                                   silence_logs=logging.ERROR,
                                   # the scheduler's HTTP server always starts; a free port avoids clashes on :8787
                                   scheduler_kwargs=None if dashboard_address else {"dashboard_address": ":0"})
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout="20s")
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
        for fut in progress(as_completed([f for f, _ in futures.values()]), total=len(todo), desc="sweep",
                            enabled=show_progress, unit="run"):
            spec = futures[fut.key][1]
            try:
                rec = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost connection...
                rec = _error_record(spec, f"the task was lost: {type(exc).__name__}: {exc}")
            store.save(rec)
            failed += rec.get("status") != "ok"
            keys.append(spec.key)
            fut.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return SweepOutcome(len(specs), len(specs) - len(todo), len(todo), failed, time.perf_counter() - t0, "dask",
                        n_workers, keys)


# ---------------------------------------------------------------------------------- results


def comparable(record: Mapping[str, Any]) -> dict[str, Any]:
    """The part of a record that must not depend on where or when it ran (no timings, hosts)."""
    out: dict[str, Any] = {"key": record["key"], "status": record["status"], "error": record.get("error", "")}
    summary = record.get("summary") or {}
    methods = {}
    for name, m in (summary.get("methods") or {}).items():
        methods[name] = {k: m.get(k) for k in ("status", *[x for x in METRICS if x != "runtime_s"], "nees_alignment_corrected",
                                                 "evaluated_samples", "per_robot_mean_position_error_m")}
    out["methods"] = methods
    out["detections"] = summary.get("detections")
    return out


def _cell_label(params: Iterable[tuple[str, Any]]) -> str:
    return " ".join(f"{k}={v}" for k, v in params) or "defaults"


def aggregate(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per (scenario, robots, duration, parameters, method): counts and mean/std over seeds.

    Row keys: ``scenario``, ``robots``, ``duration_s``, ``params`` (label), every parameter
    name, ``method``, ``runs`` (seeds), ``ok``, ``diverged``, ``failed`` (method failed or the
    whole run errored), ``seeds``, and ``<metric>_mean`` / ``<metric>_std`` for each of
    :data:`METRICS` over the runs where the metric is known (std with ddof=1, NaN for one run).
    """
    cells: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    specs: dict[tuple[Any, ...], RunSpec] = {}
    for rec in records:
        spec = RunSpec.from_dict(rec["spec"])
        cells.setdefault(spec.cell, []).append(rec)
        specs.setdefault(spec.cell, spec)
    param_names = sorted({k for s in specs.values() for k, _ in s.params})
    rows = []
    for cell, recs in cells.items():
        spec = specs[cell]
        for method in spec.methods:
            row: dict[str, Any] = {"scenario": spec.scenario, "robots": spec.robots, "duration_s": spec.duration_s,
                                   "params": _cell_label(spec.params)}
            pd = dict(spec.params)
            for name in param_names:
                row[name] = pd.get(name, "")
            row["method"] = method
            counts = {"ok": 0, "diverged": 0, "failed": 0}
            values: dict[str, list[float]] = {m: [] for m in METRICS}
            for rec in recs:
                m = ((rec.get("summary") or {}).get("methods") or {}).get(method) if rec.get("status") == "ok" else None
                if m is None:
                    counts["failed"] += 1
                    continue
                status = m.get("status")
                counts[status if status in counts else "failed"] += 1
                if status == "failed":
                    continue
                for k in METRICS:
                    v = m.get(k)
                    if isinstance(v, (int, float)) and math.isfinite(v):
                        values[k].append(float(v))
            row.update({"runs": len(recs), **counts, "seeds": " ".join(str(r["spec"]["seed"]) for r in recs)})
            for k, vals in values.items():
                a = np.asarray(vals)
                row[f"{k}_mean"] = float(a.mean()) if len(a) else float("nan")
                row[f"{k}_std"] = float(a.std(ddof=1)) if len(a) > 1 else float("nan")
            rows.append(row)
    rows.sort(key=lambda r: (r["scenario"], r["robots"], r["params"], r["method"]))
    return rows


def _fmt(v: Any, digits: int = 3) -> str:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


def write_tables(rows: Sequence[Mapping[str, Any]], out_dir: str | os.PathLike[str],
                 header: str = "") -> dict[str, Path]:
    """Write ``sweep.csv`` (every column) and ``sweep.md`` (headline columns) into ``out_dir``."""
    import io

    from ..core.atomic import write_files

    out = _made_dir(out_dir)
    csv_path, md_path = out / "sweep.csv", out / "sweep.md"
    cols = list(rows[0].keys()) if rows else ["scenario", "robots", "method"]
    fh = io.StringIO(newline="")
    w = csv.DictWriter(fh, fieldnames=cols)
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})
    md = ["# Sweep results", ""]
    if header:
        md += [header, ""]
    md += ["Mean ± std over seeds; errors are relative (aligned) position/heading errors; runtime is the "
           "method's own compute time per run.", "",
           "| scenario | robots | parameters | method | runs | ok | diverged | failed | mean pos err (m) | "
           "p95 pos err (m) | heading err (rad) | NEES | runtime (s) |",
           "|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def pm(r: Mapping[str, Any], k: str, digits: int = 3) -> str:
        m, s = r[f"{k}_mean"], r[f"{k}_std"]
        if not math.isfinite(m):
            return "-"
        return f"{m:.{digits}f}" + (f" ± {s:.{digits}f}" if math.isfinite(s) else "")

    for r in rows:
        md.append(f"| {r['scenario']} | {r['robots']} | {r['params']} | {r['method']} | {r['runs']} | {r['ok']} | "
                  f"{r['diverged']} | {r['failed']} | {pm(r, 'mean_position_error_m')} | {pm(r, 'p95_position_error_m')} | "
                  f"{pm(r, 'mean_heading_error_rad')} | {pm(r, 'nees_mean', 2)} | {pm(r, 'runtime_s', 2)} |")
    write_files([(csv_path, fh.getvalue(), "sweep-csv"), (md_path, "\n".join(md) + "\n", "sweep-md")])
    return {"csv": csv_path, "md": md_path}


def _made_dir(out_dir: str | os.PathLike[str]) -> Path:
    """``out_dir``, created if missing; InputError if it cannot be."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create folder {out}: {exc.strerror}") from None
    return out


def write_plots(rows: Sequence[Mapping[str, Any]], out_dir: str | os.PathLike[str]) -> list[Path]:
    """PNG figures (matplotlib, Agg) in ``out_dir``: per scenario, error and runtime vs robots.

    ``error_<scenario>.png`` / ``runtime_<scenario>.png``: mean position error and runtime vs
    robot count, one line per method and parameter point, error bars = std over seeds. With one
    swept numeric parameter also ``error_vs_<param>.png`` (one line per scenario/robots/method).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.atomic import save_figure

    out = _made_dir(out_dir)
    paths: list[Path] = []
    ok_rows = [r for r in rows if math.isfinite(r["mean_position_error_m_mean"]) or math.isfinite(r["runtime_s_mean"])]
    for scenario in sorted({r["scenario"] for r in ok_rows}):
        for metric, ylabel, name, logy in (("mean_position_error_m", "mean position error (m)", "error", False),
                                           ("runtime_s", "runtime per run (s)", "runtime", True)):
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            series: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
            for r in ok_rows:
                if r["scenario"] == scenario:
                    series.setdefault((r["method"], r["params"]), []).append(r)
            counts = sorted({r["robots"] for rs in series.values() for r in rs})
            step = min((b - a for a, b in zip(counts, counts[1:])), default=1.0)
            for i, ((method, label), rs) in enumerate(sorted(series.items())):
                rs = sorted(rs, key=lambda r: r["robots"])
                dodge = (i - (len(series) - 1) / 2) * 0.3 * step / max(len(series), 1)  # keep error bars apart
                x = [r["robots"] + dodge for r in rs]
                y = [r[f"{metric}_mean"] for r in rs]
                e = [0.0 if not math.isfinite(r[f"{metric}_std"]) else r[f"{metric}_std"] for r in rs]
                ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=method if label == "defaults" else f"{method} {label}")
            ax.set_xticks(counts)
            ax.set_xlabel("robots")
            ax.set_ylabel(ylabel)
            if logy:
                ax.set_yscale("log")
            ax.set_title(f"{scenario}: {ylabel} (mean ± std over seeds)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
            fig.tight_layout()
            p = out / f"{name}_{scenario}.png"
            try:
                save_figure(fig, p, dpi=100)
            finally:
                plt.close(fig)
            paths.append(p)
    varying = [k for k in {k for r in ok_rows for k in r} if k not in ("scenario", "robots", "duration_s", "params",
               "method", "runs", "ok", "diverged", "failed", "seeds") and not k.endswith(("_mean", "_std"))]
    if len(varying) == 1:
        pname = varying[0]
        pts = [r for r in ok_rows if isinstance(r[pname], (int, float)) and not isinstance(r[pname], bool)]
        if len({r[pname] for r in pts}) > 1:
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
            for r in pts:
                groups.setdefault((r["scenario"], r["robots"], r["method"]), []).append(r)
            for (sc, n, method), rs in sorted(groups.items()):
                rs = sorted(rs, key=lambda r: r[pname])
                ax.errorbar([r[pname] for r in rs], [r["mean_position_error_m_mean"] for r in rs],
                            yerr=[0.0 if not math.isfinite(r["mean_position_error_m_std"]) else r["mean_position_error_m_std"] for r in rs],
                            marker="o", capsize=3, label=f"{sc} x{n} {method}")
            ax.set_xlabel(pname)
            ax.set_ylabel("mean position error (m)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
            fig.tight_layout()
            p = out / f"error_vs_{pname.replace('.', '_')}.png"
            try:
                save_figure(fig, p, dpi=100)
            finally:
                plt.close(fig)
            paths.append(p)
    return paths
