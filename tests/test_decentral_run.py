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
    # measured 0.031 / 0.013 / 0.031 m (seeds 1-3)
    assert np.mean(rms) < 0.047
    assert max(run.bits_per_s.values()) < 300_000 / 4  # measured 7.1 kbit/s of the 75 kbit/s budget


def test_without_radio_contact_a_robot_knows_only_itself(flock):
    # the first 6 s suffice: with the default radio every robot's view holds others from 2 s on
    short = replace(flock, events=[e for e in flock.events if e.t < 6.0])
    run = run_decentral(short, radio=RadioSettings(range_m=0.01, fade_m=0.0), seed=1)
    assert run.radio_stats["delivered"] == 0 and run.radio_stats["sent"] > 0
    assert len(run.views) >= 16  # 4 robots x 5 views
    anchor = min(r.id for r in flock.config.robots)
    # the anchor knows itself; the others, never placed in the shared frame, report nothing
    assert all(list(v.entries) == ([v.observer] if v.observer == anchor else []) for v in run.views)


def test_time_slots_keep_the_robots_packets_apart(flock):
    from swarm_fg.decentral.robot import DecentralSettings

    aloha = run_decentral(flock, settings=DecentralSettings(tdma_slots=0), seed=1)
    slots = run_decentral(flock, settings=DecentralSettings(tdma_slots=32), seed=1)
    assert aloha.radio_stats["collision"] > 0  # random instants: packets overlap now and then
    assert slots.radio_stats["collision"] == 0  # 4 robots, 4 slots of their own
    rate = {k: r.radio_stats["delivered"] / r.radio_stats["sent"] for k, r in (("aloha", aloha), ("slots", slots))}
    assert rate["slots"] > rate["aloha"]


def test_send_times_in_slots_and_at_random():
    from swarm_fg.decentral.cell_radio import send_time

    # in slots: every packet of robot 37 at the start of slot 37 mod 32 = 5 of the round at 10 s
    assert send_time(10.0, 0.5, 1, 37, 20, 0, 32) == pytest.approx(10.0 + 0.5 * 5 / 32)
    assert send_time(10.0, 0.5, 1, 37, 20, 3, 32) == send_time(10.0, 0.5, 1, 37, 20, 0, 32)
    jitter = [send_time(10.0, 0.5, 1, 37, 20, k) for k in range(50)]
    assert all(10.0 <= t < 10.45 for t in jitter) and len(set(jitter)) == 50


def test_a_round_that_overruns_its_slot_is_refused(flock):
    from swarm_fg.core.errors import InputError
    from swarm_fg.decentral.robot import DecentralSettings

    # 12 packets of 48 bytes take 19.6 ms; 64 slots of a 0.5 s round are 7.8 ms
    with pytest.raises(InputError, match="slot"):
        run_decentral(flock, settings=DecentralSettings(tdma_slots=64, records_per_round=24), seed=1)
