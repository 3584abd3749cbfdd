"""Direct estimation: every robot's pose from one round of relative range/bearing observations.

No initial state is needed. The method ("fg"):

1. **Closed form per rigid body** (:func:`swarm_fg.init.rigidity.rigid_bodies`): mutual pairs
   give full relative poses (``theta_m - theta_n = b_nm - b_mn + pi``), chained along a
   minimum spanning tree; bodies sharing two or more pin points are fitted together by 2-D
   Kabsch. Noise free, this is already the exact answer.
2. **Quotient solve** when several bodies remain (joined by single pins): least squares over the
   body poses from several starts (bodies placed along a spanning tree of pins with random
   rotations). Distinct solutions that fit equally well (chi-square difference < 4) mean the
   configuration is only locally rigid: those robots are reported, not guessed.
3. **Rigidity check** at the solution (:func:`swarm_fg.init.rigidity.analyse_pins`): the null
   space of the pin rigidity matrix says which robots are pinned to the gauge robot, which
   only by position, and which are free.
4. **Refinement**: weighted nonlinear least squares (:mod:`swarm_fg.init.lm`, analytic
   sparse Jacobian, Cauchy loss by default) over the determined robots, gauge robot fixed.
   Each residual is the local-frame displacement error ``R(theta_n)^T (p_m - p_n) - d'_nm`` rotated into the
   measurement ray and whitened by ``sigma_range_m`` along it and ``range * sigma_bearing_rad``
   across it (the linearised range/bearing noise; smooth, no angle wrapping).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from ..core.blas import single_thread_blas
from ..core.convert import wrap_angle
from ..core.errors import InputError
from .lm import LOSSES, levenberg_marquardt
from .paper import paper_estimate
from .rigidity import BodyDecomposition, analyse_pins, paper_count_ok, rigid_bodies
from .se2 import compose, inverse, transform_points
from .types import DirectResult, ObservationArrays, RelObservation, observation_arrays

__all__ = ["direct_estimate", "DEFAULT_SIGMA_RANGE_M", "DEFAULT_SIGMA_BEARING_RAD"]

log = logging.getLogger(__name__)

#: Paper's sigma_dist (15 cm) and sigma_angle (0.15 rad), used to weight the fit.
DEFAULT_SIGMA_RANGE_M = 0.15
DEFAULT_SIGMA_BEARING_RAD = 0.15
#: Ranges below this are treated as this for the cross-ray weight (avoids infinite weights), m.
_MIN_WEIGHT_RANGE_M = 0.05
#: Solutions whose chi-square is within this of the best are indistinguishable (cost = chi2 / 2).
_EQUAL_COST = 2.0


def direct_estimate(
    robot_ids: Sequence[int],
    observations: Sequence[RelObservation],
    method: str = "fg",
    *,
    sigma_range_m: float = DEFAULT_SIGMA_RANGE_M,
    sigma_bearing_rad: float = DEFAULT_SIGMA_BEARING_RAD,
    loss: str = "cauchy",
    n_starts: int = 8,
    seed: int = 0,
) -> DirectResult:
    """Estimate all robots' world poses (x_m, y_m, theta_rad) from relative observations.

    ``observations`` are range (m) / bearing (rad, CCW, observer frame) from observer to
    target; self-detections and ids not in ``robot_ids`` are dropped and counted. The gauge is
    the first robot id at (0, 0, 0) (or, if that robot is not determined, the first one that
    is; see ``DirectResult.gauge_robot``). ``method="paper"`` runs the paper's SLSQP objective
    from the all-zero start instead (:func:`swarm_fg.init.paper.paper_estimate`).
    ``sigma_*`` weight the fit; ``loss`` is "cauchy" (default: redescending, so blind-spot
    ranges that are far too long stop pulling), "huber" or "linear" (plain least squares);
    ``n_starts`` random starts (seeded by ``seed``) are tried when several rigid bodies are
    joined only by single pins.
    """
    if method == "paper":
        return paper_estimate(robot_ids, observations)
    if method != "fg":
        raise InputError(f"unknown direct-estimation method {method!r}; use 'fg' or 'paper'")
    if sigma_range_m <= 0 or sigma_bearing_rad <= 0:
        raise InputError("sigma_range_m and sigma_bearing_rad must be positive")
    if loss not in LOSSES:
        raise InputError(f"unknown loss {loss!r}; use one of {', '.join(LOSSES)}")
    t0 = time.perf_counter()
    with single_thread_blas():
        return _direct_fg(robot_ids, observations, sigma_range_m, sigma_bearing_rad, loss, n_starts, seed, t0)


def _direct_fg(
    robot_ids: Sequence[int],
    observations: Sequence[RelObservation],
    sigma_range_m: float,
    sigma_bearing_rad: float,
    loss: str,
    n_starts: int,
    seed: int,
    t0: float,
) -> DirectResult:
    obs = observation_arrays(robot_ids, observations)
    ids = obs.ids
    n = len(ids)
    weights = _weights(obs, sigma_range_m, sigma_bearing_rad)
    decomp = rigid_bodies(n, obs)
    rng = np.random.default_rng(seed)
    solutions = _solve_quotient(decomp, obs, weights, n_starts, rng, loss)
    world = solutions[0][1]
    analysis = analyse_pins(decomp, world[:, :2], obs, first_index=0)
    pinned = analysis.pinned.copy()
    position_only = analysis.position_only.copy()

    gauge = int(np.flatnonzero(pinned)[0]) if pinned.any() else 0
    pinned[gauge] = True
    ambiguous_idx = _ambiguous_robots(solutions, pinned, gauge, sigma_range_m, sigma_bearing_rad)
    ambiguous = ambiguous_idx.size > 0
    if ambiguous:
        pinned[ambiguous_idx] = False
        position_only[ambiguous_idx] = False
        pinned[gauge] = True

    status, msg_fail = "ok", ""
    try:
        world = _refine(world, obs, weights, pinned, position_only, gauge, loss)
    except (ValueError, np.linalg.LinAlgError) as exc:  # pragma: no cover - defensive
        status, msg_fail = "failed", f"the least-squares refinement failed: {exc}"
    if not np.all(np.isfinite(world[pinned | position_only])):
        status, msg_fail = "failed", "the least-squares refinement produced non-finite poses"
    world = compose(inverse(world[gauge]), world)
    use = pinned[obs.observer] & (pinned | position_only)[obs.target]
    rms = _residual_rms(world, obs, use)

    free = tuple(ids[i] for i in range(n) if not pinned[i])
    if status == "ok" and free:
        status = "under_determined"
    msg = msg_fail or _message(obs, n, pinned, position_only, ambiguous_idx, gauge, analysis.null_dim)
    log.debug("direct estimate: %s (%d robots, %d observations)", msg, n, len(obs))
    return DirectResult(
        status=status,
        poses={ids[i]: world[i].copy() for i in range(n) if pinned[i]},
        unconstrained=free,
        residual_rms=rms,
        runtime_s=time.perf_counter() - t0,
        message=msg,
        position_only={ids[i]: world[i, :2].copy() for i in range(n) if position_only[i]},
        gauge_robot=ids[gauge],
        method="fg",
        n_observations=len(obs),
        n_self_detections=obs.n_self,
        ambiguous=ambiguous,
    )


def _message(
    obs: ObservationArrays,
    n: int,
    pinned: np.ndarray,
    position_only: np.ndarray,
    ambiguous_idx: np.ndarray,
    gauge: int,
    null_dim: int,
) -> str:
    ids = obs.ids
    keys = np.sort(obs.observer * n + obs.target)
    pairs = int(np.count_nonzero(keys[1:] != keys[:-1]) + 1) if len(obs) else 0
    count = f"the paper's count 2*sum|M_n| = {2 * pairs} vs 3N-3 = {3 * n - 3}"
    parts: list[str] = []
    if pinned.all():
        parts.append(f"all {n} robots determined ({len(obs)} observations)")
    else:
        free = [ids[i] for i in range(n) if not pinned[i]]
        parts.append(f"{len(free)} of {n} robots not determined: {free}")
        pos = [ids[i] for i in range(n) if position_only[i]]
        if pos:
            parts.append(f"position only (heading free): {pos}")
        if ambiguous_idx.size:
            parts.append(f"ambiguous (several configurations fit equally well): {[ids[i] for i in ambiguous_idx]}")
        if not paper_count_ok(n, pairs):
            parts.append(f"{count} fails")
        elif null_dim > 3:
            parts.append(f"{count} holds but the measurements are not rigid")
        else:
            parts.append(f"{count} holds; the measurements are rigid locally but not globally unique")
        if null_dim > 3:
            parts.append(f"{null_dim - 3} free degrees of freedom")
    if gauge != 0:
        parts.append(f"gauge robot {ids[gauge]} (robot {ids[0]} is not determined)")
    if obs.n_self:
        parts.append(f"{obs.n_self} self-detections dropped")
    if obs.n_unknown:
        parts.append(f"{obs.n_unknown} observations of unknown ids dropped")
    if obs.n_invalid:
        parts.append(f"{obs.n_invalid} invalid observations dropped")
    return "; ".join(parts)


def _weights(obs: ObservationArrays, sigma_range_m: float, sigma_bearing_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Whitening weights along (1/sigma_r) and across (1/(r sigma_b)) each measurement ray."""
    wa = np.full(len(obs), 1.0 / sigma_range_m)
    wp = 1.0 / (sigma_bearing_rad * np.maximum(obs.range_m, _MIN_WEIGHT_RANGE_M))
    return wa, wp


