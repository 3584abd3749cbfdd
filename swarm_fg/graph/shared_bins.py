"""Detections of shared beacon bins (frequency reuse, ``association`` not "given") in the graph
builder: queueing a detection whose identity is one of several robots, placing joining robots
from such detections (max-mixture placement) and turning decided ones into factors. The
association itself (gating, scoring, decisions) is :mod:`swarm_fg.graph.association`."""

from __future__ import annotations

import logging
import math

import numpy as np

from ..core.events import Detection, RunConfig, Scan
from .increment import GraphIncrement
from .joining import Joining, WaitingDetection
from .keyframes import AuxiliaryPoses
from .odometry import compose_delta
from .placement import PlacementObservation
from .settings import AssociationSettings, DetectionSettings, NoiseSettings, PlacementSettings
from .state import GraphState

__all__ = ["SharedBins"]

log = logging.getLogger(__name__)


class SharedBins:
    """The builder's side of frequency-reuse data association (see the module doc)."""

    def __init__(
        self,
        config: RunConfig,
        association: AssociationSettings,
        noise: NoiseSettings,
        placement: PlacementSettings,
        detections: DetectionSettings,
        state: GraphState,
        joining: Joining,
        aux: AuxiliaryPoses,
    ) -> None:
        from .association import Associator

        self.config = config
        self.settings = association
        self.noise = noise
        self.placement = placement
        self.per_detection = detections.timing == "per_detection"
        self.state = state
        self.joining = joining
        self.aux = aux
        self.associator = Associator(
            association.mode,
            noise.sigma_range_m,
            noise.sigma_bearing_rad,
            association.association_gate_chi2,
            association.association_min_confidence,
            max_wait_s=placement.placement_window_s,
        )

    def candidates_as_detections(self) -> list[WaitingDetection]:
        """Every candidate of every waiting shared-bin detection, as an identified detection
        (they all count for choosing the reference robot)."""
        return [
            WaitingDetection(it.t, it.observer, c, False, it.det)
            for it in self.associator.pending
            for c in it.candidates
        ]

    def queue(self, scan: Scan, d: Detection, pending: list[WaitingDetection]) -> bool:
        """Hand a detection of a shared bin to the associator (or, with one candidate, to
        ``pending``); False if it cannot be used."""
        from .association import AmbiguousDetection

        t_eval = d.t if self.per_detection else scan.t
        robots = self.state.robots
        obs = robots.get(scan.robot)
        if obs is None or self.state.odometry_gap_reason(obs, t_eval) is not None:
            return False
        cands = tuple(
            rid
            for rid in self.config.robots_on_bin(d.bin)
            if rid != scan.robot and rid in robots and self.state.odometry_gap_reason(robots[rid], t_eval) is None
        )
        if not cands:
            return False
        if len(cands) == 1 and scan.robot not in self.config.robots_on_bin(d.bin):
            # the only robot on this bin (and not the observer's own bin: no self-detection)
            pending.append(WaitingDetection(t_eval, scan.robot, cands[0], False, d))
            return True
        self.associator.add(AmbiguousDetection(t_eval, scan.robot, cands, d))
        return True

    def place(self, t: float, inc: GraphIncrement, pending: list[WaitingDetection]) -> None:
        """Place joining robots from identified detections, then at most one robot (the best
        supported) from detections of shared bins whose identity is one of several candidates
        (max-mixture placement): the next ones are placed against optimised estimates."""
        from .association import place_with_alternatives, score_candidates

        self.joining.place_robots(t, inc, pending)
        s, a = self.placement, self.settings
        t_min = t - s.placement_window_s
        self.associator.prune(t_min - 2.0)
        graph_pose_at = self.state.graph_pose_at
        best = None
        for r in self.state.robots.values():
            if r.connected or not r.kf_t or not r.active:
                continue
            t_ref = r.kf_t[-1]
            k_start = self.joining.joining_start(r, t)

            # the two closures below are called only within this iteration of the loop over robots
            def usable(tt: float) -> bool:
                return tt >= t_min and r.keyframe_before(tt) >= k_start  # noqa: B023

            def obs(kind: str, known: np.ndarray, tt: float, det: Detection) -> PlacementObservation:
                sr, sb = self.noise.sigmas(det.range_m)
                return PlacementObservation(
                    kind,
                    known,
                    np.array(r.track.delta(t_ref, tt)),  # noqa: B023 - used within this iteration only
                    det.range_m,
                    det.bearing_rad,
                    sr,
                    sb,
                )

            groups: list[list[PlacementObservation]] = []
            sources: list[tuple] = []  # per group: (ambiguous item or None, target id per alternative)
            t_last = -math.inf
            for p in pending:
                if (p.observer != r.rid and p.target != r.rid) or not usable(p.t):
                    continue
                other = p.target if p.observer == r.rid else p.observer
                known = self.joining.known_entity(p, other, p.is_landmark and p.observer == r.rid)
                if known is None:
                    continue
                groups.append(
                    [
                        obs(
                            "sees" if p.observer == r.rid else "seen_by",
                            known[:2] if p.observer == r.rid else known,
                            p.t,
                            p.det,
                        )
                    ]
                )
                sources.append((None, ()))
                t_last = max(t_last, p.t)
            for it in self.associator.pending:
                if not usable(it.t):
                    continue
                if it.observer == r.rid:
                    alts, ids = [], []
                    for c in it.candidates:
                        q = graph_pose_at(c, it.t)
                        if q is not None:
                            alts.append(obs("sees", q[:2], it.t, it.det))
                            ids.append(c)
                    if alts:
                        groups.append(alts)
                        sources.append((it, tuple(ids)))
                        t_last = max(t_last, it.t)
                elif r.rid in it.candidates:
                    po = graph_pose_at(it.observer, it.t)
                    if po is None:
                        continue
                    known_c = {c: graph_pose_at(c, it.t) for c in it.candidates if c != r.rid}
                    if any(q is None for q in known_c.values()):
                        continue  # another robot on this bin not estimated yet could be the one seen
                    known_c = {c: q[:2] for c, q in known_c.items()}
                    if known_c:
                        sr, sb = self.noise.sigmas(it.det.range_m)
                        d2, _ = score_candidates(
                            po, known_c, it.det.range_m, it.det.bearing_rad, sr, sb, 0.1, a.association_gate_chi2
                        )
                        if min(d2.values()) <= a.association_gate_chi2:
                            continue  # explained by a robot already estimated
                    groups.append([obs("seen_by", po, it.t, it.det)])
                    sources.append((it, (r.rid,)))
                    t_last = max(t_last, it.t)
            # identities are uncertain: ask for twice the detections, at least the minimum of
            # them the robot's own (its observer identity is certain)
            n_sees = sum(1 for g in groups if g[0].kind == "sees")
            if len(groups) < 2 * s.placement_min_detections or n_sees < s.placement_min_detections:
                continue
            signature = ("alt", len(groups), t_last)
            if signature == r.last_attempt:
                continue
            res, chosen, confidence = place_with_alternatives(
                groups,
                self.noise.huber_k,
                s.placement_max_sigma_m,
                s.placement_max_sigma_rad,
                s.placement_min_detections,
                a.association_gate_chi2,
            )
            if not res.ok:
                r.last_attempt = signature
                log.debug("t=%.2f robot %d not placed (shared bins): %s", t, r.rid, res.reason)
                continue
            # negative evidence: robots estimated near the placed pose must have seen its bin there
            rb = self.config.robot(r.rid).bin
            if rb is not None:

                def pose_at(tt: float, _p=res.pose, _r=r, _tref=t_ref) -> np.ndarray:
                    return np.array(compose_delta(_p, _r.track.delta(_tref, tt)))

                others = [c for c in self.config.robots_on_bin(rb) if c != r.rid]
                expected, found = self.associator.verify(rb, pose_at, graph_pose_at, others)
                if expected and found < 0.5 * expected:
                    r.last_attempt = signature
                    log.debug("t=%.2f robot %d: placement refuted (%d of %d sweeps saw it)", t, r.rid, found, expected)
                    continue
            score = sum(cf for cf, j in zip(confidence, chosen) if j >= 0)
            if best is None or score > best[0]:
                best = (score, r, res, chosen, confidence, sources, k_start, len(groups))
        if best is not None:
            _, r, res, chosen, confidence, sources, k_start, n_groups = best
            self.joining.connect_placed(r, res.pose, k_start, inc, t)
            # the detections that placed it become its factors (else it would float free)
            n_used = 0
            for (it, ids), j, cf in zip(sources, chosen, confidence):
                if it is not None and j >= 0:
                    dec = self.associator.take(it, ids[j], cf)
                    pending.append(WaitingDetection(it.t, it.observer, dec.target, False, it.det))
                    n_used += 1
            log.info("t=%.2f robot %d joined from %d detections (shared bins, %d kept)", t, r.rid, n_groups, n_used)

    def resolve(self, t: float, inc: GraphIncrement, pending: list[WaitingDetection]) -> None:
        """Decide waiting ambiguous detections against the current estimate; assigned ones join
        ``pending`` as identified detections, mixtures become one max-mixture factor each."""
        from .association import max_mixture_factor

        n = self.noise
        robots = self.state.robots
        for dec in self.associator.resolve(t, self.state.graph_pose_at):
            it = dec.item
            if dec.status == "assigned":
                pending.append(WaitingDetection(it.t, it.observer, dec.target, False, it.det))
            elif dec.status == "mixture":
                ro = robots[it.observer]
                okey = self.aux.key(ro, ro.keyframe_before(it.t), it.t, inc)
                tkeys = [self.aux.key(robots[c], robots[c].keyframe_before(it.t), it.t, inc) for c in dec.targets]
                sr, sb = n.sigmas(it.det.range_m)
                inc.add_detection_factor(
                    it.observer,
                    it.det,
                    max_mixture_factor(okey, tkeys, it.det.range_m, it.det.bearing_rad, sr, sb, n.robust, n.huber_k),
                )
                self.state.counts["used_robot"] += 1
