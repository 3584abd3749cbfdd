"""One partition of a decentralized swarm simulation: its robots' estimators, their share of the
radio (:class:`~.cell_radio.CellRadio`) and their events, advanced one message round at a time.

A round at time ``t`` does what :func:`~.runner.run_decentral` does for every robot, for the
partition's robots: take their events up to ``t``, deliver the packets they received, run each
estimator's round and put its packets on the air in the robot's time slot or at a jitter in
``[0, 0.9 round_s)`` (:func:`~.cell_radio.send_time`). Packets of robots near another partition are handed back for it
(:attr:`CellStep.outbound`); the other partitions' packets in range come in with the next round.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..core.errors import InputError
from ..core.events import Event, GroundTruth, Odometry, Scan
from ..protocol import peer
from ..sim.radio import RadioSettings
from .cell_radio import CellRadio, Transmission, send_time
from .ci import CIRobot, CISettings
from .gbp import iterate_many
from .robot import DecentralSettings, RobotEstimator
from .runner import METHODS

__all__ = ["CellStep", "Cell"]


@dataclass
class CellStep:
    """What one round of a partition hands back to the driver."""

    round_index: int
    outbound: dict[int, list[Transmission]]  #: partition -> own transmissions in range of its robots
    positions: dict[int, tuple[float, float]]  #: own robots' positions (m) at the round's time
    sent_packets: int  #: own packets this round
    sent_payload_bytes: int  #: their payload bytes
    cpu_s: float  #: process CPU time of the round, s


@dataclass
class Cell:
    """A partition's robots ``robots`` (ids) with their time-ordered ``events`` (Odometry, Scan
    and GroundTruth of these robots only); ``anchor`` is the swarm's anchor robot id."""

    robots: Sequence[int]
    events: Sequence[Event]
    anchor: int
    settings: DecentralSettings = field(default_factory=DecentralSettings)
    radio: RadioSettings = field(default_factory=RadioSettings)
    seed: int = 0
    method: str = "gbp"
    ci_settings: CISettings | None = None
    view_every_s: float | None = 1.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"unknown decentralized method {self.method!r}; known: {', '.join(METHODS)}")
        s = self.settings
        ids = sorted(int(r) for r in self.robots)
        self._est: dict[int, RobotEstimator | CIRobot]
        if self.method == "gbp":
            self._est = {rid: RobotEstimator(rid, anchor=(rid == self.anchor), settings=s) for rid in ids}
        else:
            cs = self.ci_settings or CISettings(round_s=s.round_s, records_per_round=s.records_per_round)
            self._est = {rid: CIRobot(rid, anchor=(rid == self.anchor), settings=cs) for rid in ids}
        self._link = CellRadio(ids, self.radio, seed=self.seed)
        self._positions: dict[int, tuple[float, float]] = {}
        self._i = 0
        self._next_view = self.view_every_s
        #: (t, observer, {robot: (keyframe time s, mean (3,), cov (3, 3))})
        self.views: list[tuple[float, int, dict[int, tuple[float, Any, Any]]]] = []

    def step(
        self, t: float, round_index: int, inbound: Sequence[Transmission], routes: Mapping[int, Sequence[int]]
    ) -> CellStep:
        """Advance the partition's robots through the round at ``t`` (s): ``inbound`` = the other
        partitions' transmissions of the previous round in range of these robots; ``routes`` =
        own robot -> partitions its packets must reach."""
        c0 = time.process_time()
        events, est = self.events, self._est
        while self._i < len(events) and events[self._i].t <= t:
            e = events[self._i]
            if isinstance(e, Odometry) and e.robot in est:
                est[e.robot].on_odometry(e)
            elif isinstance(e, Scan) and e.robot in est:
                est[e.robot].advance(e.t)
                est[e.robot].on_scan(e)
            elif isinstance(e, GroundTruth) and e.robot in est:
                self._positions[e.robot] = (e.x_m, e.y_m)
            self._i += 1
        self._link.hear(inbound)
        decoded: dict[int, peer.PeerMessage | None] = {}  # one decode per packet, shared by its receivers
        for d in self._link.poll(t):
            r = est[d.receiver]
            if isinstance(r, RobotEstimator):
                key = id(d.payload)
                if key not in decoded:
                    decoded[key] = peer.decode(d.payload)
                r.on_message(decoded[key])
            else:
                r.on_payload(d.payload)
        s = self.settings
        for r in est.values():
            r.advance(t)
        # GBP robots' rounds with their iterations stacked over the partition (same per-robot result)
        ready = {rid for rid, r in est.items() if isinstance(r, RobotEstimator) and r.begin_round()}
        iterate_many([est[rid].node for rid in sorted(ready)], s.iterations_per_round)  # type: ignore[union-attr]
        requests = []
        for rid, r in est.items():
            if isinstance(r, RobotEstimator):
                payloads = r.end_round() if rid in ready else []
            else:
                payloads = r.step_round()
            for k, p in enumerate(payloads):
                requests.append(
                    (send_time(t, s.round_s, self.seed, rid, round_index, k, s.tdma_slots), rid, round_index, k, p)
                )
        sent = self._link.transmit(requests, self._positions)
        outbound: dict[int, list[Transmission]] = {}
        for tx in sent:
            for part in routes.get(tx.sender, ()):
                outbound.setdefault(part, []).append(tx)
        if self._next_view is not None and self.view_every_s is not None and t >= self._next_view - 1e-9:
            for rid, r in est.items():
                if isinstance(r, CIRobot):
                    entries = r.view()
                else:
                    entries = {j: (k * s.keyframe_s, m, c) for j, (k, m, c) in r.view().items()}
                self.views.append((t, rid, entries))
            self._next_view += self.view_every_s
        return CellStep(
            round_index,
            outbound,
            dict(self._positions),
            len(sent),
            sum(len(tx.payload) for tx in sent),
            time.process_time() - c0,
        )

    def positions(self) -> dict[int, tuple[float, float]]:
        """Own robots' latest positions (m)."""
        return dict(self._positions)

    def take_views(self) -> list[tuple[float, int, dict[int, tuple[float, Any, Any]]]]:
        """The views sampled since the last call (and forget them here)."""
        out, self.views = self.views, []
        return out

    def summary(self) -> dict[str, Any]:
        """Radio counters, on-air bytes per own sender and records sent per own robot."""
        return {
            "radio_stats": dict(self._link.stats),
            "bytes_sent": dict(self._link.bytes_sent),
            "records_sent": {rid: r.records_sent for rid, r in self._est.items()},
        }