def _residuals_and_jacobian(
    world: np.ndarray, obs: ObservationArrays, weights: tuple[np.ndarray, np.ndarray], use: np.ndarray, jac: bool = True
) -> tuple[np.ndarray, csr_matrix | None]:
    """Whitened residuals (2M',) of the observations in ``use`` and their Jacobian (2M', 3N) w.r.t. world poses."""
    oi, oj = obs.observer[use], obs.target[use]
    r, b = obs.range_m[use], obs.bearing_rad[use]
    wa, wp = weights[0][use], weights[1][use]
    dx = world[oj, 0] - world[oi, 0]
    dy = world[oj, 1] - world[oi, 1]
    th = world[oi, 2]
    c, s = np.cos(th), np.sin(th)
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    cb, sb = np.cos(b), np.sin(b)
    along = cb * lx + sb * ly - r
    perp = -sb * lx + cb * ly
    res = np.empty(2 * oi.size)
    res[0::2] = wa * along
    res[1::2] = wp * perp
    if not jac:
        return res, None
    m = oi.size
    phi = th + b
    cp, sp = np.cos(phi), np.sin(phi)
    ra, rp = 2 * np.arange(m), 2 * np.arange(m) + 1
    rows = np.concatenate([ra, ra, ra, ra, ra, rp, rp, rp, rp, rp])
    cols = np.concatenate(
        [3 * oj, 3 * oj + 1, 3 * oi, 3 * oi + 1, 3 * oi + 2, 3 * oj, 3 * oj + 1, 3 * oi, 3 * oi + 1, 3 * oi + 2]
    )
    vals = np.concatenate(
        [wa * cp, wa * sp, -wa * cp, -wa * sp, wa * perp, -wp * sp, wp * cp, wp * sp, -wp * cp, -wp * (along + r)]
    )
    n3 = world.shape[0] * 3
    return res, csr_matrix((vals, (rows, cols)), shape=(2 * m, n3))


