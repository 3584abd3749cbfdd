"""Direct-estimation test cases: random swarms, an independent rigidity oracle, the paper's cases.

* :func:`random_poses` / :func:`observe`: a swarm scattered in a square field and what its
  sensors report (range-limited, optionally noisy, optionally missing detections per direction).
* :func:`reference_free_robots`: an **independent** rigidity oracle for tests and benchmarks — the
  dense measurement Jacobian of all 3N pose variables at the true poses, its null space, and the
  robots that do not move rigidly with the gauge robot in it (no body merging involved).
* :func:`random_rigid_cases`: seeded random configurations that the oracle calls rigid.
* :func:`paper_case`: the paper's direct-estimation figure (its Fig. 6/7, ``fig:min_all``):
  (a) 20 robots, all visible, noise free; (b) range noise, 6-degree bearing noise, sensing
  range half the field; (c) a sensing range too short, where the original gave a wrong
  answer. The field size and range noise are not stated in the paper; the values here are
  ours and written in each case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.blas import single_thread_blas
from ..core.convert import wrap_angle
from ..core.errors import InputError
from .types import RelObservation

__all__ = [
    "DirectCase",
    "PAPER_CASES",
    "random_poses",
    "observe",
    "reference_free_robots",
    "random_rigid_case",
    "random_rigid_cases",
    "paper_case",
]


@dataclass(frozen=True)
class DirectCase:
    """A swarm, its true poses and one round of observations, with what to expect."""

    name: str
    description: str
    robot_ids: tuple[int, ...]
    true_poses: np.ndarray  #: (N, 3) world (x_m, y_m, theta_rad)
    observations: tuple[RelObservation, ...]
    field_m: float  #: side of the square field, m
    sensing_range_m: float  #: detections only closer than this, m (inf = all visible)
    sigma_range_m: float = 0.0  #: range noise 1-sigma, m
    sigma_bearing_rad: float = 0.0  #: bearing noise 1-sigma, rad
    expected_status: str = "ok"  #: "ok" or "under_determined"
    expected_free: tuple[int, ...] = ()  #: robots the oracle says are not determined


def random_poses(rng: np.random.Generator, n: int, field_m: float) -> np.ndarray:
    """(n, 3) poses: positions uniform in [0, field_m)^2, headings uniform in (-pi, pi]."""
    xy = rng.uniform(0.0, field_m, size=(n, 2))
    th = wrap_angle(rng.uniform(-math.pi, math.pi, size=n))
    return np.column_stack((xy, th))


def observe(
    poses: np.ndarray,
    robot_ids: tuple[int, ...],
    sensing_range_m: float = math.inf,
    rng: np.random.Generator | None = None,
    sigma_range_m: float = 0.0,
    sigma_bearing_rad: float = 0.0,
    p_miss: float = 0.0,
) -> tuple[RelObservation, ...]:
    """Every robot's view of every other robot closer than ``sensing_range_m``.

    Gaussian noise on range (m) and bearing (rad) and a per-direction miss probability need
    ``rng``. Noise-free ranges are exact; noisy ones are kept positive.
    """
    n = poses.shape[0]
    needs_rng = sigma_range_m > 0 or sigma_bearing_rad > 0 or p_miss > 0
    if needs_rng and rng is None:
        raise InputError("observe() needs an rng for noise or misses")
    out: list[RelObservation] = []
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            dx, dy = poses[j, 0] - poses[i, 0], poses[j, 1] - poses[i, 1]
            r = math.hypot(dx, dy)
            if r >= sensing_range_m:
                continue
            if p_miss > 0 and rng.random() < p_miss:  # type: ignore[union-attr]
                continue
            b = math.atan2(dy, dx) - poses[i, 2]
            if sigma_range_m > 0:
                r = max(r + rng.normal(0.0, sigma_range_m), 1e-3)  # type: ignore[union-attr]
            if sigma_bearing_rad > 0:
                b += rng.normal(0.0, sigma_bearing_rad)  # type: ignore[union-attr]
            out.append(RelObservation(robot_ids[i], robot_ids[j], r, wrap_angle(b)))
    return tuple(out)


def reference_free_robots(
    poses: np.ndarray, robot_ids: tuple[int, ...], observations: tuple[RelObservation, ...], gauge: int | None = None
) -> tuple[int, ...]:
    """Robots not infinitesimally pinned to ``gauge`` (default: the first id), by the full Jacobian.

    The measurement ``R(theta_n)^T (p_m - p_n)`` is differentiated w.r.t. all 3N pose
    variables at ``poses`` (N, 3); a robot is free when some null-space motion moves it
    differently from the gauge robot's rigid motion (tolerance 1e-6 on orthonormal vectors).
    """
    n = len(robot_ids)
    index = {r: i for i, r in enumerate(robot_ids)}
    g = index[robot_ids[0] if gauge is None else gauge]
    rows = []
    scale = max(float(np.ptp(poses[:, :2])) if n > 1 else 1.0, 1e-9)
    p = poses.copy()
    p[:, :2] = (p[:, :2] - p[:, :2].mean(axis=0)) / scale
    for ob in observations:
        if ob.observer == ob.target or ob.observer not in index or ob.target not in index:
            continue
        i, j = index[ob.observer], index[ob.target]
        c, s = math.cos(p[i, 2]), math.sin(p[i, 2])
        rt = np.array([[c, s], [-s, c]])
        d = p[j, :2] - p[i, :2]
        block = np.zeros((2, 3 * n))
        block[:, 3 * j : 3 * j + 2] = rt
        block[:, 3 * i : 3 * i + 2] = -rt
        block[:, 3 * i + 2] = np.array([[0.0, 1.0], [-1.0, 0.0]]) @ rt @ d
        rows.append(block)
    if not rows:
        return tuple(r for k, r in enumerate(robot_ids) if k != g)
    jac = np.vstack(rows)
    if jac.shape[0] < jac.shape[1]:
        jac = np.vstack((jac, np.zeros((jac.shape[1] - jac.shape[0], jac.shape[1]))))
    with single_thread_blas():
        _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    null = vt[int(np.sum(sv > 1e-8 * sv[0])) :].T  # (3N, k)
    # plane twist (v_x, v_y, omega) that moves each robot as in the null vector
    x, y = p[:, 0], p[:, 1]
    tw = np.empty((n, 3, null.shape[1]))
    tw[:, 0] = null[0::3] + null[2::3] * y[:, None]
    tw[:, 1] = null[1::3] - null[2::3] * x[:, None]
    tw[:, 2] = null[2::3]
    diff = np.linalg.norm((tw - tw[g]).reshape(n, -1), axis=1)
    return tuple(robot_ids[k] for k in range(n) if diff[k] > 1e-6)


def random_rigid_case(
    rng: np.random.Generator,
    n: int,
    sensing_range_m: float = 1.0,
    mean_degree: float = 6.0,
    p_miss: float = 0.1,
    max_tries: int = 1000,
) -> DirectCase:
    """A noise-free random configuration of ``n`` robots the oracle calls rigid.

    The field is sized for about ``mean_degree`` neighbours within ``sensing_range_m``;
    each direction of each pair in range is missed with probability ``p_miss`` (so some
    detections are one-way). Draws until rigid.
    """
    field = math.sqrt(n * math.pi * sensing_range_m**2 / mean_degree)
    ids = tuple(range(1, n + 1))
    for _ in range(max_tries):
        poses = random_poses(rng, n, field)
        obs = observe(poses, ids, sensing_range_m, rng, p_miss=p_miss)
        if len({ob.observer for ob in obs}) < n:
            continue  # a robot that sees nobody has a free heading: not rigid, skip the SVD
        if not reference_free_robots(poses, ids, obs):
            return DirectCase(
                name=f"random_{n}",
                description=f"{n} robots in a {field:.2f} m field, range {sensing_range_m} m, p_miss {p_miss}, noise free",
                robot_ids=ids,
                true_poses=poses,
                observations=obs,
                field_m=field,
                sensing_range_m=sensing_range_m,
            )
    raise InputError(f"no rigid configuration of {n} robots found in {max_tries} draws")


def random_rigid_cases(count: int, seed: int = 0, n_min: int = 5, n_max: int = 50, **kwargs: float) -> list[DirectCase]:
    """``count`` seeded random rigid cases with robot counts uniform in [n_min, n_max]."""
    rng = np.random.default_rng(seed)
    sizes = rng.integers(n_min, n_max + 1, size=count)
    return [random_rigid_case(rng, int(k), **kwargs) for k in sizes]


#: Names of the paper's direct-estimation cases (Fig. 6/7 a, b, c).
PAPER_CASES = ("paper_a_noise_free", "paper_b_noisy", "paper_c_short_range")

_PAPER_FIELD_M = 5.0
_PAPER_N = 20


def paper_case(name: str, seed: int = 7) -> DirectCase:
    """One of :data:`PAPER_CASES`: 20 robots in a 5 m x 5 m field (our choice; the paper gives no size).

    * ``paper_a_noise_free``: all robots see all others, no noise (paper: error effectively zero).
    * ``paper_b_noisy``: range noise 0.10 m (our choice for the paper's unstated "blue circle"),
      bearing noise 6 degrees, sensing range 2.5 m = half the field (paper: error on the
      order of the robot size).
    * ``paper_c_short_range``: sensing range 1.2 m, no noise: the paper's count still holds
      (72 >= 57) but the measurements no longer determine the swarm (paper: a wrong answer);
      the expected free robots come from :func:`reference_free_robots`.
    """
    rng = np.random.default_rng(seed)
    ids = tuple(range(1, _PAPER_N + 1))
    poses = random_poses(rng, _PAPER_N, _PAPER_FIELD_M)
    if name == "paper_a_noise_free":
        obs = observe(poses, ids)
        return DirectCase(name, "20 robots, all visible, noise free", ids, poses, obs, _PAPER_FIELD_M, math.inf)
    if name == "paper_b_noisy":
        sr, sb = 0.10, math.radians(6.0)
        obs = observe(poses, ids, _PAPER_FIELD_M / 2, rng, sigma_range_m=sr, sigma_bearing_rad=sb)
        return DirectCase(
            name,
            "20 robots, range noise 0.10 m, bearing noise 6 deg, sensing range half the field (2.5 m)",
            ids,
            poses,
            obs,
            _PAPER_FIELD_M,
            _PAPER_FIELD_M / 2,
            sigma_range_m=sr,
            sigma_bearing_rad=sb,
            expected_free=reference_free_robots(poses, ids, observe(poses, ids, _PAPER_FIELD_M / 2)),
        )
    if name == "paper_c_short_range":
        rng_m = 1.2
        obs = observe(poses, ids, rng_m)
        free = reference_free_robots(poses, ids, obs)
        return DirectCase(
            name,
            "20 robots, sensing range 1.2 m, noise free: the count holds, the adjacencies do not determine the swarm",
            ids,
            poses,
            obs,
            _PAPER_FIELD_M,
            rng_m,
            expected_status="under_determined" if free else "ok",
            expected_free=free,
        )
    raise InputError(f"unknown paper case {name!r}; choose from {', '.join(PAPER_CASES)}")
