"""The one place where firmware units become SI units (and back, for encoding commands).

Firmware conventions (see ``shared/reference/swarm-thesis-hardware-and-software.md`` §1.7,
§1.8, §1.16):

* ranges in centimetres; directions in integer degrees, **clockwise** positive from forward;
* wheel speeds in "speed units" ``s``: the stepper period is ``1024 // |s|`` ticks and STEP
  toggles ``ceil(1024 / period)`` times per 1024 ticks, so the effective speed is quantised to
  ``ceil(1024 / (1024 // |s|))`` (§1.16); ``|s| > 1024`` gives period 0, which silently stops
  the motor; 0.04 cm/s of wheel speed per effective unit;
* the range power law ``magnitude = A_cm * d_cm ** B``; the firmware stores ``A`` and ``1/B``.

Inside swarm_fg: metres, radians counter-clockwise positive wrapped to (-pi, pi], m/s, and
the power law ``magnitude = A * d_m ** B`` with ``d`` in metres.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "WHEEL_SPEED_MPS_PER_UNIT",
    "FIRMWARE_MAX_SPEED_UNITS",
    "wrap_angle",
    "cm_to_m",
    "m_to_cm",
    "firmware_direction_to_bearing",
    "bearing_to_firmware_direction",
    "effective_speed_units",
    "speed_units_to_wheel_mps",
    "wheel_speeds_to_twist",
    "twist_to_wheel_speeds",
    "power_law_cm_to_m",
    "power_law_m_to_cm",
    "magnitude_to_range_m",
    "range_to_magnitude",
    "WHEEL_M_PER_STEP",
    "steps_to_wheel_m",
    "step_rate_to_wheel_mps",
    "wheel_mps_to_step_rate",
]

#: Wheel surface speed per effective speed unit: 0.2 px/s at 5 px/cm (Controller/node.py).
WHEEL_SPEED_MPS_PER_UNIT = 0.0004
#: Largest |speed| the stepper driver honours; above it the period is 0 and the motor stops.
FIRMWARE_MAX_SPEED_UNITS = 1024
#: Wheel travel per stepper step, m. The step ISR runs every 300 us and toggles STEP when its
#: 0..1023 counter is a multiple of ``period = 1024 // |s|``: ``eff = ceil(1024 / period)``
#: toggles per 1024 ticks (307.2 ms), two per step, so ``steps/s = eff / 0.6144``, i.e.
#: 0.0004 m/s * 0.6144 s = 0.24576 mm per step.
WHEEL_M_PER_STEP = WHEEL_SPEED_MPS_PER_UNIT * 0.6144


def wrap_angle(angle_rad):
    """Wrap angle(s) in radians to (-pi, pi]. Accepts a float or a numpy array."""
    wrapped = np.remainder(np.asarray(angle_rad, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    wrapped = np.where(wrapped <= -math.pi, wrapped + 2.0 * math.pi, wrapped)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def cm_to_m(value_cm):
    """Centimetres to metres."""
    return value_cm * 0.01


def m_to_cm(value_m):
    """Metres to centimetres."""
    return value_m * 100.0


def firmware_direction_to_bearing(direction_deg):
    """Firmware target direction (degrees, clockwise from forward) -> bearing (rad, CCW, wrapped)."""
    return wrap_angle(-np.deg2rad(direction_deg))


def bearing_to_firmware_direction(bearing_rad) -> int:
    """Bearing (rad, CCW) -> firmware direction (integer degrees in [0, 360), clockwise)."""
    return int(round(math.degrees(-float(bearing_rad)))) % 360


def effective_speed_units(speed_units: int) -> float:
    """Stepper speed actually executed for commanded ``speed_units`` (signed, firmware units).

    The firmware sets ``period = 1024 / |s|`` (integer division) and toggles the STEP pin when
    its 0..1023 tick counter is a multiple of the period: ``ceil(1024 / period)`` toggles per
    1024 ticks, so the effective speed is ``sign(s) * ceil(1024 / period)`` (the 2018
    controller's model, ``1024 / period``, is 0.3-1.6 % slow at everyday speeds; the v2
    firmware's reported rates count toggles the same way). ``s == 0`` and ``|s| > 1024``
    (period 0) both stop the wheel.
    """
    s = int(speed_units)
    if s == 0 or abs(s) > FIRMWARE_MAX_SPEED_UNITS:
        return 0.0
    period = FIRMWARE_MAX_SPEED_UNITS // abs(s)
    return math.copysign(float(-(-FIRMWARE_MAX_SPEED_UNITS // period)), s)


def speed_units_to_wheel_mps(speed_units: int) -> float:
    """Commanded wheel speed (firmware units, positive = forward) -> executed wheel speed in m/s."""
    return effective_speed_units(speed_units) * WHEEL_SPEED_MPS_PER_UNIT


def wheel_speeds_to_twist(v_left_mps: float, v_right_mps: float, wheel_base_m: float) -> tuple[float, float]:
    """Wheel surface speeds (m/s) -> body twist ``(v_mps, omega_radps)``, omega CCW positive."""
    return 0.5 * (v_left_mps + v_right_mps), (v_right_mps - v_left_mps) / wheel_base_m


def twist_to_wheel_speeds(v_mps: float, omega_radps: float, wheel_base_m: float) -> tuple[float, float]:
    """Body twist -> wheel surface speeds ``(v_left_mps, v_right_mps)``."""
    half = 0.5 * omega_radps * wheel_base_m
    return v_mps - half, v_mps + half


def power_law_cm_to_m(a_cm: float, b: float) -> float:
    """Convert the power-law coefficient A from ``m = A d_cm^B`` to ``m = A' d_m^B``."""
    return a_cm * 100.0**b


def power_law_m_to_cm(a_m: float, b: float) -> float:
    """Inverse of :func:`power_law_cm_to_m`."""
    return a_m * 100.0 ** (-b)


def magnitude_to_range_m(magnitude, a: float, b: float):
    """Invert ``magnitude = a * d_m ** b`` (b < 0) to a range in metres; 0 magnitude -> nan."""
    m = np.asarray(magnitude, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(m > 0, (m / a) ** (1.0 / b), np.nan)
    return float(d) if np.ndim(d) == 0 else d


def range_to_magnitude(range_m, a: float, b: float):
    """Power law ``magnitude = a * range_m ** b`` (no saturation; see models.sensor for that)."""
    r = np.asarray(range_m, dtype=float)
    m = a * r**b
    return float(m) if np.ndim(m) == 0 else m


def steps_to_wheel_m(steps, m_per_step: float = WHEEL_M_PER_STEP):
    """Executed stepper steps (signed, positive = forward) -> wheel travel in metres."""
    return steps * m_per_step


def step_rate_to_wheel_mps(steps_per_s: float, m_per_step: float = WHEEL_M_PER_STEP) -> float:
    """Executed step rate (steps/s, signed, positive = forward) -> wheel surface speed, m/s."""
    return steps_per_s * m_per_step


def wheel_mps_to_step_rate(v_mps: float, m_per_step: float = WHEEL_M_PER_STEP) -> float:
    """Wheel surface speed (m/s) -> step rate (steps/s); inverse of :func:`step_rate_to_wheel_mps`."""
    return v_mps / m_per_step