def _residual_rms(world: np.ndarray, obs: ObservationArrays, use: np.ndarray) -> float:
    """RMS of the unweighted local-frame displacement residual, m."""
    if not use.any():
        return 0.0
    ones = (np.ones(len(obs)), np.ones(len(obs)))
    res, _ = _residuals_and_jacobian(world, obs, ones, use, jac=False)
    return float(np.sqrt(np.sum(res**2) / use.sum()))


def _refine(
    world: np.ndarray,
    obs: ObservationArrays,
    weights: tuple[np.ndarray, np.ndarray],
    pinned: np.ndarray,
    position_only: np.ndarray,
    gauge: int,
    loss: str,
) -> np.ndarray:
    """Least-squares refinement of pinned (x, y, theta) and position-only (x, y) robots, gauge fixed."""
    world = world.copy()
    use = pinned[obs.observer] & (pinned | position_only)[obs.target]
    if not use.any():
        return world
    n = world.shape[0]
    free = np.zeros((n, 3), bool)
    free[pinned] = True
    free[position_only, :2] = True
    free[gauge] = False
    cols = np.flatnonzero(free.reshape(-1))
    if cols.size == 0:
        return world
    base = world.reshape(-1).copy()

    def unpack(x: np.ndarray) -> np.ndarray:
        full = base.copy()
        full[cols] = x
        return full.reshape(n, 3)

    def fun_jac(x: np.ndarray, want_jac: bool) -> tuple[np.ndarray, csr_matrix | None]:
        res, j = _residuals_and_jacobian(unpack(x), obs, weights, use, jac=want_jac)
        return res, (j[:, cols] if j is not None else None)

    x, _, _ = levenberg_marquardt(fun_jac, base[cols], loss=loss)
    return unpack(x)


