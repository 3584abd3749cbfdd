"""Gaussian belief propagation (swarm_fg.decentral): exactness on linear graphs, Jacobians,
agreement with a centralized Gauss-Newton solve, and the same answer when split over robots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_fg.core.convert import wrap_angle as wrap
from swarm_fg.decentral.factors import BetweenFactor, LinearFactor, PriorFactor, RangeBearingFactor
from swarm_fg.decentral.gbp import GBPNode


def _dense_solve(keys, factors, x0, iters=30):
    """Gauss-Newton on the stacked factors (centralized reference)."""
    idx = {k: i for i, k in enumerate(keys)}
    x = {k: np.array(v, float) for k, v in x0.items()}
    for _ in range(iters):
        n = 3 * len(keys)
        h = np.zeros((n, n))
        g = np.zeros(n)
        for f in factors:
            j, r, w = f.linearize([x[k] for k in f.keys])
            cols = np.concatenate([np.arange(3 * idx[k], 3 * idx[k] + 3) for k in f.keys])
            h[np.ix_(cols, cols)] += j.T @ w @ j
            g[cols] += j.T @ w @ r
        dx = np.linalg.solve(h, g)
        for k in keys:
            x[k] = x[k] + dx[3 * idx[k] : 3 * idx[k] + 3]
        if np.max(np.abs(dx)) < 1e-12:
            break
    return x, np.linalg.inv(h)


def _linear_graph(rng, n, loops):
    keys = list(range(n))
    fs = [LinearFactor((0,), np.eye(3), rng.normal(size=3), np.eye(3) * 4.0)]
    pairs = [(i, i + 1) for i in range(n - 1)] + ([(0, n - 1), (1, n - 2)] if loops else [])
    for a, b in pairs:
        info = np.diag(rng.uniform(1, 10, 3))
        fs.append(LinearFactor((a, b), np.hstack([-np.eye(3), np.eye(3)]), rng.normal(size=3), info))
    return keys, fs


@pytest.mark.parametrize("loops", [False, True])
def test_gbp_means_on_a_linear_gaussian_graph_are_exact(loops):
    rng = np.random.default_rng(1)
    keys, fs = _linear_graph(rng, 6, loops)
    node = GBPNode()
    for k in keys:
        node.add_variable(k, np.zeros(3))
    for i, f in enumerate(fs):
        node.add_factor(i, f)
    node.iterate(300)
    ref, cov = _dense_solve(keys, fs, {k: np.zeros(3) for k in keys}, iters=2)
    for k in keys:
        assert np.allclose(node.x0[k], ref[k], atol=1e-6), k
    if not loops:  # on a tree the marginal covariances are exact too
        for k in keys:
            assert np.allclose(node.covariance(k), cov[3 * k : 3 * k + 3, 3 * k : 3 * k + 3], atol=1e-5)


def _numeric_jacobian(f, xs, eps=1e-6):
    x = np.concatenate(xs)
    j = np.zeros((len(f.z), len(x)))
    for c in range(len(x)):
        d = np.zeros(len(x))
        d[c] = eps
        rp = f.linearize(np.split(x + d, len(xs)))[1]
        rm = f.linearize(np.split(x - d, len(xs)))[1]
        j[:, c] = -wrap(rp - rm) / (2 * eps)
    return j


@pytest.mark.parametrize("seed", range(4))
def test_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    xa, xb = rng.uniform(-1, 1, 3) * [2, 2, 3], rng.uniform(-1, 1, 3) * [2, 2, 3]
    info3 = np.eye(3)
    for f in (
        BetweenFactor((0, 1), rng.normal(size=3), info3),
        RangeBearingFactor((0, 1), np.array([1.0, 0.1]), np.eye(2) * 1e-6, rng.normal(size=3) * 0.1, None),
        PriorFactor((0,), rng.normal(size=3), info3),
    ):
        xs = [xa, xb][: len(f.keys)]
        j = f.linearize(xs)[0]
        assert np.allclose(j, _numeric_jacobian(f, xs), atol=1e-6), type(f).__name__


def _pose_between(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    d = np.array([[c, s], [-s, c]]) @ (b[:2] - a[:2])
    return np.array([d[0], d[1], wrap(b[2] - a[2])])


def _swarm_problem(rng, robots=3, keys_per_robot=4, noise=True):
    """Robots moving on arcs, odometry between keyframes, every robot sees every other at
    every keyframe; robot 0 anchored."""
    truth = {}
    for r in range(robots):
        p = np.array([0.6 * r, 0.3 * (r % 2), rng.uniform(-math.pi, math.pi)])
        for k in range(keys_per_robot):
            truth[(r, k)] = p.copy()
            p = p + np.array([0.1 * math.cos(p[2]), 0.1 * math.sin(p[2]), 0.2])
    s_odo = np.array([0.01, 0.01, 0.02])
    s_rb = np.array([0.03, 0.03])
    factors = {("prior", 0): PriorFactor(((0, 0),), truth[(0, 0)], np.diag([1e6, 1e6, 1e6]))}
    for r in range(robots):
        for k in range(keys_per_robot - 1):
            z = _pose_between(truth[(r, k)], truth[(r, k + 1)]) + (rng.normal(size=3) * s_odo if noise else 0)
            factors[("odo", r, k)] = BetweenFactor(((r, k), (r, k + 1)), z, np.diag(1 / s_odo**2))
    for r in range(robots):
        for t in range(robots):
            if t == r:
                continue
            for k in range(keys_per_robot):
                off = np.array([0.0, 0.0, 0.0])
                f = RangeBearingFactor(((r, k), (t, k)), np.zeros(2), np.diag(1 / s_rb**2), off, None)
                z = f.predict(truth[(r, k)], truth[(t, k)]) + (rng.normal(size=2) * s_rb if noise else 0)
                factors[("det", r, k, t)] = RangeBearingFactor(((r, k), (t, k)), z, np.diag(1 / s_rb**2), off, None)
    return truth, factors


def _diff(a, b):
    d = a - b
    d[2] = wrap(d[2])
    return d


def _rounds_until(step, err, tol, max_rounds, every=10):
    """Run ``step()`` up to ``max_rounds`` times, checking ``err()`` every ``every`` rounds; the
    first error below ``tol``, or the error after ``max_rounds``. GBP converges linearly here, so
    stopping once below tol asks what running all ``max_rounds`` asked, in fewer rounds."""
    done, e = 0, math.inf
    while done < max_rounds and not e < tol:
        for _ in range(min(every, max_rounds - done)):
            step()
        done += min(every, max_rounds - done)
        e = err()
    return e


def _perturbed(truth, rng, pos=0.1, ang=0.15):
    return {k: v + rng.normal(size=3) * [pos, pos, ang] for k, v in truth.items()}


@pytest.mark.parametrize("seed", range(3))
def test_centralized_gbp_matches_gauss_newton_on_a_nonlinear_swarm_graph(seed):
    rng = np.random.default_rng(seed)
    truth, factors = _swarm_problem(rng)
    init = _perturbed(truth, rng)
    keys = sorted(truth)
    ref, _ = _dense_solve(keys, list(factors.values()), init)
    node = GBPNode()
    for k in keys:
        node.add_variable(k, init[k])
    for fid, f in factors.items():
        node.add_factor(fid, f)
    err = _rounds_until(lambda: node.iterate(1), lambda: max(np.max(np.abs(_diff(node.x0[k], ref[k]))) for k in keys),
                        1e-5, 200)
    # measured at 200 iterations 1.2e-6 / 4.9e-9 / 5.9e-7 (seeds 0-2); below 1e-5 from 160 / 100 / 140
    assert err < 1e-5
    truth_err = max(np.hypot(*(ref[k][:2] - truth[k][:2])) for k in keys)
    assert truth_err < 0.08  # the solve itself is sane (noise 3 cm)


def test_noise_free_swarm_graph_recovers_the_truth():
    rng = np.random.default_rng(5)
    truth, factors = _swarm_problem(rng, noise=False)
    init = _perturbed(truth, rng)
    node = GBPNode()
    for k in sorted(truth):
        node.add_variable(k, init[k])
    for fid, f in factors.items():
        node.add_factor(fid, f)

    def err():
        return max(max(np.max(np.abs(node.x0[k][:2] - truth[k][:2])), abs(wrap(node.x0[k][2] - truth[k][2]))) for k in truth)

    assert _rounds_until(lambda: node.iterate(1), err, 1e-5, 250) < 1e-5  # measured 5.5e-6 at 60, 4.3e-12 at 250
    for k in truth:
        assert np.allclose(node.x0[k][:2], truth[k][:2], atol=1e-5)
        assert abs(wrap(node.x0[k][2] - truth[k][2])) < 1e-5


def _split(truth, factors, init, robots):
    nodes = {r: GBPNode() for r in range(robots)}
    for k in sorted(truth):
        nodes[k[0]].add_variable(k, init[k])
    for fid, f in factors.items():
        owner = f.keys[0][0]  # the observer / the odometry's robot
        guess = {k: init[k] for k in f.keys if k[0] != owner}
        nodes[owner].add_factor(fid, f, guess)
    return nodes


def _exchange(nodes, keep=lambda: True):
    f2v = [(fid, k, m) for n in nodes.values() for fid, k, m in n.outgoing_f2v()]
    v2f = [(fid, k, m) for n in nodes.values() for fid, k, m in n.outgoing_v2f()]
    beliefs = [(k, m) for n in nodes.values() for k, m in n.outgoing_beliefs()]
    for fid, k, m in f2v:
        if keep():
            nodes[k[0]].receive_f2v(fid, k, m)
    for fid, k, m in v2f:
        owner = fid[1]
        if keep():
            nodes[owner].receive_v2f(fid, k, m)
    for k, m in beliefs:
        for n in nodes.values():
            if keep():
                n.receive_belief(k, m)


@pytest.mark.parametrize("loss", [0.0, 0.3])
@pytest.mark.parametrize("seed", [11, 16])
def test_gbp_split_over_robots_reaches_the_centralized_solution(loss, seed):
    rng = np.random.default_rng(seed)
    truth, factors = _swarm_problem(rng, keys_per_robot=3)
    init = _perturbed(truth, rng)
    keys = sorted(truth)
    ref, _ = _dense_solve(keys, list(factors.values()), init)
    nodes = _split(truth, factors, init, 3)
    drop = np.random.default_rng(0)

    def round_():
        for n in nodes.values():
            n.iterate(1)
        _exchange(nodes, lambda: drop.random() >= loss)

    err = _rounds_until(round_, lambda: max(np.max(np.abs(_diff(nodes[k[0]].x0[k], ref[k]))) for k in keys), 1e-5, 250)
    # measured at 250 rounds <= 1e-8 (seeds 11, 16; none and 30 % of the messages lost); below 1e-5 from 70-140
    assert err < 1e-5


def test_no_double_counting_a_repeated_message_changes_nothing():
    # receiving the same messages again (a robot re-broadcasting) must not sharpen beliefs
    rng = np.random.default_rng(3)
    truth, factors = _swarm_problem(rng, keys_per_robot=3)
    nodes = _split(truth, factors, _perturbed(truth, rng), 3)
    for _ in range(150):
        for n in nodes.values():
            n.iterate(1)
        _exchange(nodes)
    before = {k: nodes[k[0]].covariance(k) for k in truth}
    for _ in range(5):
        _exchange(nodes)
        _exchange(nodes)
        for n in nodes.values():
            n.iterate(1)
    for k in truth:
        assert np.allclose(nodes[k[0]].covariance(k), before[k], rtol=1e-6, atol=1e-12)


def _far_heading_message():
    # information along heading ~1e-4 of the position's, and an information vector that puts
    # the moment-form mean's heading ~300 turns from the point it was computed at
    from swarm_fg.decentral.gaussian import from_information

    ref = np.array([0.3, -0.2, 3.0])
    lam = np.array([[200.0, 0.0, 1.5], [0.0, 150.0, -1.0], [1.5, -1.0, 0.03]])
    eta = np.array([5.0, -3.0, 60.0])
    return ref, eta, lam, from_information(ref, eta, lam)


def test_a_barely_determined_message_keeps_its_information_vector_about_nearby_points():
    # a Schur complement with a barely known variable leaves such messages; re-expressing one
    # about a point next to where it was computed must move its information vector by lam @ dx
    # only (wrapping the whole heading difference adds 2 pi k lam[:, 2] and threw beliefs 40 m off)
    from swarm_fg.decentral.gaussian import subtract
    from swarm_fg.decentral.gbp_batch import subtract_batch

    ref, eta, lam, m = _far_heading_message()
    assert abs(m.mean[2] - ref[2]) > 100 * 2 * math.pi  # the case: many turns away
    assert np.allclose(m.eta_about(ref), eta, rtol=1e-9, atol=1e-9)
    near = ref + np.array([0.01, -0.02, 0.05])
    assert np.allclose(m.eta_about(near), eta - lam @ (near - ref), rtol=1e-9, atol=1e-9)
    # across the +-pi seam: a point 2 pi - 0.05 rad away in raw numbers is 0.05 rad away
    seam = ref + np.array([0.0, 0.0, 0.05 - 2 * math.pi])
    assert np.allclose(m.eta_about(seam), eta - lam @ np.array([0.0, 0.0, 0.05]), rtol=1e-9, atol=1e-9)
    # the cavity of a belief without that message, one at a time and stacked, agree
    from swarm_fg.decentral.gaussian import Gaussian

    belief = Gaussian(np.array([0.31, -0.21, 3.02]), lam + np.diag([400.0, 400.0, 50.0]))
    one = subtract(belief, m)
    means, lams = subtract_batch([belief], [m])
    assert np.allclose(one.mean, means[0], atol=1e-9) and np.allclose(one.lam, lams[0])
    assert np.allclose(one.lam, np.diag([400.0, 400.0, 50.0]), atol=1e-9)
    assert np.linalg.norm(one.mean[:2] - belief.mean[:2]) < 0.5  # the cavity stays near the belief


def test_a_node_sums_a_barely_determined_message_by_its_information_vector():
    # belief_sums (the stacked product) re-expresses each message about the variable's point
    ref, eta, lam, m = _far_heading_message()
    node = GBPNode()
    key = (2, 0)
    node.add_variable(key, ref + np.array([0.02, 0.01, -0.03]))
    node.f2v[(("f",), key)] = m
    _, refs, etas, lams = node.belief_sums()
    assert np.allclose(etas[0], eta - lam @ (refs[0] - ref), rtol=1e-9, atol=1e-9)


def test_a_message_whose_heading_cannot_be_carried_is_not_sent():
    # the radio layout wraps headings: a message a turn or more from its point stays home, a
    # message near its point goes out
    from swarm_fg.decentral.gaussian import Gaussian
    from swarm_fg.decentral.robot import RobotEstimator
    from swarm_fg.protocol import peer

    lam = np.diag([200.0, 150.0, 0.03])

    def sent(heading_offset_rad):
        r = RobotEstimator(3)
        r.node.add_variable((3, 0), np.zeros(3))
        msg = Gaussian(np.array([0.4, 0.1, 1.0 + heading_offset_rad]), lam, 1.0)
        r.node.f2v[(("det", 3, 0, 4, 0), (4, 0))] = msg
        return [m for p in r.end_round() if (m := peer.decode(p)) is not None and m.kind == peer.F2V]

    assert len(sent(0.2)) == 1
    assert sent(300 * 2 * math.pi + 0.2) == []


def test_a_full_table_of_received_messages_drops_the_oldest_keyframes():
    from swarm_fg.decentral.gaussian import Gaussian

    node = GBPNode(max_received=3)
    for k in (4, 5, 6):
        node.add_variable((2, k), np.zeros(3))
    m = Gaussian(np.zeros(3), np.eye(3))
    node.receive_f2v("a", (2, 5), m)
    node.receive_f2v("b", (2, 4), m)
    node.receive_f2v("c", (2, 4), m)
    node.receive_f2v("a", (2, 5), m)  # a newer copy replaces, the table is not fuller
    assert list(node.remote_f2v) == [("a", (2, 5)), ("b", (2, 4)), ("c", (2, 4))]
    node.receive_f2v("d", (2, 6), m)  # full: the first held of the oldest keyframe goes
    assert list(node.remote_f2v) == [("a", (2, 5)), ("c", (2, 4)), ("d", (2, 6))]
    node.iterate(1)
    assert ("c", (2, 4)) in node.absorbed
    node.receive_f2v("e", (2, 5), m)
    assert ("c", (2, 4)) not in node.remote_f2v and ("c", (2, 4)) not in node.absorbed
    node.receive_f2v("f", (2, 4), m)  # older than everything held: not kept
    assert ("f", (2, 4)) not in node.remote_f2v and len(node.remote_f2v) == 3
