"""Gaussian belief propagation on one robot's part of the swarm's factor graph (Robot Web).

A :class:`GBPNode` owns some pose variables (its own keyframes) and some factors (its own
odometry, priors and the range-bearing factors of its own detections). A factor may touch a
variable another robot owns: the node then gets that variable's variable-to-factor message by
radio (:meth:`GBPNode.receive_v2f`) and sends back its factor-to-variable message
(:meth:`GBPNode.outgoing_f2v`); for remote factors touching its own variables it receives their
factor-to-variable messages (:meth:`GBPNode.receive_f2v`) and answers with variable-to-factor
messages (:meth:`GBPNode.outgoing_v2f`). A node that owns every variable is plain centralized GBP.

No double counting: a variable-to-factor message is the variable's belief *without* that
factor's own last message (``belief / f2v``), and a factor-to-variable message marginalises the
factor with the other variables' variable-to-factor messages only, so no message returns to where
it came from. On a tree the means and covariances are exact; on a loopy linear-Gaussian graph
the means are exact at convergence. A lost packet leaves the last received message in place.

Factors are relinearized at every iteration at the current means (remote variables: the mean of
their last variable-to-factor message, else the factor owner's guess).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .factors import Factor
from .gaussian import Gaussian, heading_offset, subtract
from .gbp_batch import factor_messages, factor_messages_many, from_information_batch, subtract_batch

__all__ = ["GBPNode", "damped", "iterate_many"]

Key = Any  # hashable: (robot id, keyframe) in the estimators
Fid = Any  # hashable factor id

_RIDGE = 1e-6  # information of the moving regulariser on each variable (zero pull at convergence)


@dataclass
class GBPNode:
    """One robot's share of the graph; see the module docstring.

    ``max_step_m`` / ``max_step_rad``: the most a variable's linearization point moves per
    iteration (a trust region against wild steps of barely determined variables; on the
    converged graph the steps are far smaller and the fixed point is unchanged).
    ``max_received``: how many received messages of each direction are held; when a new one
    arrives at a full table the one of the oldest keyframe goes (:meth:`_make_room`).
    ``damping`` in [0, 1): each new factor-to-variable message is mixed with the previous one,
    ``(1 - damping) new + damping old`` in information form (:func:`damped`; 0: none). It stops
    the period-two oscillation of synchronous updates along a weakly determined direction that
    the factors' relinearization bends (a chain seeing one landmark at a time); the fixed point
    is unchanged.
    """

    max_step_m: float = 0.25
    max_step_rad: float = 0.5
    damping: float = 0.0
    #: most received messages held, each of v2f and f2v (the C core's GBP_MAX_REMOTE_MSGS: a
    #: robot's memory is fixed); a full table drops the message of the oldest keyframe
    max_received: int = 72

    x0: dict[Key, np.ndarray] = field(default_factory=dict)  #: own variables' current means (3,)
    beliefs: dict[Key, Gaussian] = field(default_factory=dict)
    factors: dict[Fid, Factor] = field(default_factory=dict)
    remote_x0: dict[Key, np.ndarray] = field(default_factory=dict)  #: guesses for remote variables
    f2v: dict[tuple[Fid, Key], Gaussian] = field(default_factory=dict)  #: own factors' messages
    remote_v2f: dict[tuple[Fid, Key], Gaussian] = field(default_factory=dict)
    remote_f2v: dict[tuple[Fid, Key], Gaussian] = field(default_factory=dict)
    #: the remote factors' messages the current beliefs were made from
    absorbed: dict[tuple[Fid, Key], Gaussian] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._by_key: dict[Key, set[Fid]] = {}
        self._heard_belief: set[Key] = set()

    @property
    def heard_beliefs(self) -> set[Key]:
        """Remote variables whose belief has been received."""
        return self._heard_belief

    # -- graph edits ------------------------------------------------------------------------
    def add_variable(self, key: Key, x0: np.ndarray) -> None:
        """Own a new pose variable with initial mean ``x0`` (3,)."""
        self.x0[key] = np.asarray(x0, dtype=float).copy()
        self.beliefs[key] = Gaussian(self.x0[key].copy(), _RIDGE * np.eye(3))
        self._by_key.setdefault(key, set())

    def add_factor(self, fid: Fid, factor: Factor, remote_guess: dict[Key, np.ndarray] | None = None) -> None:
        """Own ``factor``; every key not owned here is remote, with a first guess from
        ``remote_guess`` (needed until its first variable-to-factor message arrives)."""
        self.factors[fid] = factor
        for k in factor.keys:
            if k in self.x0:
                self._by_key[k].add(fid)
            elif k not in self.remote_x0:
                if remote_guess is None or k not in remote_guess:
                    raise ValueError(f"remote variable {k!r} of factor {fid!r} needs a first guess")
                self.remote_x0[k] = np.asarray(remote_guess[k], dtype=float).copy()

    def remove_variables(self, keys: Iterable[Key]) -> None:
        """Forget own variables ``keys`` and every factor and message touching them."""
        gone = set(keys)
        for k in gone:
            self.x0.pop(k, None)
            self.beliefs.pop(k, None)
            self._by_key.pop(k, None)
        dead = [fid for fid, f in self.factors.items() if any(k in gone for k in f.keys)]
        for fid in dead:
            for k in self.factors.pop(fid).keys:
                self._by_key.get(k, set()).discard(fid)
        for d in (self.f2v, self.remote_v2f, self.remote_f2v, self.absorbed):
            for fk in [fk for fk in d if fk[0] in dead or fk[1] in gone]:
                del d[fk]
        used = {k for f in self.factors.values() for k in f.keys}
        for k in [k for k in self.remote_x0 if k not in used]:
            del self.remote_x0[k]
            self._heard_belief.discard(k)

    # -- radio side -------------------------------------------------------------------------
    def receive_v2f(self, fid: Fid, key: Key, msg: Gaussian) -> None:
        """A remote variable's message to an own factor (ignored if the factor is gone)."""
        if fid in self.factors and key in self.factors[fid].keys and key not in self.x0:
            if not self._make_room(self.remote_v2f, (fid, key)):
                return
            self.remote_v2f[(fid, key)] = msg
            if key not in self._heard_belief:
                self.remote_x0[key] = msg.mean.copy()

    def receive_belief(self, key: Key, belief: Gaussian) -> None:
        """A remote variable's belief: its mean becomes the linearization point of the own
        factors touching it (the point the owner linearizes its own factors at, so that the
        split graph has the centralized fixed point)."""
        if key in self.remote_x0:
            x = belief.mean.copy()
            x[2] = self.remote_x0[key][2] + (x[2] - self.remote_x0[key][2] + np.pi) % (2 * np.pi) - np.pi
            self.remote_x0[key] = x
            self._heard_belief.add(key)

    def receive_f2v(self, fid: Fid, key: Key, msg: Gaussian) -> None:
        """A remote factor's message to an own variable (ignored if the variable is gone)."""
        if key in self.x0 and self._make_room(self.remote_f2v, (fid, key)):
            self.remote_f2v[(fid, key)] = msg

    def _make_room(self, held: dict[tuple[Fid, Key], Gaussian], fk: tuple[Fid, Key]) -> bool:
        """Whether a received message ``fk`` can be held in ``held``: yes if it replaces one or
        the table has room; at ``max_received`` the held message of the oldest keyframe (the
        first held of those) is dropped, unless ``fk``'s keyframe is older than all (then no)."""
        if fk in held or len(held) < self.max_received:
            return True
        oldest = min(held, key=lambda k: k[1][1])
        if fk[1][1] < oldest[1][1]:
            return False
        del held[oldest]
        self.absorbed.pop(oldest, None)
        return True

    def outgoing_f2v(self) -> list[tuple[Fid, Key, Gaussian]]:
        """Own factors' current messages to remote variables."""
        return [(fid, k, m) for (fid, k), m in self.f2v.items() if k not in self.x0]

    def outgoing_v2f(self) -> list[tuple[Fid, Key, Gaussian]]:
        """Own variables' messages to the remote factors that have written to them: the
        belief without the message of that factor it was made from."""
        if not self.absorbed:
            return []
        items = list(self.absorbed.items())
        beliefs = [self.beliefs[k] for (_, k), _ in items]
        means, lams = subtract_batch(beliefs, [m for _, m in items])
        return [
            (fid, k, Gaussian(means[i], lams[i], float(beliefs[i].mean[2]))) for i, ((fid, k), _) in enumerate(items)
        ]

    def outgoing_beliefs(self) -> list[tuple[Key, Gaussian]]:
        """Beliefs of the own variables that remote factors touch."""
        keys = sorted({k for (_, k) in self.absorbed}, key=repr)
        return [(k, self.beliefs[k]) for k in keys]

    # -- message passing --------------------------------------------------------------------
    def point(self, key: Key) -> np.ndarray:
        """The linearization point (3,) of ``key``: an own variable's mean, else the remote guess."""
        return self.x0[key] if key in self.x0 else self.remote_x0[key]

    def _incoming(self, fid: Fid, key: Key) -> Gaussian | None:
        if key in self.x0:
            return subtract(self.beliefs[key], self.f2v.get((fid, key)))
        return self.remote_v2f.get((fid, key))

    def update_factors(self) -> None:
        """Recompute every own factor's messages to its variables from their current
        variable-to-factor messages, linearized at the current means (stacked over the
        factors: :func:`~.gbp_batch.factor_messages`)."""
        self.f2v = damped(self.f2v, factor_messages(self), self.damping)

    def update_beliefs(self) -> None:
        """Each own variable's belief = the product of every message to it (own factors'
        and remote factors'); its mean becomes the new linearization point."""
        keys, refs, etas, lams = self.belief_sums()
        if keys:
            means, lams = from_information_batch(refs, etas, lams)
            self.set_beliefs(keys, refs, means, lams)

    def belief_sums(self) -> tuple[list[Key], np.ndarray, np.ndarray, np.ndarray]:
        """The own variables (and the remote messages absorbed now): keys, their current means
        (K, 3), and the summed messages to each, information vectors about those means (K, 3)
        and information (K, 3, 3, with the small ridge)."""
        keys = list(self.x0)
        index = {k: i for i, k in enumerate(keys)}
        rows: list[int] = []
        msgs: list[Gaussian] = []
        for (_, k), m in self.f2v.items():
            if k in index:
                rows.append(index[k])
                msgs.append(m)
        self.absorbed = {}
        for fk, m in self.remote_f2v.items():
            if fk[1] in index:
                rows.append(index[fk[1]])
                msgs.append(m)
                self.absorbed[fk] = m
        refs = np.array([self.x0[k] for k in keys]).reshape(len(keys), 3)
        etas, lams = np.zeros((len(keys), 3)), np.zeros((len(keys), 3, 3))
        if msgs:  # gaussian.combine of each variable's messages, stacked
            idx = np.array(rows)
            ml = np.array([m.lam for m in msgs])
            mm = np.array([m.mean for m in msgs])
            d = mm - refs[idx]
            d[:, 2] = heading_offset(mm[:, 2], np.array([m.at_heading for m in msgs]), refs[idx, 2])
            np.add.at(etas, idx, np.einsum("bij,bj->bi", ml, d))
            np.add.at(lams, idx, ml)
        return keys, refs, etas, lams + _RIDGE * np.eye(3)

    def set_beliefs(self, keys: list[Key], refs: np.ndarray, means: np.ndarray, lams: np.ndarray) -> None:
        """New beliefs (means (K, 3), information (K, 3, 3)) of ``keys``, whose linearization
        points were ``refs``; each point moves towards its mean within the trust region."""
        means[:, 2] = (means[:, 2] + np.pi) % (2 * np.pi) - np.pi
        for i, k in enumerate(keys):
            ref = refs[i]
            b = Gaussian(means[i], lams[i])
            self.beliefs[k] = b
            step = b.mean - ref
            step[2] = (step[2] + np.pi) % (2 * np.pi) - np.pi
            # trust region: a badly determined variable moves its linearization point slowly
            scale = min(1.0, self.max_step_m / max(float(np.hypot(step[0], step[1])), 1e-30))
            scale = min(scale, self.max_step_rad / max(abs(float(step[2])), 1e-30))
            x = ref + scale * step
            x[2] = (x[2] + np.pi) % (2 * np.pi) - np.pi
            self.x0[k] = x

    def iterate(self, n: int = 1) -> None:
        """``n`` synchronous iterations: factors, then beliefs."""
        for _ in range(n):
            self.update_factors()
            self.update_beliefs()

    def covariance(self, key: Key) -> np.ndarray:
        """The belief's covariance of own variable ``key``, (3, 3)."""
        return np.linalg.inv(self.beliefs[key].lam)


