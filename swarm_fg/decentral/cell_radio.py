"""The RFM69 link model of :mod:`swarm_fg.sim.radio` for one partition of a swarm: its own robots'
transmissions (queueing, airtime) and their receptions (range, collisions, half duplex, loss),
given the transmissions of the other partitions' robots that are in radio range of its robots.

The model is the same as :class:`swarm_fg.sim.radio.Radio` (see there); two things differ so
that a swarm split into partitions behaves the same however it is split:

* the random draws are counter-based, a hash of (seed, stream, robot, round, packet, receiver)
  (:func:`unit_hash`), not one generator's sequence: a robot's send times and each reception's
  loss draw do not depend on which other robots share its partition or process;
* the ``range`` counter is not kept (a partition cannot see the receivers out of its range).

With ``loss_rate = 0`` and ``fade_m = 0`` no draw is made and the deliveries equal the global
:class:`~swarm_fg.sim.radio.Radio`'s given the same send times and positions. Only broadcast
packets (the peer messages are broadcast). Positions in metres (world frame x forward, y left),
times in seconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import InputError
from ..sim.radio import RadioSettings, airtime_s

__all__ = ["unit_hash", "unit_hash_array", "send_time", "Transmission", "Reception", "CellRadio", "JITTER", "LOSS"]

_M64 = (1 << 64) - 1
JITTER = 1  #: :func:`unit_hash` stream of the send times within a round
LOSS = 2  #: :func:`unit_hash` stream of the loss draws


def _mix(z: int) -> int:
    z = (z + 0x9E3779B97F4A7C15) & _M64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return z ^ (z >> 31)


def unit_hash(*keys: int) -> float:
    """A uniform number in [0, 1) determined by the integers ``keys`` (splitmix64 chained)."""
    h = 0
    for k in keys:
        h = _mix(h ^ (int(k) & _M64))
    return (h >> 11) * 2.0**-53


def _mix_array(z: np.ndarray) -> np.ndarray:
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def unit_hash_array(*keys: np.ndarray | int) -> np.ndarray:
    """:func:`unit_hash` element-wise over broadcast integer arrays ``keys``."""
    arrs = np.broadcast_arrays(*[np.asarray(k, dtype=np.int64) for k in keys])
    h = np.zeros(arrs[0].shape, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for a in arrs:
            h = _mix_array(h ^ a.astype(np.uint64))
    return (h >> np.uint64(11)).astype(np.float64) * 2.0**-53


def send_time(t: float, round_s: float, seed: int, robot: int, round_index: int, k: int, slots: int = 0) -> float:
    """When robot ``robot`` asks its radio to send its ``k``-th packet of round ``round_index``
    (the round at ``t`` s). ``slots`` 0: ``t`` plus a uniform jitter in [0, 0.9 ``round_s``)
    drawn from (``seed``, robot, round, k) alone (no carrier sense: the jitter spreads load).
    ``slots`` > 0 (time slots, ``firmware/PROTOCOL.md`` §4.1): every packet at the start of the
    robot's slot, ``t + round_s * (robot % slots) / slots``; the radio sends them back to back."""
    if slots > 0:
        return t + round_s * (robot % slots) / slots
    return t + 0.9 * round_s * unit_hash(seed, JITTER, robot, round_index, k)


@dataclass(frozen=True, slots=True)
class Transmission:
    """One packet on the air from ``start`` to ``end`` (s), sent by ``sender`` from
    ``(x_m, y_m)``; ``round`` and ``k`` (its index among the sender's packets of that round)
    name it for the loss draws."""

    start: float
    end: float
    sender: int
    round: int
    k: int
    x_m: float
    y_m: float
    payload: bytes


@dataclass(frozen=True, slots=True)
class Reception:
    """``payload`` of ``sender`` received by ``receiver`` at ``t_s`` (s, the end of the packet)."""

    t_s: float
    receiver: int
    sender: int
    payload: bytes


