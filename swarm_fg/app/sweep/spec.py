"""Sweep grids and runs: parameter parsing and routing, :class:`RunSpec` (one run, its key) and
:class:`SweepGrid` (the full-factorial grid and its grid file).

Parameters (``name=value`` pairs) go to the settings that have a field of that name:
``sim.<field>`` (:class:`~swarm_fg.sim.SimSettings`), ``estimator.<field>``
(:class:`~swarm_fg.solvers.EstimatorSettings`, used by isam2 and batch) or ``ukf.<field>``
(:class:`~swarm_fg.baseline.ukf.UKFSettings`). A bare name goes to every one of the estimator
and UKF settings that has it (``sigma_range_m`` sets the sensor model of both), or else to the
simulator.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from ...core.errors import ConfigError, InputError
from ...core.tomlfile import read_toml
from ...core.validate import (
    MAX_LIST_ITEMS,
    MAX_SWEEP_RUNS,
    check_keyframes,
    check_sim_work,
    check_time_bins,
    check_ukf_outputs,
    check_work,
    positive,
    seed,
)

__all__ = [
    "KEY_VERSION",
    "RunSpec",
    "SweepGrid",
    "parse_seeds",
    "parse_int_list",
    "parse_names",
    "parse_param",
    "parse_value",
    "grid_from_toml",
    "resolve_param",
]

#: Bumped when the meaning of a run's settings changes, so old stored runs are not reused.
KEY_VERSION = 1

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
                lo, hi = int(part[:i]), int(part[i + 1 :])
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
    from ...baseline.ukf import UKFSettings
    from ...sim import SimSettings
    from ...solvers import EstimatorSettings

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
            raise InputError(
                f"{name!r} is an axis of the grid (use --scenarios/--robots/--seeds/--duration), not a --param"
            )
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
        return {
            "scenario": self.scenario,
            "robots": self.robots,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "methods": list(self.methods),
            "params": dict(self.params),
            "landmarks": self.landmarks,
            "dt_s": self.dt_s,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunSpec:
        """Inverse of :meth:`to_dict`."""
        return cls(
            str(d["scenario"]),
            int(d["robots"]),
            int(d["seed"]),
            float(d["duration_s"]),
            tuple(d["methods"]),
            tuple(sorted(dict(d.get("params", {})).items())),
            bool(d.get("landmarks", False)),
            float(d.get("dt_s", 1.0)),
        )

    @property
    def key(self) -> str:
        """Stable file-name-safe key: readable prefix + 16 hex digits of a SHA-256 of every setting."""
        canon = {
            "v": KEY_VERSION,
            "scenario": self.scenario,
            "robots": int(self.robots),
            "seed": int(self.seed),
            "duration_s": float(self.duration_s),
            "methods": list(self.methods),
            "params": {k: _key_value(v) for k, v in self.params},
            "landmarks": bool(self.landmarks),
            "dt_s": float(self.dt_s),
        }
        digest = hashlib.sha256(json.dumps(canon, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
        return f"{self.scenario}-r{self.robots}-s{self.seed}-{digest[:16]}"

    @property
    def cell(self) -> tuple[Any, ...]:
        """Everything but the seed: runs with the same cell are averaged together."""
        return (self.scenario, self.robots, self.duration_s, self.methods, self.params, self.landmarks, self.dt_s)

    def settings(self) -> tuple[Any, Any, Any]:
        """(SimSettings, EstimatorSettings, UKFSettings) of this run; InputError/ConfigError on bad values."""
        from ...baseline.ukf import UKFSettings
        from ...sim import SimSettings
        from ...solvers import EstimatorSettings

        kw: dict[str, dict[str, Any]] = {t: {} for t in _TARGETS}
        for name, value in self.params:
            targets, fname = resolve_param(name)
            for t in targets:
                kw[t][fname] = value
        try:
            sim = SimSettings(
                scenario=self.scenario, robots=self.robots, duration_s=self.duration_s, seed=self.seed, **kw["sim"]
            )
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
        from ..compare import METHODS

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
            for i, run_seed in enumerate(self.seeds):
                spec = RunSpec(
                    scenario,
                    int(n),
                    int(run_seed),
                    float(self.duration_s),
                    tuple(self.methods),
                    point,
                    bool(self.landmarks),
                    float(self.dt_s),
                )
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
    from ...sim import SCENARIOS
    from ..compare import METHODS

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
        "robots": parse_int_list(
            ",".join(map(str, d["robots"])) if isinstance(d.get("robots"), list) else str(d.get("robots", 5)),
            "robot count",
        ),
        "seeds": parse_seeds(d.get("seeds", 1)),
        "duration_s": positive(d.get("duration_s", 60.0), f"grid file {p}: duration_s", error=ConfigError),
        "methods": parse_names(d.get("methods", "ukf,isam2,batch"), "method", METHODS),
        "landmarks": bool(d.get("landmarks", False)),
        "dt_s": positive(d.get("dt_s", 1.0), f"grid file {p}: dt_s", error=ConfigError),
        "params": tuple((str(k), tuple(v) if isinstance(v, list) else (v,)) for k, v in params.items()),
    }
    kw.update({k: v for k, v in overrides.items() if v is not None})
    return SweepGrid(**kw)
