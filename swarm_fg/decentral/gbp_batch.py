"""The factor-to-variable messages of one :class:`~.gbp.GBPNode` computed for all its one- and
two-pose factors at once (stacked numpy arrays instead of one small solve per factor).

Same messages as the per-factor loop (:func:`factor_messages_loop`, which also serves factors on
more than two poses or with more than three residual rows): the Schur complement of each factor
with the other variable's variable-to-factor message, moment-point form about the linearization
point (heading unwrapped next to it), information clipped to positive semi-definite. Results
differ from the loop only by rounding (the pseudo-inverse reuses the eigendecomposition that
clipped the information).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .factors import MIN_RANGE_M, RangeBearingFactor
from .gaussian import Gaussian, from_information, heading_offset, subtract

__all__ = [
    "from_information_batch",
    "subtract_batch",
    "factor_messages",
    "factor_messages_many",
    "factor_messages_loop",
]

_RCOND = 1e-9  # as gaussian.from_information's pseudo-inverse


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _psd(lam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Symmetrised ``lam`` (B, 3, 3) with negative eigenvalues clipped to 0, and its
    eigenvalues (B, 3) and eigenvectors (B, 3, 3)."""
    lam = 0.5 * (lam + np.swapaxes(lam, 1, 2))
    w, v = np.linalg.eigh(lam)
    neg = w.min(axis=1) < 0
    if np.any(neg):
        w = np.clip(w, 0.0, None)
        lam = lam.copy()
        lam[neg] = np.einsum("bij,bj,bkj->bik", v[neg], w[neg], v[neg])
    return lam, w, v


