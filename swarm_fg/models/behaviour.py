"""The robots' on-board attraction/repulsion behaviour, emulating the original firmware.

This reproduces ``processTargets`` + ``calcMovement`` of the 2018 firmware (hardware reference
§1.17), in the firmware's own units, so that the simulator's ``flock`` scenario makes the same
decisions a real robot would make from the same target list:

* a target is ``(distance_cm, direction_deg)``, direction **clockwise** from forward (firmware
  convention), as the robot measured it — outliers, saturated and self-detections included
  (the firmware checks neither bins nor identities);
* targets with distance 0 (empty slot) or ``>= 1.5 * target_separation_cm`` are ignored;
* the result is the ``(right, left)`` wheel command in firmware speed units, after the
  firmware's clipping (linear to +-400, angular to +-300) and C ``int`` truncation;
* arithmetic is single precision (``float`` on the Teensy), emulated with numpy float32, so
  truncation at integer boundaries matches the robot (e.g. a pure forward force of -30 gives
  exactly -300, where double precision would give -299).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["BehaviourConstants", "attraction_repulsion", "MAX_LINEAR_UNITS", "MAX_ANGULAR_UNITS"]

#: Clip of the linear speed command in auto mode (firmware speed units).
MAX_LINEAR_UNITS = 400
#: Clip of the angular speed command in auto mode (firmware speed units).
MAX_ANGULAR_UNITS = 300
_DEG_TO_RAD_FIRMWARE = 0.01745  # the firmware's literal, not math.radians
_HALF_PI_FIRMWARE = 1.5708  # literal used for the force bearing


@dataclass(frozen=True)
class BehaviourConstants:
    """The behaviour's EEPROM constants (defaults = the firmware's EEPROM defaults, §1.10)."""

    target_separation_cm: float = 25.0  #: desired spacing to each neighbour, cm
    attraction: float = 1.0  #: force per cm beyond the separation (AttractionConst)
    repulsion: float = 2.0  #: force per cm inside the separation (RepulsionConst)
    angular_velocity_const: float = 50.0  #: speed units per radian of force bearing
    linear_velocity_const: float = 10.0  #: speed units per unit of force


def _trunc_clip(value: float, limit: int) -> int:
    v = int(value)  # C float -> int conversion truncates toward zero
    return max(-limit, min(limit, v))


def attraction_repulsion(
    targets: Sequence[tuple[float, float]], consts: BehaviourConstants = BehaviourConstants()
) -> tuple[int, int]:
    """Wheel command the firmware computes from one target list.

    ``targets``: sequence of ``(distance_cm, direction_deg)`` with the direction clockwise from
    the robot's forward axis (firmware convention). Returns ``(right, left)`` in firmware speed
    units (positive = forward). A positive force bearing (force to the right) gives
    ``left > right``, i.e. a right turn; a force behind the robot (> 90 deg off) makes it back up
    instead of turning around. No net force stops the robot: ``(0, 0)``.
    """
    f32 = np.float32
    s = f32(consts.target_separation_cm)
    f_fwd = f32(0.0)
    f_side = f32(0.0)  # to the right (clockwise positive)
    for distance_cm, direction_deg in targets:
        d = f32(distance_cm)
        if d == 0 or d >= f32(1.5) * s:
            continue
        f = (d - s) * f32(consts.attraction if d > s else consts.repulsion)
        a = f32(direction_deg) * f32(_DEG_TO_RAD_FIRMWARE)
        f_fwd = f32(f_fwd + f * np.cos(a))
        f_side = f32(f_side + f * np.sin(a))
    if f_fwd == 0 and f_side == 0:
        return 0, 0
    angle = f32(_HALF_PI_FIRMWARE - np.arctan2(f_fwd, f_side))
    magnitude = f32(np.hypot(f_fwd, f_side))
    while angle > math.pi / 2:
        angle = f32(angle - math.pi)
        magnitude = -magnitude
    while angle < -math.pi / 2:
        angle = f32(angle + math.pi)
        magnitude = -magnitude
    angular = _trunc_clip(float(f32(consts.angular_velocity_const) * angle), MAX_ANGULAR_UNITS)
    linear = _trunc_clip(float(f32(consts.linear_velocity_const) * magnitude * np.cos(angle)), MAX_LINEAR_UNITS)
    return linear - angular, linear + angular
