"""Progress bars for long work (tqdm on stderr; silent when disabled or not a terminal)."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

__all__ = ["progress", "progress_bar"]

T = TypeVar("T")


def progress(
    iterable: Iterable[T], total: int | None = None, desc: str = "", enabled: bool = True, unit: str = "it"
) -> Iterator[T]:
    """Wrap ``iterable`` in a progress bar on stderr when ``enabled`` and stderr is a terminal."""
    from tqdm import tqdm

    show = enabled and sys.stderr.isatty()
    return iter(tqdm(iterable, total=total, desc=desc, unit=unit, disable=not show, leave=False, file=sys.stderr))


def progress_bar(total: int | None = None, desc: str = "", enabled: bool = True, unit: str = "it"):
    """A progress bar on stderr (shown when ``enabled`` and stderr is a terminal) to advance by
    hand: ``bar.update(n)``; close it with ``bar.close()`` or use it as a context manager."""
    from tqdm import tqdm

    show = enabled and sys.stderr.isatty()
    return tqdm(total=total, desc=desc, unit=unit, disable=not show, leave=False, file=sys.stderr)