def _body_graph(decomp: BodyDecomposition, obs: ObservationArrays) -> csr_matrix:
    la, lb = decomp.label[obs.observer], decomp.label[obs.target]
    cross = la != lb
    k = decomp.n_bodies
    g = csr_matrix((np.ones(int(cross.sum())), (la[cross], lb[cross])), shape=(k, k))
    return g + g.T


def _place_bodies(decomp: BodyDecomposition, obs: ObservationArrays, angles: np.ndarray) -> np.ndarray:
    """Body poses (K, 3): roots at identity, others rotated by ``angles`` and translated to meet one pin."""
    k = decomp.n_bodies
    graph = _body_graph(decomp, obs)
    n_comp, comp = connected_components(graph, directed=False)
    bodies = np.zeros((k, 3))
    la, lb = decomp.label[obs.observer], decomp.label[obs.target]
    z = obs.local_xy
    for cidx in range(n_comp):
        members = np.flatnonzero(comp == cidx)
        root = int(members[0])
        if members.size < 2:
            continue
        order, pred = breadth_first_order(graph, root, directed=False, return_predecessors=True)
        for child in order[1:]:
            child = int(child)
            parent = int(pred[child])
            bodies[child, 2] = angles[child]
            hit = np.flatnonzero((la == parent) & (lb == child))
            if hit.size:
                e = int(hit[0])
                obs_world = compose(bodies[parent], decomp.local[obs.observer[e]])
                q = transform_points(obs_world, z[e])
                q_child = decomp.local[obs.target[e], :2]
            else:
                e = int(np.flatnonzero((la == child) & (lb == parent))[0])
                q = transform_points(bodies[parent], decomp.local[obs.target[e], :2])
                q_child = transform_points(decomp.local[obs.observer[e]], z[e])
            rotated = transform_points(np.array([0.0, 0.0, angles[child]]), q_child)
            bodies[child, :2] = q - rotated
    return bodies


