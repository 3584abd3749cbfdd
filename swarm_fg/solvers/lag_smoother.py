"""Fixed-lag iSAM2 smoothers: marginalisation as a step of its own, or inside every update.

``gtsam.IncrementalFixedLagSmoother`` marginalises inside every update: it forces the keys that
leave the window to the front of the elimination order, which re-eliminates (and, past iSAM2's
batch threshold, relinearizes) the whole window at every update. :class:`SplitLagSmoother` does
the same two things as two calls:

* :meth:`SplitLagSmoother.update` adds factors and values as a linear iSAM2 step (the held
  variables keep their linearization points): only the cliques the new factors touch, and their
  ancestors, are re-eliminated;
* :meth:`SplitLagSmoother.marginalize` (called when the estimate is out, e.g. between two
  updates) re-eliminates the window once with the leaving keys first and the others in time
  order (newest last, at the root, where the next update's factors land), relinearizing the
  variables that moved past iSAM2's threshold, and marginalises the leaving keys out
  (``ISAM2.marginalizeLeaves``).

The window is the same as the gtsam smoother's: a key whose latest timestamp is older than the
newest timestamp minus the lag leaves at the next :meth:`marginalize`; between two calls the
window holds up to one update more. The latency of an update (tick to estimate) is about 0.6x
the gtsam smoother's; update and marginalisation together cost about 1.5x its update's CPU, a
whole live run about 1.1x (benchmarks/results/lag_update.md), so :class:`InlineLagSmoother`
(gtsam's smoother behind the same interface) serves where only the total counts (the causal pass
that starts batch LM).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import gtsam

__all__ = ["InlineLagSmoother", "SplitLagSmoother", "lag_smoother"]


class _HeldWindow:
    """What both smoothers read from the iSAM2 instance holding the window."""

    @property
    def isam(self) -> gtsam.ISAM2:
        """The iSAM2 instance holding the window."""
        raise NotImplementedError

    def value_exists(self, key: int) -> bool:
        """Whether the smoother holds ``key``."""
        return bool(self.isam.valueExists(key))

    def size(self) -> int:
        """Number of variables held."""
        return int(self.isam.getLinearizationPoint().size())


class SplitLagSmoother(_HeldWindow):
    """iSAM2 with a fixed lag ``lag_s`` (s), marginalisation separate from the update.

    ``params``: the ``gtsam.ISAM2Params`` (``findUnusedFactorSlots`` should be on: the marginalised
    factors' slots are then reused, so memory stays bounded)."""

    def __init__(self, lag_s: float, params: gtsam.ISAM2Params) -> None:
        self.lag_s = float(lag_s)
        self._isam = gtsam.ISAM2(params)
        self._key_t: dict[int, float] = {}  #: every held key's latest timestamp, s
        self._newest_t = -math.inf
        self._relinearize_skip = max(1, int(params.relinearizeSkip))  # relinearize at every this many steps
        self._steps = 0

    @property
    def isam(self) -> gtsam.ISAM2:
        """The iSAM2 instance holding the window."""
        return self._isam

    # ------------------------------------------------------------------ updating
    def update(self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values, key_times: Mapping[int, float]) -> None:
        """Add ``factors`` and the new ``values``; ``key_times`` (s) sets or refreshes the
        timestamps of the keys given (every new key must have one). Nothing is marginalised, and
        the held keys keep their linearization points (relinearizing is :meth:`marginalize`'s)."""
        held = gtsam.KeyList()
        for key in self._key_t:
            held.push_back(key)
        self.isam.update(factors, values, [], None, held)
        for key, t in key_times.items():
            t = float(t)
            self._key_t[key] = t
            if t > self._newest_t:
                self._newest_t = t

    def leaving(self) -> list[int]:
        """The held keys older than the window (latest timestamp before newest - lag)."""
        floor = self._newest_t - self.lag_s
        return [k for k, t in self._key_t.items() if t < floor]

    def marginalize(self) -> int:
        """Marginalise out the keys older than the window, relinearizing the variables past iSAM2's
        threshold at every ``relinearizeSkip``-th call; returns how many keys left."""
        self._steps += 1
        relinearize = self._steps % self._relinearize_skip == 0
        gone = self.leaving()
        if not gone:
            if relinearize and self._key_t:
                self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True)
            return 0
        gone_set = set(gone)
        groups = gtsam.KeyGroupMap()
        for key in gone:
            groups.insert2(key, 0)
        # the rest by time: the newest at the root, where the next update's factors connect
        rank = {t: i + 1 for i, t in enumerate(sorted({t for k, t in self._key_t.items() if k not in gone_set}))}
        for key, t in self._key_t.items():
            if key not in gone_set:
                groups.insert2(key, rank[t])
        every = gtsam.KeyList()
        for key in self._key_t:
            every.push_back(key)
        self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], groups, None, every, relinearize)
        leaves = gtsam.KeyList()
        for key in gone:
            leaves.push_back(key)
        self.isam.marginalizeLeaves(leaves)
        for key in gone:
            del self._key_t[key]
        return len(gone)

    # ------------------------------------------------------------------ reading
    def calculate_estimate(self) -> gtsam.Values:
        """The current estimate of every held variable."""
        return self.isam.calculateEstimate()

    def factor_count(self) -> int:
        """Number of factors held (marginalised ones' slots excluded)."""
        return int(self.isam.getFactorsUnsafe().nrFactors())


class InlineLagSmoother(_HeldWindow):
    """gtsam's ``IncrementalFixedLagSmoother`` behind :class:`SplitLagSmoother`'s interface: every
    :meth:`update` marginalises what left the window, so :meth:`marginalize` has nothing to do."""

    def __init__(self, lag_s: float, params: gtsam.ISAM2Params) -> None:
        self.lag_s = float(lag_s)
        self._smoother = gtsam.IncrementalFixedLagSmoother(self.lag_s, params)

    @property
    def isam(self) -> gtsam.ISAM2:
        """The iSAM2 instance holding the window."""
        return self._smoother.getISAM2()

    def update(self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values, key_times: Mapping[int, float]) -> None:
        """Add ``factors`` and the new ``values`` with the keys' timestamps ``key_times`` (s), and
        marginalise the keys older than the window."""
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for key, t in key_times.items():
            stamps.insert((key, float(t)))
        self._smoother.update(factors, values, stamps)

    def marginalize(self) -> int:
        """Nothing left to marginalise (done in :meth:`update`): 0."""
        return 0

    def calculate_estimate(self) -> gtsam.Values:
        """The current estimate of every held variable."""
        return self._smoother.calculateEstimate()

    def factor_count(self) -> int:
        """Number of factors held."""
        return int(self._smoother.getFactors().nrFactors())


def lag_smoother(
    lag_s: float, params: gtsam.ISAM2Params, between_updates: bool
) -> SplitLagSmoother | InlineLagSmoother:
    """The fixed-lag smoother of lag ``lag_s`` (s): marginalising as its own step
    (``between_updates``) or inside every update."""
    return SplitLagSmoother(lag_s, params) if between_updates else InlineLagSmoother(lag_s, params)
