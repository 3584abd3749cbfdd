"""The firmware's attraction/repulsion behaviour (hardware reference §1.17), hand-computed cases."""

from __future__ import annotations

import math

import pytest

from swarm_fg.models.behaviour import MAX_ANGULAR_UNITS, MAX_LINEAR_UNITS, BehaviourConstants, attraction_repulsion

DEFAULT = BehaviourConstants()


def test_defaults_are_the_eeprom_defaults():
    assert (DEFAULT.target_separation_cm, DEFAULT.attraction, DEFAULT.repulsion,
            DEFAULT.angular_velocity_const, DEFAULT.linear_velocity_const) == (25, 1.0, 2.0, 50, 10)


@pytest.mark.parametrize(
    "targets, consts, expected",
    [
        # ahead, too close: F = (10-25)*2 = -30 -> force bearing folds to 0, drive back at 10*30
        ([(10.0, 0.0)], DEFAULT, (-300, -300)),
        # to the right, too far: F = +10 at 90 deg -> angular int(50*1.5705) = 78, linear int(100*cos) = 0;
        # a force to the right turns right: left wheel faster
        ([(35.0, 90.0)], DEFAULT, (-78, 78)),
        # behind, too far: F = +5 at 180 deg -> folds to ~0 with the force negated: back up,
        # int(-49.99..) = -49 (C truncation toward zero)
        ([(30.0, 180.0)], DEFAULT, (-49, -49)),
        # front-right, too close: F = -10 at 45 deg -> bearing 0.7853 after the fold, |F| -10:
        # angular int(39.27) = 39, linear int(-70.70) = -70 -> (R, L) = (-109, -31)
        ([(20.0, 45.0)], DEFAULT, (-109, -31)),
        # beyond 1.5 * separation (37.5 cm): ignored -> no force -> stop
        ([(40.0, 0.0)], DEFAULT, (0, 0)),
        # an empty slot (distance 0) is ignored
        ([(0.0, 10.0)], DEFAULT, (0, 0)),
        ([], DEFAULT, (0, 0)),
    ],
)
def test_hand_computed_cases(targets, consts, expected):
    assert attraction_repulsion(targets, consts) == expected


def test_linear_speed_is_clipped_to_400():
    consts = BehaviourConstants(linear_velocity_const=100.0)
    # F = 12 ahead -> 1200 units -> clipped
    assert attraction_repulsion([(37.0, 0.0)], consts) == (MAX_LINEAR_UNITS, MAX_LINEAR_UNITS)


def test_angular_speed_is_clipped_to_300():
    consts = BehaviourConstants(angular_velocity_const=500.0)
    # force to the right: 500 * 1.5705 = 785 -> 300; linear int(10 * 11 * 0.0003) = 0
    assert attraction_repulsion([(36.0, 90.0)], consts) == (-MAX_ANGULAR_UNITS, MAX_ANGULAR_UNITS)


def test_mirror_symmetry_left_right():
    # a target on the left mirrors one on the right: wheels swap. -60 deg is exact; 300 deg
    # (what the firmware reports) differs by its 0.01745 rad/deg literal: at most 1 unit
    r, l = attraction_repulsion([(33.0, 60.0)])
    assert attraction_repulsion([(33.0, -60.0)]) == (l, r)
    r2, l2 = attraction_repulsion([(33.0, 300.0)])
    assert abs(r2 - l) <= 1 and abs(l2 - r) <= 1
    assert l > r  # attraction to the right turns right


def test_forces_add_over_targets():
    # two equal attractions at +-30 deg: sideways parts cancel, forward parts add to 2*8*cos(30 deg)
    r, l = attraction_repulsion([(33.0, 30.0), (33.0, 330.0)])
    assert r == l == int(10 * 2 * 8 * math.cos(math.radians(30)))
