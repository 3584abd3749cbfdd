"""The builder's view of variable estimates: its own initial guesses, and the solver's current
estimates fetched on demand.

A tick reads only a few of the solver's estimates, so :class:`EstimateCache` copies none of
them eagerly: it asks the solver for a key the first time the builder reads it after an update
(:meth:`EstimateCache.invalidate`), and keeps the builder's own value for keys the solver does
not hold (not yet added, or marginalised out).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

__all__ = ["EstimateCache"]


class EstimateCache:
    """Mapping gtsam key -> estimate ((3,) pose x, y, theta in m/rad, or (2,) point in m).

    ``fetch(key)`` (set by a solver; None for a plain mapping, as in batch building) returns the
    solver's current estimate of ``key`` or None when the solver does not hold it.
    """

    def __init__(self, fetch: Callable[[int], np.ndarray | None] | None = None) -> None:
        self.fetch = fetch
        self._values: dict[int, np.ndarray] = {}
        self._fresh: set[int] = set()  # keys read from the solver since its last update
        #: counts the solver's updates (:meth:`invalidate`): a value read at one generation may be stale at the next
        self.generation = 0

    def invalidate(self) -> None:
        """The solver's estimates changed (call after every update)."""
        self._fresh.clear()
        self.generation += 1

    def __getitem__(self, key: int) -> np.ndarray:
        if self.fetch is not None and key not in self._fresh:
            self._fresh.add(key)
            value = self.fetch(key)
            if value is not None:
                self._values[key] = value
        return self._values[key]

    def get(self, key: int, default: np.ndarray | None = None) -> np.ndarray | None:
        """The estimate of ``key`` or ``default`` when neither the solver nor the builder has one."""
        try:
            return self[key]
        except KeyError:
            return default

    def __setitem__(self, key: int, value: np.ndarray) -> None:
        # the builder's guess for a new key: the solver has nothing newer until its next update
        self._values[key] = value
        self._fresh.add(key)

    def __contains__(self, key: object) -> bool:
        return key in self._values

    def pop(self, key: int, default: np.ndarray | None = None) -> np.ndarray | None:
        """Forget ``key`` (fixed lag: no query reaches it any more)."""
        self._fresh.discard(key)
        return self._values.pop(key, default)

    def __len__(self) -> int:
        return len(self._values)

    def __iter__(self) -> Iterator[int]:
        return iter(self._values)
