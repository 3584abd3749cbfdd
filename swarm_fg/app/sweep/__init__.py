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

Modules: :mod:`.spec` (parsing, :class:`RunSpec`, :class:`SweepGrid`, grid files), :mod:`.task`
(one run's task), :mod:`.store` (the resumable :class:`ResultStore`), :mod:`.runners`
(serial and Dask), :mod:`.tables` (aggregation, CSV/Markdown), :mod:`.plots` (figures) and
:mod:`.job` (a whole sweep invocation: run, then tables, plots and ``sweep.json``).
"""

from __future__ import annotations

from .job import SweepReport, plan, run_sweep
from .plots import write_plots
from .runners import SweepOutcome, run_dask, run_serial
from .spec import (
    KEY_VERSION,
    RunSpec,
    SweepGrid,
    grid_from_toml,
    parse_int_list,
    parse_names,
    parse_param,
    parse_seeds,
    parse_value,
    resolve_param,
)
from .store import ResultStore
from .tables import METRICS, aggregate, comparable, write_tables
from .task import run_task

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
    "run_sweep",
    "plan",
    "SweepReport",
]
