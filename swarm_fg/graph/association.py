"""Data association of detections whose beacon bin is shared by several robots (frequency reuse).

A detection with ``target is None`` and a ``bin`` could come from any robot on that bin
(``RunConfig.robots_on_bin``) other than the observer. Inside the estimator each candidate is
scored against the *predicted* relative position (the current estimates of the observer and the
candidate at the detection's time): a Mahalanobis distance ``d2`` on (range, bearing) with the
measurement sigmas inflated by the prediction's uncertainty. Candidate likelihoods
``exp(-d2 / 2)`` compete with a null hypothesis (outlier / a robot not yet estimated, likelihood
``exp(-gate / 2)``), giving each candidate's posterior probability; the best is the decision and
its probability the confidence:

* ``assigned``: the best passes the gate and its probability >= ``min_confidence``;
* ``mixture``: (``max_mixture`` mode) several candidates pass the gate: one max-mixture factor
  over them (at every linearization the best-fitting component is used, Olson & Agarwal 2013);
* ``ambiguous``: several pass, no mixture: dropped;
* ``rejected``: none passes the gate (an outlier, or a target not yet in the estimate);
* ``placed``: used to place a joining robot (max-mixture placement) and kept as its factor.

Detections wait (up to ``max_wait_s``) while their observer or one of their candidates is not in
the estimate yet (after that, a candidate not estimated counts as the null hypothesis); while a robot
is not placed, a detection whose only in-estimate candidate is one robot gives *placement
hypotheses* (used to place robots, never as factors; placement is robust and refuses ambiguous
fits). Pure numpy except :func:`max_mixture_factor`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial

import gtsam
import numpy as np

from ..core.events import Detection
from .factors import offset_range_bearing_error, robust_model
from .odometry import compose_delta
from .odometry import wrap as wrap_angle
from .placement import place_robot

__all__ = [
    "AmbiguousDetection",
    "Decision",
    "Associator",
    "score_candidates",
    "max_mixture_factor",
    "max_mixture_error",
    "place_with_alternatives",
]

_ZERO3 = np.zeros(3)
_ZERO2 = np.zeros(2)


@dataclass(frozen=True)
class AmbiguousDetection:
    """A detection of unknown identity: evaluation time ``t`` (s), ``observer`` id, the
    ``candidates`` (robot ids on its bin other than the observer) and the detection."""

    t: float
    observer: int
    candidates: tuple[int, ...]
    det: Detection


@dataclass(frozen=True)
class Decision:
    """What the associator decided: ``status`` ("assigned", "mixture", "ambiguous", "rejected",
    "unresolved"), the chosen ``target`` (assigned) or ``targets`` (mixture), ``confidence``
    (posterior probability of the best candidate, 0..1) and the candidates' probabilities."""

    item: AmbiguousDetection
    status: str
    target: int | None
    targets: tuple[int, ...]
    confidence: float
    probabilities: dict[int, float] = field(default_factory=dict)


def score_candidates(
    observer_pose: np.ndarray,
    candidate_positions: dict[int, np.ndarray | None],
    range_m: float,
    bearing_rad: float,
    sigma_range_m: float,
    sigma_bearing_rad: float,
    sigma_prediction_m: float,
    gate_chi2: float,
) -> tuple[dict[int, float], dict[int, float]]:
    """Mahalanobis distances ``d2`` and posterior probabilities of each candidate.

    ``observer_pose`` (3,) world pose at the detection time; ``candidate_positions``: id ->
    predicted world position (2,) or None (not estimated: scored as the null hypothesis);
    sigmas in m / rad; ``sigma_prediction_m`` the position uncertainty of a prediction.
    Probabilities are normalised together with one null hypothesis of likelihood exp(-gate/2).
    """
    c, s = math.cos(observer_pose[2]), math.sin(observer_pose[2])
    d2: dict[int, float] = {}
    like: dict[int, float] = {}
    null = math.exp(-0.5 * gate_chi2)
    for cid, q in candidate_positions.items():
        if q is None:
            d2[cid] = math.inf
            like[cid] = null  # could be anywhere: as likely as an outlier
            continue
        gx, gy = q[0] - observer_pose[0], q[1] - observer_pose[1]
        lx, ly = c * gx + s * gy, -s * gx + c * gy
        r_hat = math.hypot(lx, ly)
        b_hat = math.atan2(ly, lx)
        sr = math.hypot(sigma_range_m, sigma_prediction_m)
        sb = math.hypot(sigma_bearing_rad, sigma_prediction_m / max(r_hat, 0.1))
        v = ((range_m - r_hat) / sr) ** 2 + (wrap_angle(bearing_rad - b_hat) / sb) ** 2
        d2[cid] = v
        like[cid] = math.exp(-0.5 * v)
    total = null + sum(like.values())
    return d2, {cid: lk / total for cid, lk in like.items()}