@dataclass
class CellRadio:
    """The link as seen by the robots ``receivers`` of one partition: :meth:`transmit` their
    packets, :meth:`hear` the other partitions' packets in range, :meth:`poll` receptions."""

    receivers: Iterable[int]
    settings: RadioSettings = field(default_factory=RadioSettings)
    seed: int = 0
    stats: dict[str, int] = field(default_factory=dict)  #: sent, delivered, collision, half_duplex, loss
    bytes_sent: dict[int, int] = field(default_factory=dict)  #: on-air bytes per own sender (framing included)

    def __post_init__(self) -> None:
        self.settings.validate()
        self._own = frozenset(int(r) for r in self.receivers)
        self._busy_until: dict[int, float] = {}
        self._pending: list[Transmission] = []
        self._done: list[Transmission] = []
        self._positions: dict[int, tuple[float, float]] = {}
        s = self.settings
        self._frame = s.preamble_bytes + s.sync_bytes + s.header_bytes + s.crc_bytes
        self._max_air = airtime_s(s.max_payload_bytes, s)
        for k in ("sent", "delivered", "collision", "half_duplex", "loss"):
            self.stats.setdefault(k, 0)

    def transmit(
        self, requests: Sequence[tuple[float, int, int, int, bytes]], positions: Mapping[int, Sequence[float]]
    ) -> list[Transmission]:
        """Put the own robots' packets ``(t_s, sender, round, k, payload)`` on the air, each robot's
        one after the other in time order, with the own robots' positions now (m; kept for
        robots absent); returns the transmissions (for the partitions in range of the senders)."""
        for rid, xy in positions.items():
            if rid in self._own:
                self._positions[rid] = (float(xy[0]), float(xy[1]))
        s = self.settings
        out = []
        for t_s, sender, rnd, k, payload in sorted(requests, key=lambda p: p[0]):
            if sender not in self._own:
                raise InputError(f"robot {sender} is not in this partition")
            if len(payload) > s.max_payload_bytes:
                raise InputError(f"radio payload of {len(payload)} bytes exceeds {s.max_payload_bytes}")
            if sender not in self._positions:
                raise InputError(f"robot {sender} sends before its position is known")
            start = max(t_s, self._busy_until.get(sender, -math.inf))
            end = start + airtime_s(len(payload), s)
            self._busy_until[sender] = end
            x, y = self._positions[sender]
            out.append(Transmission(start, end, sender, rnd, k, x, y, payload))
            self.stats["sent"] += 1
            self.bytes_sent[sender] = self.bytes_sent.get(sender, 0) + self._frame + len(payload)
        self._pending.extend(out)
        return out

    def hear(self, transmissions: Iterable[Transmission]) -> None:
        """Other partitions' transmissions that may reach (or collide at) the own robots."""
        self._pending.extend(t for t in transmissions if t.sender not in self._own)

    def poll(self, t_s: float) -> list[Reception]:
        """Receptions by the own robots of every packet off the air by ``t_s`` (s), in order of
        reception time (then receiver id)."""
        finished = sorted((a for a in self._pending if a.end <= t_s), key=lambda a: a.end)
        if not finished:
            return []
        self._pending = [a for a in self._pending if a.end > t_s]
        out = self._receive(finished)
        self._done.extend(finished)
        horizon = min([t_s] + [a.start for a in self._pending])
        self._done = [b for b in self._done if b.end > horizon]
        return out

    def _receive(self, finished: list[Transmission]) -> list[Reception]:
        s = self.settings
        ids = np.array(sorted(self._positions), dtype=np.int64)
        if len(ids) == 0:
            return []
        rx = np.array([self._positions[int(i)] for i in ids])
        others = self._done + finished + self._pending
        f_start = np.array([a.start for a in finished])
        f_end = np.array([a.end for a in finished])
        f_xy = np.array([(a.x_m, a.y_m) for a in finished])
        f_sender = np.array([a.sender for a in finished], dtype=np.int64)
        o_start = np.array([b.start for b in others])
        o_end = np.array([b.end for b in others])
        o_xy = np.array([(b.x_m, b.y_m) for b in others])
        o_sender = np.array([b.sender for b in others], dtype=np.int64)
        nf, nr = len(finished), len(ids)
        # overlapping pairs (finished a, other b): b.start < a.end and b.end > a.start, b is not a
        order = np.argsort(o_start, kind="stable")
        lo = np.searchsorted(o_start[order], f_start - self._max_air - 1e-9, side="left")
        hi = np.searchsorted(o_start[order], f_end, side="left")
        counts = hi - lo
        a_idx = np.repeat(np.arange(nf), counts)
        b_idx = order[np.concatenate([np.arange(lo[i], hi[i]) for i in range(nf)]) if nf else np.zeros(0, int)]
        n_done = len(self._done)
        keep = (o_start[b_idx] < f_end[a_idx]) & (o_end[b_idx] > f_start[a_idx]) & (b_idx != n_done + a_idx)
        a_idx, b_idx = a_idx[keep], b_idx[keep]
        d = np.hypot(f_xy[:, None, 0] - rx[None, :, 0], f_xy[:, None, 1] - rx[None, :, 1])  # (nf, nr)
        in_range = (d <= s.range_m) & (f_sender[:, None] != ids[None, :])
        hd = np.zeros((nf, nr), dtype=bool)
        col = np.zeros((nf, nr), dtype=bool)
        if len(a_idx):
            pos = np.searchsorted(ids, o_sender[b_idx])
            pos_c = np.clip(pos, 0, nr - 1)
            own = ids[pos_c] == o_sender[b_idx]
            hd[a_idx[own], pos_c[own]] = True
            db = np.hypot(o_xy[b_idx, None, 0] - rx[None, :, 0], o_xy[b_idx, None, 1] - rx[None, :, 1])
            np.logical_or.at(col, a_idx, db <= s.range_m)
        hd &= in_range
        col &= in_range & ~hd
        cand = in_range & ~hd & ~col
        fi, ri = np.nonzero(cand)
        if s.fade_m == 0:
            p_fade = np.zeros(len(fi))
        else:
            p_fade = np.clip((d[fi, ri] - (s.range_m - s.fade_m)) / s.fade_m, 0.0, 1.0)
        p_loss = 1.0 - (1.0 - p_fade) * (1.0 - s.loss_rate)
        lost = np.zeros(len(fi), dtype=bool)
        draw = p_loss > 0
        if np.any(draw):
            rnd = np.array([finished[i].round for i in fi[draw]], dtype=np.int64)
            kk = np.array([finished[i].k for i in fi[draw]], dtype=np.int64)
            u = unit_hash_array(self.seed, LOSS, f_sender[fi[draw]], rnd, kk, ids[ri[draw]])
            lost[draw] = u < p_loss[draw]
        self.stats["half_duplex"] += int(hd.sum())
        self.stats["collision"] += int(col.sum())
        self.stats["loss"] += int(lost.sum())
        fi, ri = fi[~lost], ri[~lost]
        self.stats["delivered"] += len(fi)
        out = [Reception(finished[i].end, int(ids[r]), finished[i].sender, finished[i].payload) for i, r in zip(fi, ri)]
        out.sort(key=lambda e: (e.t_s, e.receiver))
        return out
