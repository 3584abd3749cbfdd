"""Record what the Python per-robot GBP node (swarm_fg.decentral.gbp.GBPNode) does in a real
decentralized run, as a text script that the C core's replay driver (firmware/tests/replay_gbp.c)
feeds through gbp_core and checks.

A ``flock`` of ``--robots`` robots is simulated for ``--duration`` s and run through
``swarm_fg.decentral.runner.run_decentral``; for the robots in ``--record`` every call on their
GBPNode is written as one line, in call order, with every float in its shortest round-trip decimal form (exact: strtod reads back the same double):

    V key x                      add_variable(key, x)                 key = "robot keyframe"
    P fid key z(3) info(9)       add_factor: PriorFactor
    B fid key key z(3) info(9)   add_factor: BetweenFactor (odometry)
    R fid key key z(2) info(4) offset(3) huber g gx gy gth
                                 add_factor: RangeBearingFactor; g = 1 if a remote guess is given
    X n key...                   remove_variables
    RV fid key mean(3) lam(9)    receive_v2f
    RB key mean(3) lam(9)        receive_belief
    RF fid key mean(3) lam(9)    receive_f2v
    S key x(3)                   placement (RobotEstimator._rebase): set own x0, belief (x, 1e-6 I)
    C                            placement: forget every own factor's last messages
    Z fid z(3)                   placement: a prior factor's z
    G key x(3)                   placement: a remote variable's linearization point
    I n                          iterate(n); then the expected state:
    EX key x0(3) mean(3) lam(9)  every own variable (linearization point, belief)
    EF fid key mean(3) lam(9)    outgoing_f2v, in order
    EV fid key mean(3) lam(9)    outgoing_v2f, in order
    EB key...                    outgoing_beliefs' keys (ascending key order)
    E                            end of the expectation

A factor id (``fid``) is a serial number per recorded node (first seen, first numbered); a line
``# robot N`` starts each node's script. The recording wraps the node's methods in this process
only; the estimator itself is unchanged.

    python firmware/vectors/gen_gbp_vectors.py OUT.txt [--robots 4] [--duration 20] [--record 2 3 4] [--seed 1]
        [--stats STATS.json]
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm_fg.decentral import gbp, robot
from swarm_fg.decentral.factors import BetweenFactor, PriorFactor, RangeBearingFactor


def _f(xs: Any) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(xs, dtype=float).ravel())


class Recorder:
    """Collects the lines of every recorded node (keyed by the node's id())."""

    def __init__(self) -> None:
        self.lines: dict[int, list[str]] = {}
        self.fids: dict[int, dict[Any, int]] = {}
        self.quiet: set[int] = set()
        self.counts: dict[int, dict[str, float]] = {}

    def on(self, node: gbp.GBPNode) -> bool:
        return id(node) in self.lines and id(node) not in self.quiet

    def fid(self, node: gbp.GBPNode, fid: Any) -> int:
        ids = self.fids[id(node)]
        if fid not in ids:
            ids[fid] = len(ids)
        return ids[fid]

    def emit(self, node: gbp.GBPNode, line: str) -> None:
        self.lines[id(node)].append(line)


def _key(k: Any) -> str:
    return f"{int(k[0])} {int(k[1])}"


def _expect(rec: Recorder, node: gbp.GBPNode) -> None:
    for k, x in node.x0.items():
        b = node.beliefs[k]
        rec.emit(node, f"EX {_key(k)} {_f(x)} {_f(b.mean)} {_f(b.lam)}")
    for fid, k, m in node.outgoing_f2v():
        rec.emit(node, f"EF {rec.fid(node, fid)} {_key(k)} {_f(m.mean)} {_f(m.lam)}")
    for fid, k, m in node.outgoing_v2f():
        rec.emit(node, f"EV {rec.fid(node, fid)} {_key(k)} {_f(m.mean)} {_f(m.lam)}")
    keys = sorted((int(k[0]), int(k[1])) for k, _ in node.outgoing_beliefs())
    rec.emit(node, "EB" + "".join(f" {_key(k)}" for k in keys))
    rec.emit(node, "E")
    c = rec.counts[id(node)]
    for name, n in (
        ("vars", len(node.x0)),
        ("factors", len(node.factors)),
        ("remote_vars", len(node.remote_x0)),
        ("remote_v2f", len(node.remote_v2f)),
        ("remote_f2v", len(node.remote_f2v)),
    ):
        c[name] = max(c.get(name, 0), n)


def install(rec: Recorder) -> None:
    """Wrap GBPNode's and RobotEstimator's methods so recorded nodes write their calls."""
    G = gbp.GBPNode

    def wrap(name: str, before: Any = None, after: Any = None) -> None:
        orig = getattr(G, name)

        @functools.wraps(orig)
        def w(self: gbp.GBPNode, *a: Any, **kw: Any) -> Any:
            on = rec.on(self)
            if on and before is not None:
                before(self, *a, **kw)
            t0 = time.perf_counter()
            out = orig(self, *a, **kw)
            if on and name == "iterate":
                c = rec.counts[id(self)]
                c["iterate_s"] = c.get("iterate_s", 0.0) + time.perf_counter() - t0
                c["iterations"] = c.get("iterations", 0) + (a[0] if a else kw.get("n", 1))
            if on and after is not None:
                after(self, *a, **kw)
            return out

        setattr(G, name, w)

    def add_variable(n: gbp.GBPNode, key: Any, x0: Any) -> None:
        rec.emit(n, f"V {_key(key)} {_f(x0)}")

    def add_factor(n: gbp.GBPNode, fid: Any, f: Any, remote_guess: Any = None) -> None:
        i = rec.fid(n, fid)
        if isinstance(f, PriorFactor):
            rec.emit(n, f"P {i} {_key(f.keys[0])} {_f(f.z)} {_f(f.info)}")
        elif isinstance(f, BetweenFactor):
            rec.emit(n, f"B {i} {_key(f.keys[0])} {_key(f.keys[1])} {_f(f.z)} {_f(f.info)}")
        elif isinstance(f, RangeBearingFactor):
            hk = -1.0 if f.huber_k is None else f.huber_k
            g = remote_guess.get(f.keys[1]) if remote_guess else None
            tail = "0 0.0 0.0 0.0" if g is None else f"1 {_f(g)}"
            rec.emit(
                n,
                f"R {i} {_key(f.keys[0])} {_key(f.keys[1])} {_f(f.z)} {_f(f.info)} {_f(f.offset)} {_f(hk)} {tail}",
            )
        else:
            raise TypeError(f"no C counterpart for {type(f).__name__}")

    def remove(n: gbp.GBPNode, keys: Any) -> None:
        keys = list(keys)
        rec.emit(n, f"X {len(keys)}" + "".join(f" {_key(k)}" for k in keys))

    def rv(n: gbp.GBPNode, fid: Any, key: Any, m: Any) -> None:
        rec.emit(n, f"RV {rec.fid(n, fid)} {_key(key)} {_f(m.mean)} {_f(m.lam)}")

    def rb(n: gbp.GBPNode, key: Any, m: Any) -> None:
        rec.emit(n, f"RB {_key(key)} {_f(m.mean)} {_f(m.lam)}")

    def rf(n: gbp.GBPNode, fid: Any, key: Any, m: Any) -> None:
        rec.emit(n, f"RF {rec.fid(n, fid)} {_key(key)} {_f(m.mean)} {_f(m.lam)}")

    def it(n: gbp.GBPNode, k: int = 1) -> None:
        rec.emit(n, f"I {k}")

    wrap("add_variable", before=add_variable)
    wrap("remove_variables", before=remove)
    wrap("receive_v2f", before=rv)
    wrap("receive_belief", before=rb)
    wrap("receive_f2v", before=rf)
    wrap("iterate", before=it, after=lambda n, k=1: _expect(rec, n))
    # add_factor is recorded after the call (the factor objects are final then)
    wrap("add_factor", after=add_factor)

    rebase = robot.RobotEstimator._rebase  # noqa: SLF001 (the recording wraps the placement)

    @functools.wraps(rebase)
    def rebase_w(self: robot.RobotEstimator, world_b: Any, b: int) -> None:
        n = self.node
        on = rec.on(n)
        if on:
            rec.quiet.add(id(n))
        try:
            rebase(self, world_b, b)
        finally:
            rec.quiet.discard(id(n))
        if on:
            for k, x in n.x0.items():
                rec.emit(n, f"S {_key(k)} {_f(x)}")
            rec.emit(n, "C")
            add_factor(n, ("placed", self.robot, b), n.factors[("placed", self.robot, b)])
            for fid, f in n.factors.items():
                if isinstance(f, PriorFactor):
                    rec.emit(n, f"Z {rec.fid(n, fid)} {_f(f.z)}")
            for k, x in n.remote_x0.items():
                rec.emit(n, f"G {_key(k)} {_f(x)}")

    robot.RobotEstimator._rebase = rebase_w  # type: ignore[method-assign]  # noqa: SLF001

    post = robot.RobotEstimator.__post_init__

    def post_w(self: robot.RobotEstimator) -> None:
        post(self)
        if self.robot in rec_ids:
            rec.lines[id(self.node)] = [f"# robot {self.robot}"]
            rec.fids[id(self.node)] = {}
            rec.counts[id(self.node)] = {}
            by_robot[self.robot] = id(self.node)

    robot.RobotEstimator.__post_init__ = post_w  # type: ignore[method-assign]


rec_ids: set[int] = set()
by_robot: dict[int, int] = {}


def record(robots: int, duration: float, record_ids: list[int], seed: int) -> tuple[str, dict[int, dict[str, float]]]:
    """(script text, per recorded robot: the maxima of its node's table sizes after any iterate,
    ``iterate_s`` the time in GBPNode.iterate (s), ``iterations``) of one recorded run."""
    from swarm_fg.decentral.runner import run_decentral
    from swarm_fg.sim import SimSettings, simulate

    rec = Recorder()
    rec_ids.clear()
    rec_ids.update(record_ids)
    install(rec)
    sim = simulate(SimSettings("flock", robots, duration, seed=seed))
    run_decentral(sim, seed=seed)
    text = []
    counts = {}
    for rid in record_ids:
        if rid in by_robot:
            text += rec.lines[by_robot[rid]]
            counts[rid] = rec.counts[by_robot[rid]]
    return "\n".join(text) + "\n", counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="script file to write")
    ap.add_argument("--robots", type=int, default=4, help="robots in the simulated flock")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    ap.add_argument("--record", type=int, nargs="+", default=[2, 3, 4], help="robot ids to record")
    ap.add_argument("--seed", type=int, default=1, help="simulation and radio seed")
    ap.add_argument("--stats", type=Path, help="also write the per-robot sizes and Python iterate time as JSON here")
    a = ap.parse_args()
    text, counts = record(a.robots, a.duration, a.record, a.seed)
    a.out.write_text(text)
    if a.stats is not None:
        a.stats.write_text(json.dumps({str(k): v for k, v in counts.items()}, indent=1))
    for rid, c in counts.items():
        print(f"robot {rid}: " + ", ".join(f"{k} {v:g}" for k, v in c.items()), file=sys.stderr)


if __name__ == "__main__":
    main()
