"""``compare --methods gbp,ci``: the decentralized methods on a log, scored like the others."""

from __future__ import annotations

import pytest
from _shared_runs import shared_run

from swarm_fg.app.compare import compare_run, parse_methods
from swarm_fg.core.errors import InputError
from swarm_fg.core.run import RunLog
from swarm_fg.sim import SimSettings


@pytest.fixture(scope="module")
def log() -> RunLog:
    sim = shared_run(SimSettings("flock", 4, 20.0, seed=1))
    return RunLog.from_events(sim.config, sim.events)


def test_gbp_and_ci_are_scored_with_their_view_figures(log):
    s = compare_run(log, ("gbp", "ci")).summary()["methods"]
    # measured over seeds 1-3 (mean error of the robots' self-estimates, aligned; mean view RMS):
    # gbp 0.069 / 0.056 / 0.099 and 0.047 / 0.044 / 0.076 m; ci 0.095 / 0.072 / 0.076 and
    # 0.072 / 0.056 / 0.064 m; the whole run is scored, placement included
    for name, err, view in (("gbp", 0.099, 0.076), ("ci", 0.095, 0.072)):
        d = s[name]
        assert d["status"] == "ok", d["message"]
        assert d["mean_position_error_m"] < 1.5 * err
        info = d["info"]
        assert set(info["view_rms_m"]) == {"2", "3", "4", "5"}
        assert info["view_rms_mean_m"] < 1.5 * view
        assert info["agreement_pairs"] > 50 and info["agreement_rms_m"] < 0.06  # measured 0.012-0.041 m
        assert 0 < info["bits_per_s_max"] < info["budget_bps"]  # measured 3.8 (gbp) / 1.9 (ci) kbit/s of 75
    assert s["ci"]["info"]["bits_per_s_max"] < s["gbp"]["info"]["bits_per_s_max"]  # fewer records per round


def test_decentral_methods_need_ground_truth_for_the_radio(log):
    bare = RunLog(log.config, odometry=log.odometry, scans=log.scans)
    s = compare_run(bare, ("ci",)).summary()["methods"]["ci"]
    assert s["status"] == "failed" and "ground truth" in s["message"]


def test_parse_methods_knows_the_decentral_methods():
    assert parse_methods("isam2,gbp,ci") == ("isam2", "gbp", "ci")
    with pytest.raises(InputError):
        parse_methods("gbp,dgp")