class Associator:
    """Holds detections of ambiguous identity and decides them as the estimate grows.

    ``mode``: "gated" or "max_mixture"; ``gate_chi2``, ``min_confidence``: see the module doc;
    ``max_wait_s``: how long a detection waits for its observer to be estimated, s.
    """

    def __init__(
        self,
        mode: str,
        sigma_range_m: float,
        sigma_bearing_rad: float,
        gate_chi2: float = 13.8,
        min_confidence: float = 0.95,
        sigma_prediction_m: float = 0.1,
        max_wait_s: float = 10.0,
    ) -> None:
        self.mode = mode
        self.sigma_range_m = sigma_range_m
        self.sigma_bearing_rad = sigma_bearing_rad
        self.gate_chi2 = gate_chi2
        self.min_confidence = min_confidence
        self.sigma_prediction_m = sigma_prediction_m
        self.max_wait_s = max_wait_s
        self.pending: list[AmbiguousDetection] = []
        self.decisions: list[Decision] = []
        self.counts = {
            "ambiguous_total": 0,
            "assigned": 0,
            "placed": 0,
            "mixture": 0,
            "ambiguous": 0,
            "rejected": 0,
            "unresolved": 0,
        }
        self._confidence_sum = 0.0
        #: recent scans (observer -> arrival times, s) and ambiguous detections, for verification
        self.recent_scans: dict[int, list[float]] = {}
        self.recent: list[AmbiguousDetection] = []

    def add(self, item: AmbiguousDetection) -> None:
        """Queue one detection of unknown identity."""
        self.pending.append(item)
        self.recent.append(item)
        self.counts["ambiguous_total"] += 1

    def note_scan(self, observer: int, t: float) -> None:
        """Record that ``observer`` completed a sweep at ``t`` (s) (for negative evidence)."""
        self.recent_scans.setdefault(observer, []).append(t)

    def prune(self, t_min: float) -> None:
        """Forget scans and detections older than ``t_min`` (s)."""
        self.recent = [it for it in self.recent if it.t >= t_min]
        for o, ts in self.recent_scans.items():
            self.recent_scans[o] = [x for x in ts if x >= t_min]

    def verify(
        self,
        bin_index: int,
        pose_at: Callable[[float], np.ndarray],
        observers: Callable[[int, float], np.ndarray | None],
        others: Sequence[int] = (),
        sweep_s: float = 1.2,
        max_range_m: float = 0.8,
    ) -> tuple[int, int]:
        """Negative evidence for a robot on ``bin_index`` placed at ``pose_at(t)``: every other
        estimated observer that swept while closer than ``max_range_m`` should have seen that bin
        near the predicted place, and that detection must fit it better than the estimated robots
        ``others`` on the same bin. Returns (sweeps expected to see it, sweeps that did)."""
        expected = found = 0
        for o, times in self.recent_scans.items():
            for ts in times:
                po = observers(o, ts)
                if po is None:
                    continue
                pu = pose_at(ts)
                if math.hypot(pu[0] - po[0], pu[1] - po[1]) > max_range_m:
                    continue
                expected += 1
                for it in self.recent:
                    if it.observer != o or it.det.bin != bin_index or not (ts - sweep_s <= it.t <= ts):
                        continue
                    po_t, pu_t = observers(o, it.t), pose_at(it.t)
                    if po_t is None:
                        continue
                    cand = {-1: pu_t[:2]}
                    for c in others:
                        if c != o:
                            pc = observers(c, it.t)
                            if pc is not None:
                                cand[c] = pc[:2]
                    d2, _ = score_candidates(
                        po_t,
                        cand,
                        it.det.range_m,
                        it.det.bearing_rad,
                        self.sigma_range_m,
                        self.sigma_bearing_rad,
                        self.sigma_prediction_m,
                        self.gate_chi2,
                    )
                    if d2[-1] <= self.gate_chi2 and d2[-1] <= min(d2.values()):
                        found += 1
                        break
        return expected, found

    def hypotheses(self, is_known: Callable[[int, float], bool]) -> list[tuple[AmbiguousDetection, int]]:
        """Placement hypotheses: (item, candidate) for waiting detections with exactly one candidate
        in the estimate when the observer is not, or with exactly one candidate not in the estimate
        when the observer is (``is_known(robot, t)``)."""
        out = []
        for it in self.pending:
            known = [c for c in it.candidates if is_known(c, it.t)]
            if not is_known(it.observer, it.t):
                if len(known) == 1:
                    out.append((it, known[0]))
            else:
                unknown = [c for c in it.candidates if c not in known]
                if len(unknown) == 1 and not known:
                    out.append((it, unknown[0]))
        return out

    def resolve(self, now: float, pose_of: Callable[[int, float], np.ndarray | None]) -> list[Decision]:
        """Decide every waiting detection whose observer is estimated (``pose_of(robot, t)`` gives
        a robot's current world pose (3,) at ``t`` or None); returns the new decisions."""
        keep: list[AmbiguousDetection] = []
        out: list[Decision] = []
        for it in self.pending:
            obs_pose = pose_of(it.observer, it.t)
            if obs_pose is None:
                if now - it.t > self.max_wait_s:
                    out.append(Decision(it, "unresolved", None, (), 0.0))
                else:
                    keep.append(it)
                continue
            cand = {}
            for cid in it.candidates:
                p = pose_of(cid, it.t)
                cand[cid] = None if p is None else p[:2]
            if any(v is None for v in cand.values()) and now - it.t <= self.max_wait_s:
                keep.append(it)  # a candidate not estimated yet could be the one seen: wait for it
                continue
            d2, prob = score_candidates(
                obs_pose,
                cand,
                it.det.range_m,
                it.det.bearing_rad,
                self.sigma_range_m,
                self.sigma_bearing_rad,
                self.sigma_prediction_m,
                self.gate_chi2,
            )
            passing = [cid for cid in it.candidates if d2[cid] <= self.gate_chi2]
            best = max(it.candidates, key=lambda cid: prob[cid])
            conf = prob[best]
            if not passing:
                dec = Decision(it, "rejected", None, (), conf, prob)
            elif best in passing and conf >= self.min_confidence:
                dec = Decision(it, "assigned", best, (best,), conf, prob)
            elif self.mode == "max_mixture" and len(passing) >= 2:
                dec = Decision(it, "mixture", None, tuple(passing), conf, prob)
            else:
                dec = Decision(it, "ambiguous", None, tuple(passing), conf, prob)
            out.append(dec)
        self.pending = keep
        for dec in out:
            self.counts[dec.status] += 1
            if dec.status in ("assigned", "mixture"):
                self._confidence_sum += dec.confidence
        self.decisions.extend(out)
        return out

    def take(self, item: AmbiguousDetection, target: int, confidence: float) -> Decision:
        """Decide ``item`` as ``target`` because it placed a joining robot (status "placed")."""
        self.pending = [it for it in self.pending if it is not item]
        dec = Decision(item, "placed", target, (target,), confidence)
        self.counts["placed"] += 1
        self._confidence_sum += confidence
        self.decisions.append(dec)
        return dec

    def summary(self) -> dict:
        """Counts of decisions and the mean confidence of the detections used (JSON-able)."""
        used = self.counts["assigned"] + self.counts["mixture"] + self.counts["placed"]
        return {
            **self.counts,
            "waiting": len(self.pending),
            "mean_confidence": (self._confidence_sum / used) if used else None,
        }


