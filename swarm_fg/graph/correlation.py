"""Measurement errors correlated in time: a per-pair variance factor for repeated detections.

A camera that sees the same target several times a second makes errors that persist for
seconds (MRCLAM: ``docs/design-notes.md``, "Consistency on MRCLAM"). White-noise factors count
each of those detections as new information, so the estimate follows the correlated error and
the odometry is outweighed. Modelled here as a stationary error per (observer, target) pair
with autocorrelation ``rho(dt) = share * exp(-dt / tau)``: a detection that comes ``dt`` seconds
after the pair's previous one gets its variance multiplied by

    f(dt) = 1 + 2 * share * q / (1 - q),   q = exp(-dt / tau)

which is the variance factor of a long, evenly spaced series' mean (1 + 2 * sum_k rho(k dt)):
a run of such detections then carries the information the correlated series really holds,
while a detection after a long gap (``dt >> tau``) keeps ``f`` near 1 and the pair's first
detection gets exactly 1. Range and bearing have their own ``tau`` and ``share``
(``NoiseSettings.range_correlation_time_s`` ...; fitted on a calibration window against truth,
e.g. MRCLAM's by ``benchmarks/bench_mrclam_model.py``), and ``correlation_landmarks_only``
restricts the model to detections of landmarks.
"""

from __future__ import annotations

import math

__all__ = ["variance_factor", "PairCorrelation"]

#: a detection closer than this to its pair's previous one is taken at this spacing, s
#: (several detections of one pair in one image would otherwise give an infinite factor)
MIN_SPACING_S = 1e-3


def variance_factor(dt_s: float | None, tau_s: float, share: float = 1.0) -> float:
    """Variance factor (>= 1) of a detection ``dt_s`` seconds after its pair's previous one
    (None: the pair's first), for errors with correlation ``share * exp(-dt / tau_s)``; 1 when
    ``tau_s`` or ``share`` is 0 (white errors). Module docstring has the formula."""
    if dt_s is None or tau_s <= 0.0 or share <= 0.0:
        return 1.0
    q = math.exp(-max(abs(dt_s), MIN_SPACING_S) / tau_s)
    return 1.0 + 2.0 * share * q / (1.0 - q)


class PairCorrelation:
    """Remembers each (observer, target) pair's last detection time and gives the next
    detection's (range, bearing) sigma factors (square roots of :func:`variance_factor`)."""

    def __init__(self, range_tau_s: float, range_share: float, bearing_tau_s: float, bearing_share: float) -> None:
        self.range = (range_tau_s, range_share)
        self.bearing = (bearing_tau_s, bearing_share)
        self.enabled = (range_tau_s > 0 and range_share > 0) or (bearing_tau_s > 0 and bearing_share > 0)
        self._last: dict[tuple[int, int], float] = {}

    def sigma_factors(self, observer: int, target: int, t: float) -> tuple[float, float]:
        """(range, bearing) sigma factors of a detection of ``target`` by ``observer`` at ``t``
        (s); records ``t`` as the pair's last detection. Detections must come in time order per
        pair (a scan's detections share their scan's order)."""
        if not self.enabled:
            return 1.0, 1.0
        key = (observer, target)
        prev = self._last.get(key)
        self._last[key] = t if prev is None else max(prev, t)
        dt = None if prev is None else t - prev
        return (
            math.sqrt(variance_factor(dt, *self.range)),
            math.sqrt(variance_factor(dt, *self.bearing)),
        )
