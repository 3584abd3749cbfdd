"""The paper's direct-estimation cases (its Fig. 6/7: a noise free, b noisy, c too short a range)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_fg.core.errors import InputError
from swarm_fg.init import direct_estimate
from swarm_fg.init.cases import PAPER_CASES, paper_case
from swarm_fg.init.rigidity import paper_count_ok
from swarm_fg.metrics.alignment import aligned_position_errors


def _errors(res, case) -> tuple[np.ndarray, np.ndarray]:
    ids = [r for r in case.robot_ids if r in res.poses]
    est = np.array([res.poses[r] for r in ids])
    truth = case.true_poses[[case.robot_ids.index(r) for r in ids]]
    return aligned_position_errors(est, truth)


def test_case_a_twenty_robots_all_visible_noise_free_is_exact() -> None:
    case = paper_case("paper_a_noise_free")
    assert len(case.robot_ids) == 20 and len(case.observations) == 20 * 19
    res = direct_estimate(case.robot_ids, case.observations)
    pos, head = _errors(res, case)
    assert res.status == "ok" and pos.max() < 1e-9 and head.max() < 1e-9


def test_case_b_noisy_half_field_range_is_within_robot_size() -> None:
    case = paper_case("paper_b_noisy")
    assert case.expected_free == () and math.isclose(case.sigma_bearing_rad, math.radians(6.0))
    res = direct_estimate(case.robot_ids, case.observations, sigma_range_m=case.sigma_range_m, sigma_bearing_rad=case.sigma_bearing_rad)
    pos, _ = _errors(res, case)
    assert res.status == "ok" and len(res.poses) == 20
    # the paper: "on the order of the robot size" (~0.11 m); measured 0.031..0.039 m over case seeds 7, 1-4
    assert pos.mean() < 0.055
    assert pos.mean() > 0.02  # noise really is there


def test_case_c_short_range_is_reported_under_determined_with_the_free_robots() -> None:
    case = paper_case("paper_c_short_range")
    assert case.expected_status == "under_determined" and case.expected_free
    res = direct_estimate(case.robot_ids, case.observations)
    assert res.status == "under_determined"
    assert set(res.unconstrained) == set(case.expected_free)
    pos, _ = _errors(res, case)
    assert pos.max() < 1e-9  # what it does report is right
    pairs = len({(o.observer, o.target) for o in case.observations})
    assert paper_count_ok(20, pairs)  # the paper's necessary count is met, yet ...
    assert "holds but the measurements are not rigid" in res.message


def test_unknown_case_name() -> None:
    assert PAPER_CASES == ("paper_a_noise_free", "paper_b_noisy", "paper_c_short_range")
    with pytest.raises(InputError):
        paper_case("fig9")