# ---------------------------------------------------------------------------- max-mixture factor
def max_mixture_error(
    x_a: np.ndarray,
    targets: Sequence[np.ndarray],
    range_m: float,
    bearing_rad: float,
    sigma_range_m: float,
    sigma_bearing_rad: float,
    want_jacobians: bool = False,
):
    """The best-fitting component of a max-mixture of range/bearing hypotheses.

    ``x_a`` (3,) observer pose; ``targets`` the candidates' poses (3,). Returns (index of the
    component with the smallest whitened error, its error (2,), H_a (2x3), list of H_b (2x3 for
    the chosen one, zeros for the others))."""
    best = None
    for i, tb in enumerate(targets):
        e, _, _ = offset_range_bearing_error(x_a, tb, _ZERO3, _ZERO2, range_m, bearing_rad, False)
        w = (e[0] / sigma_range_m) ** 2 + (e[1] / sigma_bearing_rad) ** 2
        if best is None or w < best[0]:
            best = (w, i)
    i = best[1]
    e, h_a, h_b = offset_range_bearing_error(x_a, targets[i], _ZERO3, _ZERO2, range_m, bearing_rad, want_jacobians)
    if not want_jacobians:
        return i, e, None, None
    hbs = [h_b if j == i else np.zeros((2, 3)) for j in range(len(targets))]
    return i, e, h_a, hbs


