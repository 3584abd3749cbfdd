"""The simulate job: a simulated run written as a log, optionally with the bytes a radio gateway would
send (``swarm-fg simulate``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["SimulatedLog", "simulate_to_log"]


@dataclass
class SimulatedLog:
    """What :func:`simulate_to_log` made."""

    result: Any  #: the :class:`~swarm_fg.sim.SimResult`
    events: list  #: the events written (the run's, plus the raw serial bytes with ``raw_out``)
    raws: list = field(default_factory=list)  #: RawSerial events of the virtual gateway (empty without)


def simulate_to_log(
    settings: Any,
    out: str,
    *,
    raw_out: str | None = None,
    protocol: str = "legacy",
    encode_raw: bool = False,
    progress_bar: bool = False,
) -> SimulatedLog:
    """Simulate ``settings`` and write the log ``out``; with ``raw_out`` also the bytes a radio
    gateway would send (in ``protocol``, also stored in the log), with ``encode_raw`` encode them
    without writing them (for a pty playback)."""
    from ..io.log import write_log
    from ..sim import simulate

    settings.validate()
    result = simulate(settings, progress_bar=progress_bar)
    events = list(result.events)
    raws: list = []
    if raw_out or encode_raw:
        from ..sim import virtual_gateway

        raws = virtual_gateway.encode_run(result.config, events, protocol)
    if raw_out:
        virtual_gateway.write_raw(raw_out, raws)
        events = sorted(events + raws, key=lambda e: e.t)
    write_log(out, result.config, events)
    return SimulatedLog(result, events, raws)
