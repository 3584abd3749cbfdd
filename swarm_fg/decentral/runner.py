"""Step every robot's decentralized estimator through a simulated run, over the simulated radio.

Each robot gets only its own odometry and scans (as the events arrive) and the payloads its
radio receives. Every ``round_s`` all robots run their GBP iterations and hand their payloads
to the radio, in their time slot of the round or at random instants of it (no CSMA in the
firmware; :func:`.cell_radio.send_time`, as in the partitioned run); the radio uses the robots'
true positions (simulator physics, not information the estimators see).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.errors import InputError
from ..core.events import GroundTruth, Odometry, Scan
from ..core.progress import progress
from ..protocol import peer
from ..sim.radio import Packet, Radio, RadioSettings, airtime_s
from ..sim.settings import SimResult
from .cell_radio import send_time
from .ci import CIRobot, CISettings
from .robot import LANDMARK_MODE, DecentralSettings, RobotEstimator

__all__ = ["METHODS", "ViewSample", "DecentralRun", "check_slots", "run_decentral"]

METHODS = ("gbp", "ci")  #: per-robot estimators: Gaussian belief propagation, covariance intersection


@dataclass(frozen=True)
class ViewSample:
    """One robot's view at time ``t`` (s): robot -> (keyframe time s, mean (3,), cov (3, 3))."""

    t: float
    observer: int
    entries: dict[int, tuple[float, np.ndarray, np.ndarray]]


@dataclass
class DecentralRun:
    """The views sampled during the run, the radio's counters and each robot's bit rate."""

    views: list[ViewSample] = field(default_factory=list)
    radio_stats: dict[str, int] = field(default_factory=dict)
    bits_per_s: dict[int, float] = field(default_factory=dict)  #: on-air bit/s per robot
    duration_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


def check_slots(settings: DecentralSettings, radio: RadioSettings) -> None:
    """InputError when a robot's packets of one round (``records_per_round``, 2 per packet, at
    the largest peer payload) do not fit its time slot (``round_s / tdma_slots``); nothing
    without slots."""
    if settings.tdma_slots <= 0:
        return
    packets = -(-settings.records_per_round // peer.MAX_RECORDS)
    need = packets * airtime_s(peer.HEADER_BYTES + peer.MAX_RECORDS * peer.RECORD_BYTES, radio)
    slot = settings.round_s / settings.tdma_slots
    if need > slot:
        raise InputError(
            f"{settings.records_per_round} records a round take {need * 1e3:.1f} ms on the air, more than a "
            f"{slot * 1e3:.1f} ms slot ({settings.tdma_slots} slots of a {settings.round_s:g} s round)"
        )


def run_decentral(
    sim: SimResult,
    settings: DecentralSettings | None = None,
    radio: RadioSettings | None = None,
    view_every_s: float = 1.0,
    seed: int = 0,
    progress_bar: bool = False,
    method: str = "gbp",
    ci_settings: CISettings | None = None,
    landmarks: bool = False,
) -> DecentralRun:
    """Run every robot of ``sim`` on its own data plus radio messages with the per-robot
    estimator ``method`` (one of :data:`METHODS`); the lowest robot id anchors the shared frame,
    or with ``landmarks`` (gbp only) the run's known landmarks do (``sim.config.landmarks``:
    each robot uses its own detections of them; default settings then with
    :data:`~.robot.LANDMARK_MODE`). Views are sampled every ``view_every_s`` (s);
    message rounds every ``settings.round_s``."""
    if method not in METHODS:
        raise ValueError(f"unknown decentralized method {method!r}; known: {', '.join(METHODS)}")
    if landmarks and method != "gbp":
        raise InputError(f"the {method} robots have no landmark mode; run it without landmarks")
    if landmarks and not sim.config.landmarks:
        raise InputError("landmark mode needs a run with landmarks in its configuration")
    s = settings or (DecentralSettings(**LANDMARK_MODE) if landmarks else DecentralSettings())
    ids = sorted(r.id for r in sim.config.robots)
    robots: dict[int, RobotEstimator | CIRobot]
    if method == "gbp":
        known = {lm.id: (lm.x_m, lm.y_m, lm.sigma_m) for lm in sim.config.landmarks} if landmarks else {}
        robots = {
            rid: RobotEstimator(
                rid, anchor=(rid == ids[0] and not landmarks), settings=s, landmarks=known, robots=frozenset(ids)
            )
            for rid in ids
        }
    else:
        cs = ci_settings or CISettings(round_s=s.round_s, records_per_round=s.records_per_round)
        robots = {rid: CIRobot(rid, anchor=(rid == ids[0]), settings=cs) for rid in ids}
    link = Radio(radio or RadioSettings(), seed=seed)
    check_slots(s, link.settings)
    positions: dict[int, tuple[float, float]] = {}
    events = sorted(sim.events, key=lambda e: e.t)
    t_end = events[-1].t if events else 0.0
    out = DecentralRun(duration_s=t_end)
    next_round = s.round_s
    next_view = view_every_s
    i = 0
    n_rounds = int(t_end / s.round_s)
    for round_index in progress(range(n_rounds), total=n_rounds, desc="decentral rounds", enabled=progress_bar):
        t = next_round
        while i < len(events) and events[i].t <= t:
            e = events[i]
            if isinstance(e, Odometry) and e.robot in robots:
                robots[e.robot].on_odometry(e)
            elif isinstance(e, Scan) and e.robot in robots:
                robots[e.robot].advance(e.t)
                robots[e.robot].on_scan(e)
            elif isinstance(e, GroundTruth):
                positions[e.robot] = (e.x_m, e.y_m)
            i += 1
        for d in link.poll(t):
            robots[d.receiver].on_payload(d.packet.payload)
        packets = []
        for rid, r in robots.items():
            r.advance(t)
            for k, p in enumerate(r.step_round()):
                packets.append(Packet(send_time(t, s.round_s, seed, rid, round_index, k, s.tdma_slots), rid, p))
        link.send(packets, positions)
        if t >= next_view - 1e-9:
            for rid, r in robots.items():
                if isinstance(r, CIRobot):
                    entries = r.view()
                else:
                    entries = {j: (k * s.keyframe_s, m, c) for j, (k, m, c) in r.view().items()}
                out.views.append(ViewSample(t, rid, entries))
            next_view += view_every_s
        next_round += s.round_s
    out.radio_stats = dict(link.stats)
    out.bits_per_s = link.bits_per_s(max(t_end, 1e-9))
    out.info["records_sent"] = {rid: r.records_sent for rid, r in robots.items()}
    out.info["method"] = method
    out.info["rounds"] = n_rounds
    out.info["round_s"] = s.round_s
    out.info["keyframe_s"] = s.keyframe_s
    out.info["capacity_bps"] = link.settings.capacity_bps
    out.info["range_m"] = link.settings.range_m
    out.info["loss_rate"] = link.settings.loss_rate
    out.info["landmarks"] = landmarks
    return out