def _solve_quotient(
    decomp: BodyDecomposition,
    obs: ObservationArrays,
    weights: tuple[np.ndarray, np.ndarray],
    n_starts: int,
    rng: np.random.Generator,
    loss: str,
) -> list[tuple[float, np.ndarray]]:
    """World poses (N, 3) from body poses; with several bodies, the sorted (cost, world) of each start."""
    k = decomp.n_bodies
    if k == 1:
        return [(0.0, decomp.local.copy())]
    la, lb = decomp.label[obs.observer], decomp.label[obs.target]
    use = la != lb
    n = decomp.label.size
    graph = _body_graph(decomp, obs)
    _, comp = connected_components(graph, directed=False)
    roots = {int(np.flatnonzero(comp == c)[0]) for c in np.unique(comp)}
    linked = np.zeros(k, bool)
    linked[la[use]] = True
    linked[lb[use]] = True
    free_bodies = np.array([b for b in range(k) if linked[b] and b not in roots], dtype=int)

    def world_of(bodies: np.ndarray) -> np.ndarray:
        return compose(bodies[decomp.label], decomp.local)

    if free_bodies.size == 0 or not use.any():
        return [(0.0, world_of(np.zeros((k, 3))))]
    cols = np.concatenate([3 * free_bodies, 3 * free_bodies + 1, 3 * free_bodies + 2])
    cols = np.sort(cols)

    def unpack(x: np.ndarray, template: np.ndarray) -> np.ndarray:
        full = template.reshape(-1).copy()
        full[cols] = x
        return full.reshape(k, 3)

    def chain(bodies: np.ndarray) -> csr_matrix:
        """d world (3N) / d bodies (3K): rigid motion of each robot with its body."""
        world = world_of(bodies)
        b = decomp.label
        r = np.arange(n)
        rows = np.concatenate([3 * r, 3 * r + 1, 3 * r, 3 * r + 1, 3 * r + 2])
        cc = np.concatenate([3 * b, 3 * b + 1, 3 * b + 2, 3 * b + 2, 3 * b + 2])
        vals = np.concatenate(
            [np.ones(n), np.ones(n), -(world[:, 1] - bodies[b, 1]), world[:, 0] - bodies[b, 0], np.ones(n)]
        )
        return csr_matrix((vals, (rows, cc)), shape=(3 * n, 3 * k))

    out: list[tuple[float, np.ndarray]] = []
    for s in range(max(1, n_starts) + 1):
        angles = np.zeros(k) if s == 0 else rng.uniform(-np.pi, np.pi, k)
        start = _place_bodies(decomp, obs, angles)

        def fun_jac(x: np.ndarray, want_jac: bool, start: np.ndarray = start) -> tuple[np.ndarray, csr_matrix | None]:
            bodies = unpack(x, start)
            res, j = _residuals_and_jacobian(world_of(bodies), obs, weights, use, jac=want_jac)
            return res, ((j @ chain(bodies))[:, cols] if j is not None else None)

        x, cost, _ = levenberg_marquardt(fun_jac, start.reshape(-1)[cols], loss=loss)
        out.append((cost, world_of(unpack(x, start))))
    out.sort(key=lambda cw: cw[0])
    return out


def _ambiguous_robots(
    solutions: list[tuple[float, np.ndarray]],
    pinned: np.ndarray,
    gauge: int,
    sigma_range_m: float,
    sigma_bearing_rad: float,
) -> np.ndarray:
    """Pinned robots whose pose differs between equally good solutions (indices).

    Differs: position by more than sigma_range/2 or heading by more than sigma_bearing/2.

    Each solution is first moved so that the gauge robot's pose matches the best solution's.
    """
    if len(solutions) < 2 or pinned.sum() < 2:
        return np.zeros(0, dtype=int)
    best_cost, best = solutions[0]
    idx = np.flatnonzero(pinned)
    tol = 0.5 * sigma_range_m
    differ = np.zeros(best.shape[0], bool)
    for cost, world in solutions[1:]:
        if cost > best_cost + _EQUAL_COST:
            break
        moved = compose(compose(best[gauge], inverse(world[gauge])), world[idx])
        dist = np.linalg.norm(moved[:, :2] - best[idx, :2], axis=1)
        turn = np.abs(wrap_angle(moved[:, 2] - best[idx, 2]))
        differ[idx[(dist > tol) | (turn > 0.5 * sigma_bearing_rad)]] = True
    return np.flatnonzero(differ)