def from_information_batch(ref: np.ndarray, eta: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~.gaussian.from_information` of a stack: points ``ref`` (B, 3), information
    vectors ``eta`` (B, 3) in coordinates ``x - ref``, information ``lam`` (B, 3, 3); returns the
    means (B, 3) and the clipped information (B, 3, 3)."""
    lam, w, v = _psd(lam)
    s = np.abs(w)
    cutoff = _RCOND * s.max(axis=1, keepdims=True)
    inv = np.divide(1.0, s, out=np.zeros_like(s), where=s > cutoff)
    dx = np.einsum("bij,bj->bi", v, inv * np.einsum("bji,bj->bi", v, eta))
    return ref + dx, lam


def subtract_batch(beliefs: list[Gaussian], messages: list[Gaussian]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~.gaussian.subtract` pairwise (``beliefs[i] / messages[i]``): means (B, 3) and
    information (B, 3, 3)."""
    bm = np.array([g.mean for g in beliefs])
    bl = np.array([g.lam for g in beliefs])
    mm = np.array([g.mean for g in messages])
    ml = np.array([g.lam for g in messages])
    am = np.array([g.at_heading for g in messages])
    d = mm - bm
    d[:, 2] = heading_offset(mm[:, 2], am, bm[:, 2])
    eta = -np.einsum("bij,bj->bi", ml, d)
    lam, _, _ = _psd(bl - ml)
    return from_information_batch(bm, eta, lam)


def _wrap_pi(a: np.ndarray) -> np.ndarray:
    """As core.convert.wrap_angle: to (-pi, pi]."""
    w = np.remainder(a + math.pi, 2.0 * math.pi) - math.pi
    return np.where(w <= -math.pi, w + 2.0 * math.pi, w)


def _range_bearing(group: list[Any], pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`~.factors.RangeBearingFactor.linearize` of every factor of ``group`` at the
    points ``pts`` (B, 2, 3): J (B, 2, 6), r (B, 2), W (B, 2, 2)."""
    off = np.array([f.offset for f in group])
    z = np.array([f.z for f in group])
    info = np.array([f.info for f in group])
    hk = np.array([np.inf if f.huber_k is None else f.huber_k for f in group])
    xo, xt = pts[:, 0], pts[:, 1]
    ca, sa = np.cos(xo[:, 2]), np.sin(xo[:, 2])
    v = np.stack([ca * off[:, 0] - sa * off[:, 1], sa * off[:, 0] + ca * off[:, 1]], axis=1)
    th = xo[:, 2] + off[:, 2]
    c, s = np.cos(th), np.sin(th)
    rt = np.stack([np.stack([c, s], axis=1), np.stack([-s, c], axis=1)], axis=1)  # (B, 2, 2)
    d = np.einsum("bij,bj->bi", rt, xt[:, :2] - xo[:, :2] - v)
    rng = np.hypot(d[:, 0], d[:, 1])
    ok = rng >= MIN_RANGE_M
    rs = np.where(ok, rng, 1.0)
    dd = np.zeros((len(group), 2, 6))
    dd[:, :, 0:2] = -rt
    dd[:, :, 2] = np.stack([d[:, 1], -d[:, 0]], axis=1) - np.einsum("bij,bj->bi", rt, np.stack([-v[:, 1], v[:, 0]], 1))
    dd[:, :, 3:5] = rt
    dh = np.stack([np.stack([d[:, 0] / rs, d[:, 1] / rs], 1), np.stack([-d[:, 1] / rs**2, d[:, 0] / rs**2], 1)], axis=1)
    jac = dh @ dd
    r = z - np.stack([rng, np.arctan2(d[:, 1], d[:, 0])], axis=1)
    r[:, 1] = _wrap_pi(r[:, 1])
    maha = np.sqrt(np.maximum(np.einsum("bi,bij,bj->b", r, info, r), 0.0))
    huber = np.where(maha <= hk, 1.0, hk / np.where(maha > 0, maha, 1.0))
    cauchy = 1.0 / (1.0 + (maha / hk) ** 2)
    wgt = np.where(np.array([f.kernel == "cauchy" for f in group]), cauchy, huber)
    w = info * wgt[:, None, None]
    jac[~ok], r[~ok], w[~ok] = 0.0, 0.0, 0.0
    return jac, r, w


def _linearized(group: list[tuple[Any, Any, Any]], n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Of (node, factor id, factor) triples: points (B, n, 3), factor information (B, 3n, 3n)
    and vectors (B, 3n); None if a factor has more than 3 residual rows."""
    b = len(group)
    pts = np.array([[node.point(k) for k in f.keys] for node, _, f in group]).reshape(b, n, 3)
    jac = np.zeros((b, 3, 3 * n))
    res = np.zeros((b, 3))
    wt = np.zeros((b, 3, 3))
    rb = [i for i, (_, _, f) in enumerate(group) if n == 2 and isinstance(f, RangeBearingFactor)]
    if rb:
        j, r, w = _range_bearing([group[i][2] for i in rb], pts[rb])
        jac[rb, :2], res[rb, :2], wt[rb, :2, :2] = j, r, w
    done = set(rb)
    for i, (_, _, f) in enumerate(group):
        if i in done:
            continue
        j, r, w = f.linearize(list(pts[i]))
        m = len(r)
        if m > 3:
            return None
        jac[i, :m] = j
        res[i, :m] = r
        wt[i, :m, :m] = w
    jw = np.einsum("bmi,bmn->bin", jac, wt)
    return pts, np.einsum("bin,bnj->bij", jw, jac), np.einsum("bin,bn->bi", jw, res)


def _incoming(group: list[tuple[Any, Any, Any]], pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each two-pose factor's variable-to-factor messages, slot s of (B, 2, ...): information
    (3, 3) and vector (3,) about the factor's linearization point of that variable (zero when
    none has been received)."""
    b = len(group)
    lam_in = np.zeros((b, 2, 3, 3))
    mean_in = pts.copy()
    at_in = pts[..., 2].copy()  # the headings the means are unwrapped next to
    own_rows: list[tuple[int, int]] = []
    own_b, own_m = [], []
    for i, (node, fid, f) in enumerate(group):
        for s_, k in enumerate(f.keys):
            if k in node.x0:
                bel = node.beliefs[k]
                m = node.f2v.get((fid, k))
                if m is None:
                    lam_in[i, s_] = bel.lam
                    mean_in[i, s_] = bel.mean
                    at_in[i, s_] = bel.at_heading
                else:
                    own_rows.append((i, s_))
                    own_b.append(bel)
                    own_m.append(m)
            else:
                m = node.remote_v2f.get((fid, k))
                if m is not None:
                    lam_in[i, s_] = m.lam
                    mean_in[i, s_] = m.mean
                    at_in[i, s_] = m.at_heading
    if own_rows:
        mean, lam = subtract_batch(own_b, own_m)
        rows = np.array(own_rows)
        lam_in[rows[:, 0], rows[:, 1]] = lam
        mean_in[rows[:, 0], rows[:, 1]] = mean
        at_in[rows[:, 0], rows[:, 1]] = [b.mean[2] for b in own_b]  # a cavity is computed at its belief
    d = mean_in - pts
    d[..., 2] = heading_offset(mean_in[..., 2], at_in, pts[..., 2])
    return lam_in, np.einsum("bsij,bsj->bsi", lam_in, d)


def factor_messages(node: Any) -> dict[tuple[Any, Any], Gaussian]:
    """Every own factor's message to each of its variables, (factor id, key) -> Gaussian, in
    the order of the factors and their keys (as :meth:`~.gbp.GBPNode.update_factors` wants)."""
    return factor_messages_many([node])[0]


def factor_messages_many(nodes: list[Any]) -> list[dict[tuple[Any, Any], Gaussian]]:
    """:func:`factor_messages` of several nodes, stacked over all their factors together."""
    groups: dict[int, list[tuple[Any, Any, Any]]] = {1: [], 2: []}
    rest: list[tuple[Any, Any, Any]] = []
    for node in nodes:
        for fid, f in node.factors.items():
            groups.get(len(f.keys), rest).append((node, fid, f))
    msgs: dict[int, dict[tuple[Any, Any], Gaussian]] = {id(node): {} for node in nodes}
    one = groups[1]
    if one:
        lin = _linearized(one, 1)
        if lin is None:
            rest += one
        else:
            pts, lam_f, eta_f = lin
            mean, lam = from_information_batch(pts[:, 0], eta_f, lam_f)
            for i, (node, fid, f) in enumerate(one):
                msgs[id(node)][(fid, f.keys[0])] = Gaussian(mean[i], lam[i], float(pts[i, 0, 2]))
    two = groups[2]
    if two:
        lin = _linearized(two, 2)
        if lin is None:
            rest += two
        else:
            pts, lam_f, eta_f = lin
            lam_in, eta_in = _incoming(two, pts)
            eye = np.eye(3)
            out = []
            for t in (0, 1):
                o = 1 - t
                ts, os_ = slice(3 * t, 3 * t + 3), slice(3 * o, 3 * o + 3)
                loo = lam_f[:, os_, os_] + lam_in[:, o]
                lto = lam_f[:, ts, os_]
                eo = eta_f[:, os_] + eta_in[:, o]
                scale = np.maximum(np.trace(loo, axis1=1, axis2=2), 1e-30)
                rhs = np.concatenate([np.swapaxes(lto, 1, 2), eo[:, :, None]], axis=2)
                sol = np.linalg.solve(loo + 1e-9 * scale[:, None, None] * eye, rhs)
                lt = lam_f[:, ts, ts] - lto @ sol[:, :, :3]
                et = eta_f[:, ts] - np.einsum("bij,bj->bi", lto, sol[:, :, 3])
                out.append(from_information_batch(pts[:, t], et, lt))
            for i, (node, fid, f) in enumerate(two):
                m = msgs[id(node)]
                for t in (0, 1):
                    m[(fid, f.keys[t])] = Gaussian(out[t][0][i], out[t][1][i], float(pts[i, t, 2]))
    for node, fid, f in rest:
        msgs[id(node)].update(factor_messages_loop(node, [(fid, f)]))
    return [{(fid, k): msgs[id(n)][(fid, k)] for fid, f in n.factors.items() for k in f.keys} for n in nodes]


def factor_messages_loop(node: Any, items: list[tuple[Any, Any]] | None = None) -> dict[tuple[Any, Any], Gaussian]:
    """The same messages one factor at a time (``items``: (factor id, factor) pairs; default
    every own factor)."""
    new: dict[tuple[Any, Any], Gaussian] = {}
    for fid, f in items if items is not None else node.factors.items():
        keys = f.keys
        pts = [node.point(k) for k in keys]
        j, r, w = f.linearize(pts)
        lam_f = j.T @ w @ j
        eta_f = j.T @ w @ r
        n = len(keys)
        inc = [
            subtract(node.beliefs[k], node.f2v.get((fid, k))) if k in node.x0 else node.remote_v2f.get((fid, k))
            for k in keys
        ]
        for t, k in enumerate(keys):
            ts = slice(3 * t, 3 * t + 3)
            if n == 1:
                lt, et = lam_f, eta_f
            else:
                lam, eta = lam_f.copy(), eta_f.copy()
                for i, m in enumerate(inc):
                    if i != t and m is not None:
                        sl = slice(3 * i, 3 * i + 3)
                        lam[sl, sl] += m.lam
                        eta[sl] += m.eta_about(pts[i])
                o = [q for q in range(3 * n) if not (3 * t <= q < 3 * t + 3)]
                loo = lam[np.ix_(o, o)]
                lto = lam[ts][:, o]
                scale = max(float(np.trace(loo)), 1e-30)
                sol = np.linalg.solve(loo + 1e-9 * scale * np.eye(len(o)), np.column_stack([lto.T, eta[o]]))
                lt = lam[ts, ts] - lto @ sol[:, :3]
                et = eta[ts] - lto @ sol[:, 3]
            new[(fid, k)] = from_information(pts[t], et, lt)
    return new
