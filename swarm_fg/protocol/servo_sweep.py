"""Sample times of the original firmware's servo sweep, for target lists that carry none.

Model (hardware reference §1.3, ``detectorDriver.ino``): a half-sweep stores 90 samples, one
per FFT result (every 1024/2 samples at 44117.647 Hz = 11.605 ms), so it lasts 1.0445 s. The
logical position ``pos`` moves 2 degrees per sample and the direction alternates:

* forward half-sweep: sample ``k`` stores ``pos = 2k`` (k = 0..89);
* backward half-sweep: sample ``k`` stores ``pos = 180 - 2k``.

Sensor 0 writes row ``pos/2`` (direction ``pos - 90``), sensor 1 row ``pos/2 + 90`` (direction
``pos + 90``). A target at firmware direction ``d`` (clockwise degrees) sits in row
``r = ((d + 90) mod 360) / 2``. Row 0 (direction 270) is not refreshed by a backward
half-sweep; its value is the one stored at the start of the previous (forward) half-sweep.
The list is sent right after the last sample, so sample ``k`` was taken at
``t_end - (89 - k) * SAMPLE_PERIOD_S``.

**Assumptions** (the legacy target list says nothing about them): the list arrives
``latency_s`` after the last sample (StreamConverter default 10 ms: two radio packets at
300 kbit/s, the gateway loop and USB polling; the simulator uses the same figure); the host
does not know the direction of the first half-sweep it sees (default: forward) and toggles
it once per elapsed half-sweep, counted from the arrival spacing. Ahead and behind
(``pos = 90``) are timed right either way; a wrong direction guess costs up to one sweep
(1.03 s) of timing error at +-90 degrees.
"""

from __future__ import annotations

__all__ = [
    "SAMPLE_PERIOD_S",
    "SAMPLES_PER_HALF_SWEEP",
    "HALF_SWEEP_S",
    "sample_index",
    "sample_time",
    "SweepTracker",
]

SAMPLE_PERIOD_S = 512 / (48_000_000 / 1088)  #: one FFT1024 result with 50 % overlap, 11.605 ms
SAMPLES_PER_HALF_SWEEP = 90
HALF_SWEEP_S = SAMPLES_PER_HALF_SWEEP * SAMPLE_PERIOD_S  #: 1.0445 s


def sample_index(direction_deg: int, forward: bool) -> int:
    """Index ``k`` (0..89) of the sample holding firmware direction ``direction_deg`` in a half-sweep.

    Returns -90 for row 0 on a backward half-sweep (stale: stored 90 samples before this
    half-sweep's first sample).
    """
    row = (int(round(direction_deg)) + 90) % 360 // 2  # noqa: RUF057 (a float direction from a caller is rounded too)
    if forward:
        return row % 90
    if row == 0:
        return -SAMPLES_PER_HALF_SWEEP
    return 90 - row if row <= 90 else 180 - row


def sample_time(direction_deg: int, forward: bool, t_end_s: float) -> float:
    """Time (s) of the sample at ``direction_deg`` in a half-sweep whose last sample is at ``t_end_s``."""
    k = sample_index(direction_deg, forward)
    return t_end_s - (SAMPLES_PER_HALF_SWEEP - 1 - k) * SAMPLE_PERIOD_S


class SweepTracker:
    """Guesses the direction of each robot's half-sweeps from their arrival times."""

    def __init__(self, first_forward: bool = True) -> None:
        self._first_forward = first_forward
        self._state: dict[int, tuple[float, bool]] = {}

    def next(self, robot: int, t_arrival_s: float) -> bool:
        """Direction (True = forward) of the half-sweep of ``robot`` that ended at ``t_arrival_s``."""
        prev = self._state.get(robot)
        if prev is None:
            forward = self._first_forward
        else:
            t_prev, fwd_prev = prev
            n = max(1, round((t_arrival_s - t_prev) / HALF_SWEEP_S))
            forward = fwd_prev if n % 2 == 0 else not fwd_prev
        self._state[robot] = (t_arrival_s, forward)
        return forward