def _mm(
    range_m: float,
    bearing_rad: float,
    sr: float,
    sb: float,
    this: gtsam.CustomFactor,
    values: gtsam.Values,
    jacobians: list | None,
) -> np.ndarray:
    keys = this.keys()
    pa = values.atPose2(keys[0])
    x_a = np.array([pa.x(), pa.y(), pa.theta()])
    tg = []
    for k in keys[1:]:
        p = values.atPose2(k)
        tg.append(np.array([p.x(), p.y(), p.theta()]))
    _, e, h_a, hbs = max_mixture_error(x_a, tg, range_m, bearing_rad, sr, sb, jacobians is not None)
    if jacobians is not None:
        jacobians[0] = h_a
        for j, h in enumerate(hbs):
            jacobians[j + 1] = h
    return e


def max_mixture_factor(
    observer_key: int,
    target_keys: Sequence[int],
    range_m: float,
    bearing_rad: float,
    sigma_range_m: float,
    sigma_bearing_rad: float,
    kernel: str,
    k: float,
) -> gtsam.NonlinearFactor:
    """One detection that is one of several robots: a factor on the observer's pose and every
    candidate's pose whose error is that of the best-fitting candidate (max-mixture)."""
    model = robust_model(gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_range_m, sigma_bearing_rad])), kernel, k)
    func = partial(_mm, float(range_m), float(bearing_rad), float(sigma_range_m), float(sigma_bearing_rad))
    return gtsam.CustomFactor(model, [observer_key, *target_keys], func)


# ---------------------------------------------------------------------------- placement with alternatives
def _obs_d2(pose: np.ndarray, o) -> float:
    """Whitened squared (range, bearing) residual of PlacementObservation ``o`` for the placed
    robot at reference pose ``pose`` (3,)."""

    p = compose_delta(pose, o.offset)
    if o.kind == "seen_by":
        obs, q = o.known, p
    else:
        obs, q = p, o.known
    c, s = math.cos(obs[2]), math.sin(obs[2])
    gx, gy = q[0] - obs[0], q[1] - obs[1]
    lx, ly = c * gx + s * gy, -s * gx + c * gy
    er = (math.hypot(lx, ly) - o.range_m) / o.sigma_range_m
    eb = wrap_angle(math.atan2(ly, lx) - o.bearing_rad) / o.sigma_bearing_rad
    return er * er + eb * eb


def place_with_alternatives(
    groups: Sequence[Sequence],
    huber_k: float,
    max_sigma_m: float,
    max_sigma_rad: float,
    min_observations: int,
    gate_chi2: float = 13.8,
    rounds: int = 4,
    min_inlier_share: float = 0.8,
):
    """Place a joining robot when some detections have several possible identities.

    ``groups``: per detection the alternative :class:`~swarm_fg.graph.placement.PlacementObservation`
    s (one per candidate identity; one alternative = identified). Starting from a robust placement
    with every alternative, each group is re-assigned to its best-fitting alternative and the
    robot placed again with the chosen ones (``rounds`` times: an EM-like max-mixture). Returns
    (PlacementResult, chosen index per group or -1 for a group that fits no alternative, the
    posterior probability of each chosen alternative against the others and an outlier). The
    result is ``ok`` only if placement accepts it and at least ``min_inlier_share`` of the groups
    fit an alternative within the gate.
    """
    from dataclasses import replace as _replace

    flat = [o for g in groups for o in g]
    res = place_robot(flat, huber_k, max_sigma_m, max_sigma_rad, min_observations)
    chosen = [-1] * len(groups)
    conf = [0.0] * len(groups)
    null = math.exp(-0.5 * gate_chi2)
    for _ in range(rounds):
        if not np.all(np.isfinite(res.pose)):
            break
        new = []
        for gi, g in enumerate(groups):
            d2 = [_obs_d2(res.pose, o) for o in g]
            j = int(np.argmin(d2))
            new.append(j if d2[j] <= gate_chi2 else -1)
            like = np.exp(-0.5 * np.asarray(d2))
            conf[gi] = float(like[j] / (null + like.sum()))
        sel = [g[j] for g, j in zip(groups, new) if j >= 0]
        if len(sel) < min_observations:
            chosen = new
            break
        res2 = place_robot(sel, huber_k, max_sigma_m, max_sigma_rad, min_observations)
        stable = new == chosen
        chosen, res = new, res2
        if stable:
            break
    inliers = sum(1 for j in chosen if j >= 0)
    if res.ok and inliers < max(min_observations, min_inlier_share * len(groups)):
        res = _replace(res, ok=False, reason=f"only {inliers} of {len(groups)} detections fit")
    return res, chosen, conf
