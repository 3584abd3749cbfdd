"""From a finished half-sweep to the firmware's target list: noise, outliers, self-detections.

:class:`Detector` turns the best samples of one observer's half-sweep
(:class:`~swarm_fg.sim.sampling.SweepState`) into target-list rows the way the robot does:
the receiver's magnitude model with its noise, saturation and standoff outliers
(:mod:`swarm_fg.sim.hardware`), 2-degree bearings, self-detections, peaks of one bin merged,
firmware parse order and the target-list slot limit. Without noise the rows are the true ones.

A row is ``(bin, angle_raw, t, range, bearing, true_index, outlier, saturated, self, magnitude)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.convert import firmware_direction_to_bearing, magnitude_to_range_m, wrap_angle
from .hardware import (
    MIN_PEAK_SEPARATION_DEG,
    SAMPLE_PERIOD_S,
    SAMPLES_PER_HALF_SWEEP,
    RobotHardware,
    detectable,
    in_blind_spot,
    noisy_magnitude,
    sensor_directions_deg,
    wrap_deg,
)
from .sampling import SweepState
from .settings import SimSettings

__all__ = ["Detector", "Row", "firmware_dir", "merge_same_bin"]

#: (bin, angle_raw, t, range, bearing, true_index, outlier, saturated, self, magnitude)
Row = tuple[int, float, float, float, float, int, bool, bool, bool, float]

MAX_PEAK_DELTA_DEG = 2.0  # a target further than this from every sample's sensor direction was missed


class Detector:
    """The detection model of one run: its settings, hardware, beacon bins and random streams.

    ``stats`` (the run's counters) gets ``occluded_dropped``, ``merged`` and ``truncated``.
    """

    def __init__(
        self,
        settings: SimSettings,
        hw: RobotHardware,
        bins: np.ndarray,
        rng_meas: np.random.Generator,
        rng_self: np.random.Generator,
        stats: dict[str, Any],
    ) -> None:
        self.settings = settings
        self.noise = settings.noise
        self.hw = hw
        self.bins = bins
        self.bin_list = [int(b) for b in bins]
        self.rng_meas = rng_meas
        self.rng_self = rng_self
        self.stats = stats

    def rows(self, o: int, sweeps: SweepState, last_sample: int) -> list[Row]:
        """Target-list rows of observer ``o``'s half-sweep ending with sample ``last_sample``."""
        settings, hw, stats, noise = self.settings, self.hw, self.stats, self.noise
        row = sweeps.delta[o]
        cand = np.nonzero(row <= MAX_PEAK_DELTA_DEG)[0]
        cand = cand[cand != o]
        dist = sweeps.dist[o, cand]
        t_det = sweeps.t[o, cand]
        if noise:
            if settings.outlier_rate is None:  # the standoffs' geometry decides
                occluded = in_blind_spot(hw, cand, sweeps.los_deg[o, cand])
            else:  # a set share of the detections, independently
                occluded = self.rng_meas.random(len(cand)) < settings.outlier_rate
            mag, saturated = noisy_magnitude(
                hw,
                o,
                cand,
                dist,
                occluded,
                settings.sigma_range_rel,
                self.rng_meas,
                keep_outliers=settings.outlier_rate is not None,
            )
            keep = detectable(mag)
            stats["occluded_dropped"] += int(np.count_nonzero(~keep & occluded))
            rng_m = magnitude_to_range_m(mag, hw.host_range_a[o], hw.range_b[o])
            rng_m = np.atleast_1d(rng_m)
            bearing = np.asarray(firmware_direction_to_bearing(sweeps.row_deg[o, cand]), dtype=float).reshape(-1)
        else:
            occluded = np.zeros(len(cand), dtype=bool)
            saturated = np.zeros(len(cand), dtype=bool)
            keep = np.ones(len(cand), dtype=bool)
            rng_m = dist * hw.range_scale[o]
            mag = hw.host_range_a[o] * rng_m ** hw.range_b[o]
            bearing = sweeps.bearing[o, cand]
        rows: list[Row] = []
        kk = np.nonzero(keep)[0]
        bearing = np.atleast_1d(wrap_angle(bearing[kk])) if len(kk) else np.zeros(0)
        if noise:
            row_deg = sweeps.row_deg[o, cand[kk]]
        else:
            row_deg = np.rint(np.degrees(-bearing)) % 360.0
        raw = ((row_deg + 90.0) % 360.0) - 90.0
        bin_list = self.bin_list
        for j, a, tt, r, brg, outl, sat, m in zip(
            cand[kk].tolist(),
            raw.tolist(),
            t_det[kk].tolist(),
            np.asarray(rng_m)[kk].tolist(),
            bearing.tolist(),
            occluded[kk].tolist(),
            saturated[kk].tolist(),
            np.asarray(mag)[kk].tolist(),
        ):
            rows.append((bin_list[j], a, tt, r, brg, j, outl, sat, False, m))
        if noise and self.rng_self.random() < settings.self_detection_rate:
            rows.append(self_detection(o, hw, sweeps, last_sample, self.rng_self, self.bins))
        rows = merge_same_bin(rows, stats)
        rows.sort(key=lambda r: (r[0], r[1]))
        if settings.max_targets is not None and len(rows) > settings.max_targets:
            # firmware: slots 0..8 keep the first peaks found, slot 9 is overwritten by each later one
            stats["truncated"] += len(rows) - settings.max_targets
            rows = rows[: settings.max_targets - 1] + rows[-1:]
        return rows


def angle_raw(row_deg: float) -> float:
    """Firmware parse order key: directions 270..358 come first (as -90..-2), then 0..268."""
    return ((row_deg + 90.0) % 360.0) - 90.0


def firmware_dir(angle_raw: float) -> float:
    """The firmware direction (deg CW, 0..360) of a parse-order key."""
    return angle_raw % 360.0


def self_detection(
    o: int, hw: RobotHardware, sweeps: SweepState, last_sample: int, rng: np.random.Generator, bins: np.ndarray
) -> Row:
    """A robot seeing its own beacon (light leaking/reflected into its sensor): a saturated peak."""
    first = last_sample - (SAMPLES_PER_HALF_SWEEP - 1)
    samples = np.arange(first, last_sample + 1)
    s0, s1 = sensor_directions_deg(samples)
    target_dir = hw.self_direction_deg[o] + rng.normal(0.0, 2.0)
    d0 = np.abs(wrap_deg(target_dir - s0))
    d1 = np.abs(wrap_deg(target_dir - s1))
    k = int(np.argmin(np.minimum(d0, d1)))
    row_deg = float((s1[k] if d1[k] < d0[k] else s0[k]) % 360.0)
    t = float(sweeps.t_start[o] + k * SAMPLE_PERIOD_S)
    mag = float(hw.saturation[o] * rng.uniform(0.97, 1.0))
    r = float(magnitude_to_range_m(mag, hw.host_range_a[o], hw.range_b[o]))
    return (
        int(bins[o]),
        angle_raw(row_deg),
        t,
        r,
        float(wrap_angle(firmware_direction_to_bearing(row_deg))),
        o,
        False,
        True,
        True,
        mag,
    )


def merge_same_bin(rows: list[Row], stats: dict[str, Any]) -> list[Row]:
    """Peaks of one bin closer than 20 degrees are one peak to the firmware; the stronger wins."""
    out: list[Row] = []
    for r in sorted(rows, key=lambda r: -r[9]):
        if any(q[0] == r[0] and abs(float(wrap_deg(q[1] - r[1]))) < MIN_PEAK_SEPARATION_DEG for q in out):
            stats["merged"] += 1
            continue
        out.append(r)
    return out
