"""Reading range-calibration sweeps (distance vs beacon magnitude) from CSV files.

Two layouts, told apart by the header (first line; names are case-insensitive):

* **single** (the original ``Docs/calib.csv``): ``Dist (cm),Return strength`` — one column
  whose name contains ``dist`` and one whose name contains ``strength``, ``mag`` or ``return``.
* **pairs** (one receiver x transmitter pair per row)::

      receiver,transmitter,distance_cm,magnitude
      3,5,30,0.91
      3,6,30,0.85

  ``receiver`` (alias ``rx``, ``observer``, ``robot``) is the robot whose sensor read the
  magnitude, ``transmitter`` (alias ``tx``, ``target``, ``beacon``) the robot whose beacon it saw.
  A file with only a ``receiver`` column is a per-receiver sweep.

The distance unit comes from the distance column's name: ``cm`` (``Dist (cm)``,
``distance_cm``), ``mm`` or ``m`` (``distance_m``, ``Dist (m)``); a name without a unit is an
error unless the caller passes ``distance_unit``. CRLF line endings, blank lines and lines
with empty fields (the trailing ``,`` lines of ``calib.csv``) are skipped.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.tomlfile import read_text

__all__ = ["Sweep", "read_sweep_csv", "parse_sweep_csv"]

log = logging.getLogger(__name__)

_UNIT_SCALE = {"cm": 0.01, "mm": 0.001, "m": 1.0}
_RX_NAMES = ("receiver", "rx", "observer", "robot")
_TX_NAMES = ("transmitter", "tx", "target", "beacon")


@dataclass(frozen=True)
class Sweep:
    """A calibration sweep in SI units; arrays of equal length N."""

    distance_m: np.ndarray  #: (N,) true distance, m
    magnitude: np.ndarray  #: (N,) reading, dimensionless
    receiver: np.ndarray | None = None  #: (N,) int receiver ids, if the file has them
    transmitter: np.ndarray | None = None  #: (N,) int transmitter ids, if the file has them
    source: str = ""  #: where it came from (a path)

    def groups(self) -> dict[tuple[int | None, int | None], np.ndarray]:
        """Row indices per (receiver, transmitter) pair; ``(None, None)`` for a single sweep."""
        n = self.distance_m.size
        rx = self.receiver if self.receiver is not None else np.full(n, -1)
        tx = self.transmitter if self.transmitter is not None else np.full(n, -1)
        out: dict[tuple[int | None, int | None], np.ndarray] = {}
        for key in dict.fromkeys(zip(rx.tolist(), tx.tolist())):
            idx = np.flatnonzero((rx == key[0]) & (tx == key[1]))
            out[(None if key[0] == -1 else int(key[0]), None if key[1] == -1 else int(key[1]))] = idx
        return out


def _unit_of(name: str) -> str | None:
    n = name.lower()
    for unit in ("cm", "mm"):
        if re.search(rf"(\(|\[|_|\s|^){unit}(\)|\]|$)", n):
            return unit
    if re.search(r"(\(|\[|_|\s)m(\)|\]|$)", n):
        return "m"
    return None


def _find(names: list[str], candidates: tuple[str, ...], exact: bool) -> int | None:
    for i, n in enumerate(names):
        key = n.strip().lower()
        if exact and key in candidates:
            return i
        if not exact and any(c in key for c in candidates):
            return i
    return None


def parse_sweep_csv(text: str, source: str = "<text>", distance_unit: str | None = None) -> Sweep:
    """Parse the text of a sweep CSV (see the module docstring); InputError on a bad file."""
    rows = [r for r in csv.reader(io.StringIO(text)) if any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{source}: empty calibration sweep")
    header = [c.strip() for c in rows[0]]
    i_d = _find(header, ("dist",), exact=False)
    i_m = _find(header, ("strength", "mag", "return"), exact=False)
    if i_d is None or i_m is None:
        raise InputError(
            f"{source}: header {header!r} needs a distance column ('dist...') and a magnitude column "
            f"('...strength', 'magnitude')"
        )
    i_rx = _find(header, _RX_NAMES, exact=True)
    i_tx = _find(header, _TX_NAMES, exact=True)
    named = _unit_of(header[i_d])
    if distance_unit is not None and named in _UNIT_SCALE and distance_unit != named:
        raise InputError(
            f"{source}: the unit given ({distance_unit}) contradicts the column {header[i_d]!r} ({named}); "
            "leave the unit out, or fix the header"
        )
    unit = distance_unit or named
    if unit not in _UNIT_SCALE:
        raise InputError(
            f"{source}: cannot tell the distance unit of column {header[i_d]!r}; "
            f"name it like 'distance_cm' or 'Dist (m)', or pass the unit (cm, mm, m)"
        )
    d, m, rx, tx = [], [], [], []
    needed = [i for i in (i_d, i_m, i_rx, i_tx) if i is not None]
    for lineno, r in enumerate(rows[1:], start=2):
        if len(r) <= max(needed) or any(not r[i].strip() for i in needed):
            log.debug("%s:%d: skipping incomplete line %r", source, lineno, r)
            continue
        try:
            d.append(float(r[i_d]) * _UNIT_SCALE[unit])
            m.append(float(r[i_m]))
            if i_rx is not None:
                rx.append(int(r[i_rx]))
            if i_tx is not None:
                tx.append(int(r[i_tx]))
        except ValueError:
            raise InputError(f"{source}:{lineno}: not a number in {r!r}") from None
        if not (math.isfinite(d[-1]) and math.isfinite(m[-1]) and d[-1] >= 0 and m[-1] >= 0):
            raise InputError(f"{source}:{lineno}: distance and magnitude must be finite and >= 0, got {r!r}")
    if not d:
        raise InputError(f"{source}: no data rows")
    return Sweep(
        distance_m=np.asarray(d),
        magnitude=np.asarray(m),
        receiver=np.asarray(rx, dtype=int) if i_rx is not None else None,
        transmitter=np.asarray(tx, dtype=int) if i_tx is not None else None,
        source=source,
    )


def read_sweep_csv(path: str | os.PathLike[str], distance_unit: str | None = None) -> Sweep:
    """Read a sweep CSV file (either layout); InputError for a missing or malformed file."""
    p = Path(path)
    text = read_text(p, "sweep file", encoding="utf-8-sig")
    return parse_sweep_csv(text, source=str(p), distance_unit=distance_unit)
