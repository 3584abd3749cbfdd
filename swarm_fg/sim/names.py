"""Scenario names of the simulator (no heavy imports, so the CLI can list them cheaply)."""

__all__ = ["SCENARIOS"]

#: Scenario names accepted by :func:`swarm_fg.sim.simulate`.
SCENARIOS: tuple[str, ...] = (
    "static",
    "line",
    "circle",
    "waypoints",
    "flock",
    "noise_test",
    "rotating",
    "accordion",
    "scripted",
)