def iterate_many(nodes: list[GBPNode], n: int = 1) -> None:
    """:meth:`GBPNode.iterate` of several independent nodes (robots of one process), each
    step stacked over all their factors and variables together."""
    for _ in range(n):
        for node, f2v in zip(nodes, factor_messages_many(nodes)):
            node.f2v = damped(node.f2v, f2v, node.damping)
        sums = [node.belief_sums() for node in nodes]
        sizes = [len(k) for k, _, _, _ in sums]
        if not sum(sizes):
            continue
        refs = np.concatenate([r for _, r, _, _ in sums])
        means, lams = from_information_batch(
            refs, np.concatenate([e for _, _, e, _ in sums]), np.concatenate([lm for _, _, _, lm in sums])
        )
        at = 0
        for node, (keys, r, _, _), k in zip(nodes, sums, sizes):
            if k:
                node.set_beliefs(keys, r, means[at : at + k], lams[at : at + k])
            at += k


def damped(old: dict[tuple[Fid, Key], Gaussian], new: dict[tuple[Fid, Key], Gaussian], damping: float) -> dict:
    """``new`` factor-to-variable messages, each mixed with its ``old`` one when there is one:
    information ``(1 - damping) new + damping old`` and likewise the information vectors, about
    the new message's point (its position, its heading unwrapped where it was computed);
    ``damping`` 0 returns ``new`` itself."""
    both = [fk for fk in new if fk in old] if damping > 0.0 else []
    if not both:
        return new
    nm = [new[fk] for fk in both]
    om = [old[fk] for fk in both]
    ref = np.array([m.mean for m in nm])
    ref[:, 2] = [m.at_heading for m in nm]
    nl, ol = np.array([m.lam for m in nm]), np.array([m.lam for m in om])
    old_means = np.array([m.mean for m in om])
    dn = np.array([m.mean for m in nm]) - ref  # the new messages' headings are unwrapped at ref already
    do = old_means - ref
    do[:, 2] = heading_offset(old_means[:, 2], np.array([m.at_heading for m in om]), ref[:, 2])
    eta = (1.0 - damping) * np.einsum("bij,bj->bi", nl, dn) + damping * np.einsum("bij,bj->bi", ol, do)
    means, lams = from_information_batch(ref, eta, (1.0 - damping) * nl + damping * ol)
    out = dict(new)
    for i, fk in enumerate(both):
        out[fk] = Gaussian(means[i], lams[i], float(ref[i, 2]))
    return out
