"""The paper-faithful swarm simulator: stepper robots, IR sweeps, scans, odometry, ground truth.

``simulate(SimSettings(...)) -> SimResult`` (see :mod:`swarm_fg.sim.engine`);
``swarm_fg.sim.virtual_gateway`` (separate module) turns a run into gateway serial bytes.
Names are loaded lazily so that ``swarm_fg.sim.names`` stays cheap to import.
"""

from __future__ import annotations

from typing import Any

from .names import SCENARIOS

__all__ = ["simulate", "SimSettings", "SimResult", "SCENARIOS"]


def __getattr__(name: str) -> Any:
    if name == "simulate":
        from .engine import simulate

        return simulate
    if name in ("SimSettings", "SimResult"):
        from . import settings

        return getattr(settings, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
