"""Simulated runs shared by several test modules: each is simulated once per test session.

The results are read-only: a test that changes a run's events, config or truth must simulate its
own copy instead.
"""

from __future__ import annotations

from functools import lru_cache

from swarm_fg.sim import SimResult, SimSettings, simulate


@lru_cache(maxsize=8)
def shared_run(settings: SimSettings) -> SimResult:
    """``simulate(settings)``, computed once per session for equal (frozen, hashable) settings."""
    return simulate(settings)
