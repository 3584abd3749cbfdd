"""A decentralized method run on a recorded log, as a :class:`~swarm_fg.core.estimate.SwarmEstimate`
the compare report scores, with the per-robot figures of the views in its ``info``.

The simulated radio needs to know who is in range of whom: it takes the log's ground truth
positions. That is the simulator's physics (which packets arrive), not an input of any robot's
estimator, which still sees only its own odometry and scans and the payloads that reach it.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace
from typing import Any

import numpy as np

from ..core.errors import InputError
from ..core.estimate import RobotTrajectory, SwarmEstimate
from ..core.events import Event, GroundTruth, RunConfig
from ..core.run import RunLog
from ..sim.radio import RadioSettings
from ..sim.settings import SimResult
from .robot import DecentralSettings
from .runner import METHODS, DecentralRun, run_decentral
from .scoring import neighbour_agreement, score_view, truth_lookup

__all__ = ["estimate_decentral", "radio_for", "view_figures", "describe"]


def view_figures(run: DecentralRun, truth: list, warmup_s: float = 0.0) -> dict[str, Any]:
    """Per-robot RMS error (m) of each robot's aligned view, its NEES median, the neighbours'
    agreement (m, :func:`~.scoring.neighbour_agreement`) and each robot's on-air bit/s, from the
    views after ``warmup_s`` (s); JSON-able."""
    at = truth_lookup(truth)
    per: dict[int, list[float]] = defaultdict(list)
    nees: list[float] = []
    by_t: dict[float, list] = defaultdict(list)
    for v in run.views:
        if v.t < warmup_s:
            continue
        by_t[v.t].append((v.observer, v.entries))
        sc = score_view(v.entries, at)
        if sc is None:
            continue
        per[v.observer].append(float(np.sqrt(np.mean(sc.errors_m**2))))
        nees += [float(x) for x in sc.nees if np.isfinite(x)]
    agree: list[float] = []
    for t, views in by_t.items():
        pos = {j: p for j in (o for o, _ in views) if (p := at(j, t)) is not None}
        agree += neighbour_agreement(views, pos, float(run.info["range_m"]))
    view_rms = {str(j): float(np.mean(v)) for j, v in sorted(per.items())}
    bits = {str(j): float(b) for j, b in sorted(run.bits_per_s.items())}
    n = max(len(run.bits_per_s), 1)
    return {
        "view_rms_m": view_rms,
        "view_rms_mean_m": float(np.mean(list(view_rms.values()))) if view_rms else None,
        "view_nees_median": float(np.median(nees)) if nees else None,
        "agreement_rms_m": float(np.sqrt(np.mean(np.square(agree)))) if agree else None,
        "agreement_pairs": len(agree),
        "bits_per_s": bits,
        "bits_per_s_max": max(bits.values()) if bits else 0.0,
        "budget_bps": float(run.info["capacity_bps"]) / n,
        "radio": dict(run.radio_stats),
        "radio_positions": "ground truth of the log (the simulated radio's range), not an estimator input",
    }


def radio_for(log: RunLog) -> RadioSettings:
    """The simulated radio for a recorded log: the default link, its loss-free reach (m) at
    least the longest usable detection range of the log, so that robots which see each other
    can talk (the real link covers a lab; MRCLAM's cameras see to 8.6 m, while the default 2 m
    reach is the simulated flock's modelling choice)."""
    longest = max((d.range_m for sc in log.scans for d in sc.detections if d.is_usable()), default=0.0)
    base = RadioSettings()
    return replace(base, range_m=max(base.range_m, longest + base.fade_m))


def radio_addresses(config: RunConfig) -> tuple[dict[int, int], dict[int, int]] | None:
    """Radio addresses for a log whose robot ids the peer layout cannot carry (it takes 2..254;
    MRCLAM's robots are 1..5): (robot id -> address 2, 3, ... in id order, landmark id -> an id
    above every address, so that no landmark shares a robot's), or None when the ids fit as
    they are. InputError for more robots than the layout has addresses."""
    ids = sorted(r.id for r in config.robots)
    if all(2 <= i <= 254 for i in ids):
        return None
    if len(ids) > 253:
        raise InputError(f"the peer layout has 253 robot addresses; the log has {len(ids)} robots")
    robots = {rid: 2 + k for k, rid in enumerate(ids)}
    lm_ids = sorted(lm.id for lm in config.landmarks)
    landmarks = {lid: 1000 + k for k, lid in enumerate(lm_ids)}
    return robots, landmarks


def _readdressed(log: RunLog, robots: dict[int, int], landmarks: dict[int, int]) -> tuple[RunConfig, list[Event]]:
    """The log's configuration and events with robot and landmark ids replaced by ``robots`` /
    ``landmarks`` (detections of other ids keep theirs)."""
    ids = {**landmarks, **robots}
    cfg = replace(
        log.config,
        robots=tuple(replace(r, id=robots[r.id]) for r in log.config.robots),
        landmarks=tuple(replace(lm, id=landmarks[lm.id]) for lm in log.config.landmarks),
    )
    events: list[Event] = [replace(e, robot=robots.get(e.robot, e.robot)) for e in log.odometry]
    events += [replace(e, robot=robots.get(e.robot, e.robot)) for e in log.ground_truth]
    for sc in log.scans:
        dets = tuple(d if d.target is None else replace(d, target=ids.get(d.target, d.target)) for d in sc.detections)
        events.append(replace(sc, robot=robots.get(sc.robot, sc.robot), detections=dets))
    return cfg, events


def estimate_decentral(
    log: RunLog,
    method: str,
    radio: RadioSettings | None = None,
    seed: int = 0,
    warmup_s: float = 0.0,
    landmarks: bool = False,
) -> SwarmEstimate:
    """Run the per-robot estimator ``method`` ("gbp" or "ci") of every robot of ``log`` over
    the simulated radio (:func:`radio_for` unless ``radio``); each robot's trajectory is its own
    estimate of itself at the view instants (1 s), in the shared frame (x forward, y left, CCW;
    m, rad), with covariances. The log's own sensor and odometry model
    (``config.params["estimator_defaults"]``, e.g. MRCLAM's) sets the robots' noise
    (:meth:`DecentralSettings.from_estimator_defaults`). ``landmarks``: landmark mode (gbp
    only; the log's landmarks fix the frame). InputError for a log without ground truth (the
    radio needs positions), an unknown method, or landmark mode without landmarks or with ci."""
    if method not in METHODS:
        raise InputError(f"unknown decentralized method {method!r}; choose from {','.join(METHODS)}")
    if not log.ground_truth:
        raise InputError(
            f"{method} runs the robots over the simulated radio, which needs the log's ground truth positions"
        )
    if landmarks and method != "gbp":
        raise InputError(f"the {method} robots have no landmark mode; run it without landmarks")
    addresses = radio_addresses(log.config)
    events: list[Event]
    if addresses is None:
        config, events = log.config, [*log.odometry, *log.scans, *log.ground_truth]
        back = {r.id: r.id for r in config.robots}
    else:
        config, events = _readdressed(log, *addresses)
        back = {a: rid for rid, a in addresses[0].items()}
    events.sort(key=lambda e: e.t)
    settings = DecentralSettings.from_estimator_defaults(log.config.params.get("estimator_defaults"), landmarks)
    run = run_decentral(
        SimResult(config, events),
        settings=settings,
        radio=radio or radio_for(log),
        seed=seed,
        method=method,
        landmarks=landmarks,
    )
    rows: dict[int, list[tuple[float, np.ndarray, np.ndarray]]] = defaultdict(list)
    for v in run.views:
        own = v.entries.get(v.observer)
        if own is None:
            continue
        t, m, c = own
        if not rows[v.observer] or t > rows[v.observer][-1][0] + 1e-9:
            rows[v.observer].append((float(t), np.asarray(m, dtype=float), np.asarray(c, dtype=float)))
    trajectories = {
        back[rid]: RobotTrajectory(
            back[rid],
            np.array([r[0] for r in rs]),
            np.array([r[1] for r in rs]),
            np.array([r[2] for r in rs]),
        )
        for rid, rs in rows.items()
        if rs
    }
    info = view_figures(run, [e for e in events if isinstance(e, GroundTruth)], warmup_s)
    for per_robot in ("view_rms_m", "bits_per_s"):
        info[per_robot] = {str(back[int(a)]): v for a, v in info[per_robot].items()}
    info["method"] = method
    info["mode"] = "landmark" if landmarks else "relative"
    return SwarmEstimate(f"decentral-{method}", trajectories, info=info)


def describe(name: str, info: dict[str, Any]) -> str:
    """One line of a decentralized method's view figures (``info`` of :func:`estimate_decentral`)."""

    def f(x: Any, nd: int = 4) -> str:
        return "-" if x is None else f"{x:.{nd}f}"

    per = ", ".join(f"{j} {f(v)}" for j, v in (info.get("view_rms_m") or {}).items())
    return (
        f"{name}: each robot's view RMS (m, aligned) {per}; neighbours' agreement {f(info.get('agreement_rms_m'))} m "
        f"over {info.get('agreement_pairs', 0)} pairs; at most {f(info.get('bits_per_s_max'), 0)} bit/s per robot "
        f"(budget {f(info.get('budget_bps'), 0)}); who hears whom from the log's ground truth"
    )
