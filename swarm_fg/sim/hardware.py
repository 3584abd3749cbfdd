"""The simulated robots' hardware: sweep timing, per-robot calibration draws, the IR range model.

Numbers come from the hardware reference (``shared/reference/swarm-thesis-hardware-and-software.md``):

* sweep (§1.3, §1.4): one sample every 512 / 44117.647 Hz = 11.605 ms, 2-degree steps, 90
  samples per half-sweep (1.0445 s), two back-to-back sensors, direction alternating;
* range (§1.7, §6.4): peak strength (a 5-sample sum) ``m = A d^B`` per receiver, A = 1557..3161
  (cm units), B = -1.89..-1.98; saturation at m ~ 2.85..2.92, i.e. below ~0.3..0.4 m;
  detector floor 0.03 per sample;
* noise (paper): 7.2 cm sigma at 61 cm on good readings (modelled as a relative, log-normal
  range error, so it grows with distance like the power law does), 18.6 cm with the
  standoff outliers (ranges > 90 cm at 61 cm).

Firmware directions here are degrees **clockwise** from forward, as the sensor reports them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.convert import power_law_cm_to_m

__all__ = [
    "SAMPLE_PERIOD_S",
    "SAMPLES_PER_HALF_SWEEP",
    "HALF_SWEEP_S",
    "SERVO_STEP_DEG",
    "DETECTOR_FLOOR",
    "PEAK_WINDOW",
    "MIN_PEAK_SEPARATION_DEG",
    "STANDOFF_ANGLES_DEG",
    "NATURAL_OUTLIER_RATE",
    "RADIO_LATENCY_S",
    "WHEEL_BASE_M",
    "RobotHardware",
    "draw_hardware",
    "sensor_directions_deg",
    "wrap_deg",
    "in_blind_spot",
    "noisy_magnitude",
    "detectable",
]

SAMPLE_PERIOD_S = 512.0 / 44117.647  #: one FFT result (both sensors), s (11.605 ms)
SAMPLES_PER_HALF_SWEEP = 90  #: servo positions per half-sweep
HALF_SWEEP_S = SAMPLES_PER_HALF_SWEEP * SAMPLE_PERIOD_S  #: 1.0445 s
SERVO_STEP_DEG = 2  #: servo step, deg
DETECTOR_FLOOR = 0.03  #: per-sample magnitude below which nothing is detected
PEAK_WINDOW = 5  #: samples summed into a peak's strength
MIN_PEAK_SEPARATION_DEG = 20.0  #: peaks of one bin closer than this merge (the larger wins)
STANDOFF_ANGLES_DEG = (45.0, 135.0, 225.0, 315.0)  #: nominal LED-board standoff directions on a robot, CCW deg
#: share of line-of-sight directions blocked by the 4 standoffs; calibrated so that the
#: noise_test scenario gives the paper's 18.6 cm (all readings) vs 7.2 cm (readings <= 90 cm).
NATURAL_OUTLIER_RATE = 0.08
RADIO_LATENCY_S = 0.010  #: sweep end -> target list at the host, s
WHEEL_BASE_M = 0.11  #: distance between the wheels, m
_A_CM_RANGE = (2200.0, 3300.0)  #: receiver power-law coefficient (cm units), log-uniform
_B_RANGE = (-1.98, -1.88)  #: receiver power-law exponent, uniform
_SAT_RANGE = (2.85, 2.92)  #: saturated peak strength
_TX_SPREAD = 0.05  #: 1-sigma log spread of beacon (transmitter) brightness
_NOMINAL_A_CM, _NOMINAL_B = 3160.9, -1.9322  #: Chassis 3/v1.2 fit, used when noise is off


def wrap_deg(a):
    """Wrap degrees to [-180, 180)."""
    return np.remainder(np.asarray(a, dtype=float) + 180.0, 360.0) - 180.0


def sensor_directions_deg(sample_index) -> tuple[np.ndarray, np.ndarray]:
    """Directions (deg, clockwise from forward) the two sensors face at sweep sample ``n``.

    Sample ``n`` counts from boot: half-sweep ``h = n // 90`` runs forward (servo pos 0, 2, ...,
    178) when ``h`` is even and backward (180, 178, ..., 2) when odd; sensor 0 faces
    ``pos - 90`` and sensor 1 ``pos + 90`` (§1.3). Accepts an int array; returns two arrays.
    """
    n = np.asarray(sample_index)
    j = n % SAMPLES_PER_HALF_SWEEP
    forward = (n // SAMPLES_PER_HALF_SWEEP) % 2 == 0
    pos = np.where(forward, SERVO_STEP_DEG * j, 180 - SERVO_STEP_DEG * j)
    return (pos - 90).astype(float), (pos + 90).astype(float)


@dataclass(frozen=True)
class RobotHardware:
    """True per-robot hardware parameters of N robots (arrays of shape (N,) unless noted)."""

    range_a: np.ndarray  #: true receiver coefficient, SI: m = a * d_m ** b
    range_b: np.ndarray  #: true receiver exponent
    host_range_a: np.ndarray  #: coefficient the host believes (range scale error folded in)
    range_scale: np.ndarray  #: host range / true range factor from the host's calibration error
    tx_gain: np.ndarray  #: beacon brightness factor (transmitter spread)
    saturation: np.ndarray  #: peak strength at which the receiver saturates
    standoff_deg: np.ndarray  #: (N, 4) standoff directions on each robot, CCW deg from its forward axis
    standoff_half_width_deg: float  #: half-width of each standoff's blind sector, deg
    self_direction_deg: np.ndarray  #: where a robot sees its own beacon, deg clockwise from forward
    wheel_scale: np.ndarray  #: (N, 2) true/commanded speed of the (left, right) wheel
    sweep_phase_s: np.ndarray  #: time of sweep sample 0 (boot) of each robot, s (<= 0)
    servo_lag_deg: np.ndarray  #: residual of the 8-degree servo lag compensation, deg (sign flips with sweep direction)

    @property
    def saturation_range_m(self) -> np.ndarray:
        """True distance below which each receiver saturates, m."""
        return (self.saturation / self.range_a) ** (1.0 / self.range_b)


def draw_hardware(
    n: int,
    noise: bool,
    outlier_rate: float | None,
    range_scale_error: float,
    wheel_scale_error: float,
    rng: np.random.Generator,
    servo_lag_error_deg: float = 0.0,
    range_scale_bias: float = 0.0,
) -> RobotHardware:
    """Draw the hardware of ``n`` robots. Without ``noise`` every robot is nominal and exact.

    Draw order is fixed, so the same generator state gives the same robots.
    """
    a_cm = np.exp(rng.uniform(*np.log(_A_CM_RANGE), n))
    b = rng.uniform(*_B_RANGE, n)
    tx = np.exp(rng.normal(0.0, _TX_SPREAD, n))
    sat = rng.uniform(*_SAT_RANGE, n)
    standoff = np.asarray(STANDOFF_ANGLES_DEG)[None, :] + rng.normal(0.0, 4.0, (n, 4))
    self_dir = rng.uniform(0.0, 360.0, n)
    scale = (1.0 + range_scale_bias) * (1.0 + rng.uniform(-1.0, 1.0, n) * range_scale_error)
    wheel = 1.0 + rng.uniform(-1.0, 1.0, (n, 2)) * wheel_scale_error
    phase = -rng.uniform(0.0, 2.0 * HALF_SWEEP_S, n)
    lag = rng.uniform(-1.0, 1.0, n) * servo_lag_error_deg if servo_lag_error_deg > 0 else np.zeros(n)
    if not noise:
        a_cm = np.full(n, _NOMINAL_A_CM)
        b = np.full(n, _NOMINAL_B)
        tx = np.ones(n)
    a = np.array([power_law_cm_to_m(float(x), float(y)) for x, y in zip(a_cm, b)])
    rate = NATURAL_OUTLIER_RATE if (outlier_rate is None and noise) else 0.0  # a set rate is not geometric
    return RobotHardware(
        range_a=a,
        range_b=b,
        host_range_a=a * scale ** (-b),
        range_scale=scale,
        tx_gain=tx,
        saturation=sat,
        standoff_deg=standoff,
        standoff_half_width_deg=rate * 360.0 / 4.0 / 2.0,
        self_direction_deg=self_dir,
        wheel_scale=wheel,
        sweep_phase_s=phase,
        servo_lag_deg=lag if noise else np.zeros(n),
    )


def in_blind_spot(hw: RobotHardware, target: np.ndarray, los_in_target_deg: np.ndarray) -> np.ndarray:
    """True where the line of sight leaves ``target`` through one of its standoffs' sectors.

    ``los_in_target_deg``: direction from each target towards the observer in the target's
    body frame, CCW deg; same shape as ``target`` (robot indices).
    """
    if hw.standoff_half_width_deg <= 0.0:
        return np.zeros(np.shape(target), dtype=bool)
    diff = wrap_deg(np.asarray(los_in_target_deg)[..., None] - hw.standoff_deg[target])
    return np.any(np.abs(diff) < hw.standoff_half_width_deg, axis=-1)


def noisy_magnitude(
    hw: RobotHardware,
    observer: int,
    target: np.ndarray,
    distance_m: np.ndarray,
    occluded: np.ndarray,
    sigma_range_rel: float,
    rng: np.random.Generator,
    keep_outliers: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Peak strengths an observer measures for targets at true ``distance_m`` (arrays (K,)).

    Log-normal noise of relative size ``sigma_range_rel`` on the implied range, the target's
    beacon brightness, a deep attenuation (x0.12..0.45: the range reads 1.5-3x too long) for
    occluded (standoff) lines of sight, then the receiver's saturation. An occluded peak may
    fall below the detector floor and be lost, unless ``keep_outliers`` (then it is held just
    above the floor). Returns ``(magnitude, saturated)``.
    """
    a, b = hw.range_a[observer], hw.range_b[observer]
    m = a * hw.tx_gain[target] * distance_m**b * np.exp(b * sigma_range_rel * rng.standard_normal(len(target)))
    atten = rng.uniform(0.12, 0.45, len(target))
    m = np.where(occluded, m * atten, m)
    if keep_outliers:
        m = np.where(occluded, np.maximum(m, 1.05 * PEAK_WINDOW * DETECTOR_FLOOR), m)
    sat_level = hw.saturation[observer]
    saturated = m >= sat_level
    m = np.where(saturated, sat_level * rng.uniform(0.985, 1.0, len(target)), m)
    return m, saturated


def detectable(magnitude: np.ndarray) -> np.ndarray:
    """Peaks strong enough to pass the detector floor (centre sample ~ 1/5 of the 5-sample sum)."""
    return np.asarray(magnitude) / PEAK_WINDOW > DETECTOR_FLOOR
