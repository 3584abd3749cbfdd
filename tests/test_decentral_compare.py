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
    # gbp 0.027 / 0.014 / 0.036 and 0.029 / 0.017 / 0.037 m; ci 0.103 / 0.072 / 0.075 and
    # 0.080 / 0.055 / 0.061 m; the whole run is scored once a robot is placed
    for name, err, view in (("gbp", 0.036, 0.037), ("ci", 0.103, 0.080)):
        d = s[name]
        assert d["status"] == "ok", d["message"]
        assert d["mean_position_error_m"] < 1.5 * err
        info = d["info"]
        assert set(info["view_rms_m"]) == {"2", "3", "4", "5"}
        assert info["view_rms_mean_m"] < 1.5 * view
        assert info["agreement_pairs"] > 50 and info["agreement_rms_m"] < 0.05  # measured 0.012-0.032 m
        assert 0 < info["bits_per_s_max"] < info["budget_bps"]  # measured 7.1 (gbp) / 1.9 (ci) kbit/s of 75
    assert s["ci"]["info"]["bits_per_s_max"] < s["gbp"]["info"]["bits_per_s_max"]  # fewer records per round


def test_decentral_methods_need_ground_truth_for_the_radio(log):
    bare = RunLog(log.config, odometry=log.odometry, scans=log.scans)
    s = compare_run(bare, ("ci",)).summary()["methods"]["ci"]
    assert s["status"] == "failed" and "ground truth" in s["message"]


def test_parse_methods_knows_the_decentral_methods():
    assert parse_methods("isam2,gbp,ci") == ("isam2", "gbp", "ci")
    with pytest.raises(InputError):
        parse_methods("gbp,dgp")


def test_the_report_shows_each_robots_view_error_and_bandwidth(log):
    from swarm_fg.viz.report import markdown_report

    summary = compare_run(log, ("isam2", "gbp")).summary()
    md = markdown_report(summary)
    assert "## gbp: each robot's own view" in md and "## isam2: each robot's own view" not in md
    info = summary["methods"]["gbp"]["info"]
    for rid, rms in info["view_rms_m"].items():
        assert f"| {rid} | {rms:.4f} | {info['bits_per_s'][rid]:.0f} |" in md
    assert f"against a budget of {info['budget_bps']:.0f} bit/s" in md
