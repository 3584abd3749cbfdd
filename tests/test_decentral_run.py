"""Every robot on its own data plus radio messages (swarm_fg.decentral.runner) on a simulated flock."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from _shared_runs import shared_run

from swarm_fg.core.events import GroundTruth
from swarm_fg.decentral.runner import run_decentral
from swarm_fg.decentral.scoring import score_view, truth_lookup
from swarm_fg.sim import SimSettings
from swarm_fg.sim.radio import RadioSettings


@pytest.fixture(scope="module")
def flock():
    return shared_run(SimSettings("flock", 4, 20.0, seed=1))


def _view_rms(sim, run, after_s=10.0):
    at = truth_lookup([e for e in sim.events if isinstance(e, GroundTruth)])
    scores = [score_view(v.entries, at) for v in run.views if v.t >= after_s]
    return [float(np.sqrt(np.mean(s.errors_m**2))) for s in scores if s is not None]


def test_views_of_the_neighbourhood_are_accurate_and_within_the_bandwidth(flock):
    run = run_decentral(flock, seed=1)
    rms = _view_rms(flock, run)
    assert len(rms) == 44  # 4 robots x 11 views, each with every robot in it
    assert all(len(v.entries) == 4 for v in run.views if v.t >= 10.0)
    # measured 0.031 / 0.013 / 0.027 m (seeds 1-3)
    assert np.mean(rms) < 0.047
    assert max(run.bits_per_s.values()) < 300_000 / 4  # measured 3.8 kbit/s of the 75 kbit/s budget


def test_without_radio_contact_a_robot_knows_only_itself(flock):
    # the first 6 s suffice: with the default radio every robot's view holds others from 2 s on
    short = replace(flock, events=[e for e in flock.events if e.t < 6.0])
    run = run_decentral(short, radio=RadioSettings(range_m=0.01, fade_m=0.0), seed=1)
    assert run.radio_stats["delivered"] == 0 and run.radio_stats["sent"] > 0
    assert len(run.views) >= 16  # 4 robots x 5 views
    anchor = min(r.id for r in flock.config.robots)
    # the anchor knows itself; the others, never placed in the shared frame, report nothing
    assert all(list(v.entries) == ([v.observer] if v.observer == anchor else []) for v in run.views)
