"""Which robots one round of range/bearing observations pins down, and their rigid bodies.

The model. Robot ``n`` seeing robot ``m`` at range/bearing measures the position of m's centre
in n's frame: ``p_m = p_n + R(theta_n) d'_nm``. It says nothing about m's heading. As a
mechanism, every robot is a rigid body (3 dof) and every observation n -> m is a **pin joint**
between body n and body m at m's centre (2 constraints). The paper's count
``2 sum |M_n| >= 3N - 3`` counts these constraints; it is necessary, not sufficient. Rigidity:

* **exact merges** (closed form, unique): a mutual pair (n sees m and m sees n) pins the two
  bodies at two distinct points, so their relative pose is fixed:
  ``theta_m - theta_n = b_nm - b_mn + pi``. Two bodies joined by pins at two or more distinct
  points are rigid too (the relative pose is the 2-D Kabsch fit of the shared pin points).
  :func:`rigid_bodies` applies both rules until nothing changes.
* what is left is a **body-and-pin framework** of K bodies, each remaining pair joined at one
  point at most. Its infinitesimal motions are the null space of the pin rigidity matrix
  (rows ``v_a + omega_a J q - v_b - omega_b J q = 0`` per pin at world point q, twists about
  the world origin), which is the measurement Jacobian written per body.
  :func:`analyse_pins` computes it at a configuration and groups the bodies that move together
  in every motion; the group of the gauge robot (or the largest, see there) is the determined
  part. A robot whose centre moves with that group although its body does not is
  "position only" (seen, but seeing nobody determined: its heading is free).

Worth knowing: two rigid clusters joined by one one-way detection are **not** rigid, bearings
included: the observed cluster can rotate about the observed robot's centre without changing any
measurement (the observer's bearing fixes where the target is, not which way it faces). A
one-way cycle of three robots (A->B->C->A) is rigid infinitesimally but has two mirror
solutions; :mod:`swarm_fg.init.direct` detects that by multiple starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree

from ..core.convert import wrap_angle
from ..metrics.alignment import align_se2
from .se2 import compose, inverse, transform_points
from .types import ObservationArrays

__all__ = ["BodyDecomposition", "PinAnalysis", "rigid_bodies", "analyse_pins", "pin_rigidity_matrix", "paper_count_ok"]


@dataclass(frozen=True)
class BodyDecomposition:
    """Robots grouped into rigid bodies with their poses in the body frame."""

    label: np.ndarray  #: (N,) int, body index 0..K-1 of each robot
    local: np.ndarray  #: (N, 3) robot pose (x_m, y_m, theta_rad) in its body's frame
    n_bodies: int  #: K


@dataclass(frozen=True)
class PinAnalysis:
    """Result of the pin-rigidity analysis at one configuration."""

    pinned: np.ndarray  #: (N,) bool, full pose determined relative to the main group
    position_only: np.ndarray  #: (N,) bool, position determined, heading free
    main_bodies: tuple[int, ...]  #: body indices of the determined group
    null_dim: int  #: dimension of the framework's motion space (3 = rigid)


def paper_count_ok(n_robots: int, n_distinct_pairs: int) -> bool:
    """The paper's necessary count ``2 * sum |M_n| >= 3N - 3`` (|M_n|: distinct robots n sees)."""
    return 2 * n_distinct_pairs >= 3 * n_robots - 3


