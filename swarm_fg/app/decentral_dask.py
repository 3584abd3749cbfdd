"""A decentralized swarm simulation split into spatial partitions run on Dask.

The robots are split once, by their first true positions, into compact partitions of near-equal
size (:func:`~swarm_fg.decentral.partition.bisect_partition`). Each partition is a
:class:`~swarm_fg.decentral.cell.Cell` living on one Dask worker (an actor): per message round
it takes its robots' events, delivers their received packets, runs their estimators' rounds and
puts their packets on its share of the radio. Between rounds the driver (this process) hands
each partition only the packets of the other partitions' robots within radio range (plus a
margin for one round of motion) of its robots; packets between robots of one partition never
leave its worker. Without a scheduler address a ``LocalCluster`` of single-threaded worker
processes is started; ``serial=True`` runs the partitions in this process (no Dask).

Every robot's estimator sees what it sees in :func:`~swarm_fg.decentral.runner.run_decentral`
(its own events and the payloads its radio receives); with no packet loss and no fade zone the
deliveries, and so every robot's estimates, are those of the in-process runner; with loss they
are the same for any number of partitions (counter-based draws, :mod:`~swarm_fg.decentral.cell_radio`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.atomic import FileKind
from ..core.errors import InputError
from ..core.events import Event, GroundTruth, Odometry, Scan
from ..core.progress import progress
from ..decentral.cell import Cell, CellStep
from ..decentral.cell_radio import Transmission
from ..decentral.ci import CISettings
from ..decentral.partition import bisect_partition, edge_routes, partition_members
from ..decentral.robot import DecentralSettings
from ..decentral.runner import METHODS, DecentralRun, ViewSample, check_slots
from ..sim.radio import RadioSettings
from ..sim.settings import SimResult

__all__ = ["ScaleCounters", "run_partitioned", "scale_summary", "SCALE_JSON", "MOTION_MARGIN_M", "PEER_IDS"]

log = logging.getLogger(__name__)

#: how far a robot may move in one round beyond the radio range for the routing, m (the
#: simulator's robots drive at most a few cm/s; a round is 0.5 s)
MOTION_MARGIN_M = 0.25

#: robot ids a peer message can carry (one byte, 0 broadcast, 1 the gateway, 255 reserved)
PEER_IDS = range(2, 255)

#: the ``simulate-decentral`` summary file
SCALE_JSON = FileKind(
    "a decentralized simulation summary", lambda head, tail: head.lstrip().startswith(b'{\n  "decentral_scale"')
)


@dataclass
class ScaleCounters:
    """What crossed between partitions and what stayed inside, and where the time went."""

    partitions: int = 1
    workers: int = 0  #: Dask workers used (0: in this process)
    rounds: int = 0
    cross_packets: int = 0  #: packet copies handed to another partition
    cross_payload_bytes: int = 0  #: their payload bytes (Dask's framing not counted)
    local_packets: int = 0  #: packets sent (each heard in its own partition)
    local_payload_bytes: int = 0
    setup_s: float = 0.0  #: splitting the events and starting the partitions, wall s
    rounds_wall_s: float = 0.0  #: the rounds, wall s
    cell_cpu_s: list[float] = field(default_factory=list)  #: CPU s of each partition's rounds

    def as_dict(self) -> dict[str, Any]:
        """JSON-able."""
        return dict(self.__dict__)


def _cell_events(events: Sequence[Event], members: dict[int, list[int]], round_times: np.ndarray) -> dict:
    """Per partition: its robots' Odometry, Scan and GroundTruth events, time-ordered; of the
    truth only the last sample before each round (the radio takes the positions at the rounds)."""
    part_of = {rid: p for p, rids in members.items() for rid in rids}
    out: dict[int, list[Event]] = {p: [] for p in members}
    last_gt: dict[tuple[int, int], int] = {}
    for i, e in enumerate(events):
        if isinstance(e, GroundTruth) and e.robot in part_of:
            last_gt[(e.robot, int(np.searchsorted(round_times, e.t, side="left")))] = i
    keep_gt = set(last_gt.values())
    for i, e in enumerate(events):
        p = part_of.get(getattr(e, "robot", -1))
        if p is None:
            continue
        if isinstance(e, (Odometry, Scan)) or (isinstance(e, GroundTruth) and i in keep_gt):
            out[p].append(e)
    return out


def _start_positions(events: Sequence[Event], ids: list[int]) -> dict[int, tuple[float, float]]:
    first: dict[int, tuple[float, float]] = {}
    for e in events:
        if isinstance(e, GroundTruth) and e.robot not in first:
            first[e.robot] = (e.x_m, e.y_m)
    return {rid: first.get(rid, (0.0, 0.0)) for rid in ids}


class _Local:
    """A result already there (the serial executor's stand-in for Dask's futures)."""

    def __init__(self, value: Any) -> None:
        self._v = value

    def result(self) -> Any:
        return self._v


class _LocalCell:
    def __init__(self, cell: Cell) -> None:
        self._c = cell

    def __getattr__(self, name: str) -> Callable[..., _Local]:
        f = getattr(self._c, name)
        return lambda *a, **k: _Local(f(*a, **k))


def run_partitioned(
    sim: SimResult,
    partitions: int | None = None,
    *,
    workers: int = 2,
    scheduler: str | None = None,
    client: Any = None,
    serial: bool = False,
    settings: DecentralSettings | None = None,
    radio: RadioSettings | None = None,
    seed: int = 0,
    view_every_s: float | None = 1.0,
    method: str = "gbp",
    ci_settings: CISettings | None = None,
    progress_bar: bool = False,
    on_round: Callable[[int, float], None] | None = None,
) -> tuple[DecentralRun, ScaleCounters]:
    """Run every robot of ``sim`` as :func:`~swarm_fg.decentral.runner.run_decentral` does, split
    into ``partitions`` spatial partitions (default: one per worker). Executor: ``client`` (an
    existing ``distributed.Client``), else ``scheduler`` (address of a running Dask scheduler;
    its workers need swarm_fg), else a local cluster of ``workers`` processes; ``serial`` runs
    the partitions here. Views every ``view_every_s`` s (None: none). ``on_round(i, wall_s)`` is
    called after each round. Returns the run (as the in-process runner's, radio ``range``
    counter left out) and the counters."""
    if method not in METHODS:
        raise InputError(f"unknown decentralized method {method!r}; known: {', '.join(METHODS)}")
    if not serial and client is None and scheduler is None and workers < 1:
        raise InputError(f"workers must be >= 1, got {workers}")
    if view_every_s is not None and not view_every_s > 0:
        raise InputError(f"view period must be > 0 s, got {view_every_s}")
    s = settings or DecentralSettings()
    rs = radio or RadioSettings()
    rs.validate()
    check_slots(s, rs)
    ids = sorted(r.id for r in sim.config.robots)
    if not ids:
        raise InputError("the run has no robots")
    bad = [i for i in ids if i not in PEER_IDS]
    if bad:
        raise InputError(
            f"robot id {bad[0]} cannot send peer messages: their robot ids are one byte, "
            f"{PEER_IDS.start}..{PEER_IDS.stop - 1} (firmware/PROTOCOL.md), so at most {len(PEER_IDS)} robots"
        )
    t_setup = time.perf_counter()
    events = sorted(sim.events, key=lambda e: e.t)
    t_end = events[-1].t if events else 0.0
    n_rounds = int(t_end / s.round_s)
    round_times = []
    nxt = s.round_s
    for _ in range(n_rounds):  # accumulated as the in-process runner does
        round_times.append(nxt)
        nxt += s.round_s

    owned: list[Any] = []  # the cluster / client this call started, closed at the end
    try:
        if serial:
            n_parts = partitions or 1
            n_workers = 0
        else:
            if client is None:
                client = _start_client(workers, scheduler, owned)
            addrs = sorted(client.scheduler_info().get("workers", {}))
            if not addrs:
                raise InputError("the Dask cluster has no workers")
            n_workers = len(addrs)
            n_parts = partitions or n_workers
        positions = _start_positions(events, ids)
        assignment = bisect_partition(positions, n_parts)
        members = partition_members(assignment)
        per_cell = _cell_events(events, members, np.array(round_times))
        cells: dict[int, Any] = {}
        for p, rids in members.items():
            kw: dict[str, Any] = dict(
                anchor=ids[0],
                settings=s,
                radio=rs,
                seed=seed,
                method=method,
                ci_settings=ci_settings,
                view_every_s=view_every_s,
            )
            if serial:
                cells[p] = _LocalCell(Cell(rids, per_cell[p], **kw))
            else:
                addr = addrs[p % n_workers]
                [ev] = client.scatter([per_cell[p]], workers=[addr])
                fut = client.submit(Cell, rids, ev, actor=True, workers=[addr], allow_other_workers=False, **kw)
                cells[p] = fut.result()
        counters = ScaleCounters(partitions=n_parts, workers=n_workers, rounds=n_rounds)
        counters.setup_s = time.perf_counter() - t_setup
        reach = rs.range_m + MOTION_MARGIN_M
        inbox: dict[int, list[Transmission]] = {p: [] for p in cells}
        cpu = dict.fromkeys(cells, 0.0)
        t0 = time.perf_counter()
        for r in progress(range(n_rounds), total=n_rounds, desc="decentral rounds", enabled=progress_bar):
            routes = edge_routes(positions, assignment, reach)
            futs = {
                p: c.step(round_times[r], r, inbox[p], {rid: routes[rid] for rid in members[p] if rid in routes})
                for p, c in cells.items()
            }
            inbox = {p: [] for p in cells}
            for p, f in futs.items():
                st: CellStep = f.result()
                cpu[p] += st.cpu_s
                positions.update(st.positions)
                counters.local_packets += st.sent_packets
                counters.local_payload_bytes += st.sent_payload_bytes
                for q, txs in st.outbound.items():
                    inbox[q].extend(txs)
                    counters.cross_packets += len(txs)
                    counters.cross_payload_bytes += sum(len(tx.payload) for tx in txs)
            if on_round is not None:
                on_round(r, time.perf_counter() - t0)
        counters.rounds_wall_s = time.perf_counter() - t0
        counters.cell_cpu_s = [cpu[p] for p in sorted(cpu)]
        run = _collect(cells, t_end, s, rs, method, n_rounds)
    finally:
        for o in reversed(owned):
            o.close()
    return run, counters


def _collect(
    cells: dict[int, Any], t_end: float, s: DecentralSettings, rs: RadioSettings, method: str, n_rounds: int
) -> DecentralRun:
    out = DecentralRun(duration_s=t_end)
    views: list[ViewSample] = []
    stats: dict[str, int] = {}
    on_air: dict[int, int] = {}
    records: dict[int, int] = {}
    for c in cells.values():
        views += [ViewSample(t, o, e) for t, o, e in c.take_views().result()]
        summ = c.summary().result()
        for k, v in summ["radio_stats"].items():
            stats[k] = stats.get(k, 0) + v
        on_air.update(summ["bytes_sent"])
        records.update(summ["records_sent"])
    out.views = sorted(views, key=lambda v: (v.t, v.observer))
    out.radio_stats = stats
    out.bits_per_s = {rid: 8.0 * n / max(t_end, 1e-9) for rid, n in sorted(on_air.items())}
    out.info.update(
        records_sent=dict(sorted(records.items())),
        method=method,
        rounds=n_rounds,
        round_s=s.round_s,
        keyframe_s=s.keyframe_s,
        capacity_bps=rs.capacity_bps,
        range_m=rs.range_m,
        loss_rate=rs.loss_rate,
    )
    return out


def _start_client(workers: int, scheduler: str | None, owned: list[Any]) -> Any:
    # without Dask this raises ModuleNotFoundError, which the CLI reports in one line naming the extra
    from distributed import Client, LocalCluster

    from .sweep.runners import CONNECT_TIMEOUT_S, _connect

    if scheduler is not None:
        client = _connect(Client, scheduler, CONNECT_TIMEOUT_S)
        owned.append(client)
        return client
    try:
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
            scheduler_kwargs={"dashboard_address": ":0"},
        )
    except OSError as exc:
        raise InputError(f"cannot start a local Dask cluster: {exc}") from None
    owned.append(cluster)
    client = Client(cluster)
    owned.append(client)
    return client


def scale_summary(
    sim: SimResult, run: DecentralRun, counters: ScaleCounters, warmup_s: float, sim_s: float | None = None
) -> dict[str, Any]:
    """The ``simulate-decentral`` summary (JSON-able): the views' figures after ``warmup_s`` s
    (:func:`~swarm_fg.decentral.from_log.view_figures`), the counters, the real-time factor of
    the rounds (simulated s / wall s) and the simulation's own wall time ``sim_s`` (s)."""
    from ..decentral.from_log import view_figures

    truth = [e for e in sim.events if isinstance(e, GroundTruth)]
    figures = view_figures(run, truth, warmup_s) if run.views else {}
    rtf = run.duration_s / counters.rounds_wall_s if counters.rounds_wall_s > 0 else None
    return {
        "decentral_scale": {
            "robots": len(sim.config.robots),
            "duration_s": run.duration_s,
            "method": run.info.get("method"),
            "real_time_factor": rtf,
            "simulation_wall_s": sim_s,
            "warmup_s": warmup_s,
        },
        "counters": counters.as_dict(),
        "radio": dict(run.radio_stats),
        "views": {k: v for k, v in figures.items() if k not in ("bits_per_s", "radio")},
    }