def _pair_means(n: int, obs: ObservationArrays) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Distinct ordered pairs (i, j), their median range (m) and circular-mean bearing (rad)."""
    key = obs.observer * n + obs.target
    order = np.lexsort((obs.range_m, key))
    k_sorted, r_sorted = key[order], obs.range_m[order]
    start = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]])
    cnt = np.diff(np.r_[start, k_sorted.size])
    uniq = k_sorted[start]
    r = 0.5 * (r_sorted[start + (cnt - 1) // 2] + r_sorted[start + cnt // 2])
    inv = np.searchsorted(uniq, key)
    c = np.bincount(inv, weights=np.cos(obs.bearing_rad), minlength=uniq.size)
    s = np.bincount(inv, weights=np.sin(obs.bearing_rad), minlength=uniq.size)
    return uniq // n, uniq % n, r, np.arctan2(s, c)


#: Two views of one pair whose ranges differ by more than this fraction of the shorter one
#: disagree; the shorter is kept (a blocked line of sight makes a range too long, never too short).
_RANGE_DISAGREEMENT = 0.4


def rigid_bodies(n: int, obs: ObservationArrays) -> BodyDecomposition:
    """Merge robots into rigid bodies by the exact rules (mutual pairs, >= 2 distinct pins).

    Robot poses in each body frame come in closed form: a minimum spanning tree (by range:
    short ranges are the most accurate and the least likely to be blind-spot outliers) of the
    mutual pairs, composed from its root, then 2-D Kabsch fits for pin merges. Repeated
    observations of a pair are combined by median range and mean bearing. For noise-free
    observations the poses are exact.
    """
    label = np.arange(n)
    local = np.zeros((n, 3))
    if len(obs) == 0 or n == 1:
        return BodyDecomposition(label, local, n)
    pi_, pj_, pr, pb = _pair_means(n, obs)
    key = pi_ * n + pj_
    rev = pj_ * n + pi_
    pos = np.searchsorted(key, rev)
    pos = np.minimum(pos, key.size - 1)
    mutual = (key[pos] == rev) & (pi_ < pj_)
    if mutual.any():
        a, b = pi_[mutual], pj_[mutual]
        r_ab, b_ab = pr[mutual], pb[mutual]
        r_ba, b_ba = pr[pos[mutual]], pb[pos[mutual]]
        dth = wrap_angle(b_ab - b_ba + np.pi)
        z_ab = np.column_stack((r_ab * np.cos(b_ab), r_ab * np.sin(b_ab)))
        z_ba = np.column_stack((r_ba * np.cos(b_ba), r_ba * np.sin(b_ba)))
        # b's position in a's frame, averaged from both views: z_ab and -R(dth) z_ba
        c, s = np.cos(dth), np.sin(dth)
        from_b = -np.column_stack((c * z_ba[:, 0] - s * z_ba[:, 1], s * z_ba[:, 0] + c * z_ba[:, 1]))
        t = 0.5 * (z_ab + from_b)
        disagree = np.abs(r_ab - r_ba) > _RANGE_DISAGREEMENT * np.minimum(r_ab, r_ba)
        t[disagree] = np.where((r_ab < r_ba)[disagree, None], z_ab[disagree], from_b[disagree])
        rel = np.column_stack((t, dth))  # pose of b in a's frame, per mutual pair
        pair_index = np.full((n, n), -1, dtype=np.int64)
        pair_index[a, b] = np.arange(a.size)
        w = csr_matrix((np.minimum(r_ab, r_ba) + 1e-9, (a, b)), shape=(n, n))
        tree = minimum_spanning_tree(w)
        tree = tree + tree.T
        n_comp, comp = connected_components(tree, directed=False)
        for cidx in range(n_comp):
            members = np.flatnonzero(comp == cidx)
            if members.size < 2:
                continue
            root = int(members[0])
            order, pred = breadth_first_order(tree, root, directed=False, return_predecessors=True)
            for node in order[1:]:
                node = int(node)
                p = int(pred[node])
                edge = rel[pair_index[p, node]] if p < node else inverse(rel[pair_index[node, p]])
                local[node] = compose(local[p], edge)
                label[node] = root
    label = _compact(label)
    label, local = _merge_by_pins(n, obs, label, local)
    label = _compact(label)
    return BodyDecomposition(label, local, int(label.max()) + 1)


def _compact(label: np.ndarray) -> np.ndarray:
    """Relabel bodies 0..K-1 in order of their first robot."""
    _, first, inv = np.unique(label, return_index=True, return_inverse=True)
    order = np.argsort(np.argsort(first))
    return order[inv]


def _pin_points(obs: ObservationArrays, local: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For observations in ``mask``: the pin point in the observer's body frame and in the target's."""
    oi, oj = obs.observer[mask], obs.target[mask]
    z = obs.local_xy[mask]
    in_observer_body = transform_points(local[oi], z)
    in_target_body = local[oj, :2]
    return in_observer_body, in_target_body


def _merge_by_pins(
    n: int, obs: ObservationArrays, label: np.ndarray, local: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Merge body pairs joined by pins at >= 2 distinct target robots until none is left."""
    label = label.copy()
    local = local.copy()
    scale = max(float(np.max(obs.range_m)), 1e-12)
    while True:
        la, lb = label[obs.observer], label[obs.target]
        cross = la != lb
        if not cross.any():
            break
        lo, hi = np.minimum(la, lb)[cross], np.maximum(la, lb)[cross]
        tgt = obs.target[cross]
        trip = np.unique(np.column_stack((lo, hi, tgt)), axis=0)
        pair_key = trip[:, 0] * n + trip[:, 1]
        keys, counts = np.unique(pair_key, return_counts=True)
        cand = keys[counts >= 2]
        if cand.size == 0:
            break
        used: set[int] = set()
        merged = False
        for k in cand:
            a, b = int(k // n), int(k % n)
            if a in used or b in used:
                continue
            m_ab = (label[obs.observer] == a) & (label[obs.target] == b)
            m_ba = (label[obs.observer] == b) & (label[obs.target] == a)
            p_obs_ab, p_tgt_ab = _pin_points(obs, local, m_ab)  # in a's frame, in b's frame
            p_obs_ba, p_tgt_ba = _pin_points(obs, local, m_ba)  # in b's frame, in a's frame
            pts_a = np.vstack((p_obs_ab, p_tgt_ba))
            pts_b = np.vstack((p_tgt_ab, p_obs_ba))
            spread = np.max(np.linalg.norm(pts_b - pts_b.mean(axis=0), axis=1))
            if spread < 1e-9 * scale:
                continue  # the pins coincide: not a rigid joint
            angle, t = align_se2(pts_b, pts_a)
            t_ab = np.array([t[0], t[1], angle])
            members = label == b
            local[members] = compose(t_ab, local[members])
            label[members] = a
            used.update((a, b))
            merged = True
        if not merged:
            break
    return label, local


def _normalising_frame(label: np.ndarray, world_xy: np.ndarray, obs: ObservationArrays) -> tuple[np.ndarray, float]:
    """Centroid (2,) and RMS radius (m) of the pin points between bodies (scale for O(1) entries)."""
    cross = label[obs.observer] != label[obs.target]
    pts = world_xy[np.unique(obs.target[cross])] if cross.any() else world_xy
    centre = pts.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((pts - centre) ** 2, axis=1))))
    return centre, (spread if spread > 0 else 1.0)


def pin_rigidity_matrix(label: np.ndarray, world_xy: np.ndarray, obs: ObservationArrays, n_bodies: int) -> np.ndarray:
    """Dense pin rigidity matrix (2P, 3K) of the body framework at world positions (N, 2).

    One 2-row block per distinct (observer body, target body, target robot) pin between
    different bodies; columns are body twists (v_x, v_y, omega) about the centroid, with
    positions scaled to unit RMS radius so the entries are O(1).
    """
    la, lb = label[obs.observer], label[obs.target]
    cross = la != lb
    if not cross.any():
        return np.zeros((0, 3 * n_bodies))
    trip = np.unique(np.column_stack((la[cross], lb[cross], obs.target[cross])), axis=0)
    centre, spread = _normalising_frame(label, world_xy, obs)
    q = (world_xy[trip[:, 2]] - centre) / spread
    p = trip.shape[0]
    mat = np.zeros((2 * p, 3 * n_bodies))
    rows = np.arange(p)
    for sign, body in ((1.0, trip[:, 0]), (-1.0, trip[:, 1])):
        mat[2 * rows, 3 * body] = sign
        mat[2 * rows + 1, 3 * body + 1] = sign
        mat[2 * rows, 3 * body + 2] = -sign * q[:, 1]
        mat[2 * rows + 1, 3 * body + 2] = sign * q[:, 0]
    return mat


def analyse_pins(
    decomp: BodyDecomposition,
    world_xy: np.ndarray,
    obs: ObservationArrays,
    first_index: int = 0,
    rank_tol: float = 1e-8,
    motion_tol: float = 1e-6,
) -> PinAnalysis:
    """Find the determined group of bodies at world positions ``world_xy`` (N, 2), m.

    Bodies that move identically in every null-space motion of the pin rigidity matrix form
    groups; the main group is the one of robot ``first_index`` unless that group holds one
    robot only and a larger group exists (then the largest; ties -> the earliest robot).
    ``rank_tol`` is the singular-value threshold relative to the largest one.
    """
    n = decomp.label.size
    k_bodies = decomp.n_bodies
    if k_bodies == 1:
        return PinAnalysis(np.ones(n, bool), np.zeros(n, bool), (0,), 3)
    mat = pin_rigidity_matrix(decomp.label, world_xy, obs, k_bodies)
    if mat.shape[0] == 0:
        null = np.eye(3 * k_bodies)
    else:
        if mat.shape[0] < mat.shape[1]:
            mat = np.vstack((mat, np.zeros((mat.shape[1] - mat.shape[0], mat.shape[1]))))
        _, sv, vt = np.linalg.svd(mat, full_matrices=False)
        rank = int(np.sum(sv > rank_tol * sv[0])) if sv.size else 0
        null = vt[rank:].T
    blocks = null.reshape(k_bodies, 3, -1)
    group = -np.ones(k_bodies, dtype=int)
    n_groups = 0
    for b in range(k_bodies):
        if group[b] >= 0:
            continue
        diff = np.linalg.norm((blocks - blocks[b]).reshape(k_bodies, -1), axis=1)
        group[(diff < motion_tol) & (group < 0)] = n_groups
        n_groups += 1
    robots_per_group = np.bincount(group[decomp.label], minlength=n_groups)
    g_first = int(group[decomp.label[first_index]])
    main = g_first
    if robots_per_group[g_first] == 1 and robots_per_group.max() > 1:
        best = robots_per_group.max()
        # earliest robot among the largest groups
        for r in range(n):
            if robots_per_group[group[decomp.label[r]]] == best:
                main = int(group[decomp.label[r]])
                break
    main_bodies = tuple(int(b) for b in np.flatnonzero(group == main))
    pinned = np.isin(decomp.label, main_bodies)
    # position only: the robot's centre moves with the main group although its body does not
    ref = blocks[main_bodies[0]]  # (3, k)
    centre, spread = _normalising_frame(decomp.label, world_xy, obs)
    q = (world_xy - centre) / spread
    position_only = np.zeros(n, bool)
    for r in np.flatnonzero(~pinned):
        blk = blocks[decomp.label[r]] - ref
        vel = blk[:2] + np.outer(np.array([-q[r, 1], q[r, 0]]), blk[2])
        position_only[r] = bool(np.linalg.norm(vel) < motion_tol) and bool(np.isin(r, obs.target))
    return PinAnalysis(pinned, position_only, main_bodies, int(null.shape[1]))
