"""Every numeric and path flag of every ``swarm-fg`` subcommand, given bad values (nan, inf,
-1, 0 where it must be positive, 1e308, huge integers, empty text, /dev/zero and FIFOs as
inputs, folders as files): each ends in a one-line error or a correct result, within a time
limit, without a traceback, and a failing command leaves existing files as they were.

The table and the runner are in tests/_bad_values.py (benchmarks/bench_faults.py runs a larger
set of values and the reported reproductions).
"""

from __future__ import annotations

import time

import pytest

pytest.importorskip("cv2")

from _bad_values import BAD, FILE_CASES, cases, make_fixtures, run_case  # noqa: E402

#: per case, s (a refusal takes milliseconds; an accepted value runs a 2-5 s simulated run)
LIMIT_S = 30.0

CASES = cases()


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    return make_fixtures(tmp_path_factory.mktemp("bad_values_inputs"))


def _failures(outcomes) -> list[str]:
    """One line per outcome that is neither a one-line refusal nor a correct result."""
    return [f"{o.value!r}: {o.result} (rc {o.rc}, {o.seconds:.1f} s): {o.stderr.strip()[-400:]}"
            for o in outcomes if o.result not in ("refused", "ok")]


@pytest.mark.parametrize("name, argv, kind", CASES, ids=[c[0] for c in CASES])
def test_a_bad_value_is_refused_in_one_line_or_handled(name, argv, kind, paths, tmp_path):
    outcomes = [run_case(name, argv, value, paths, tmp_path / f"v{i}", LIMIT_S) for i, value in enumerate(BAD[kind])]
    assert not _failures(outcomes), "\n".join(_failures(outcomes))


@pytest.mark.parametrize("name, argv, file_name, text", FILE_CASES, ids=[c[0] for c in FILE_CASES])
def test_a_bad_value_in_a_settings_registry_or_grid_file_is_refused(name, argv, file_name, text, paths, tmp_path):
    outcome = run_case(name, argv, "", paths, tmp_path, LIMIT_S, file_text=text)
    assert outcome.result == "refused", f"{outcome.result} (rc {outcome.rc}): {outcome.stderr.strip()[-400:]}"


def test_usage_errors_are_one_line_with_a_pointer_to_help(paths, tmp_path):
    for argv in (["simulate", "--no-such-flag"], ["batch"], ["calibrate", "range"], ["no-such-command"]):
        outcome = run_case(" ".join(argv), argv, "", paths, tmp_path, LIMIT_S)
        assert outcome.result == "refused" and "--help" in outcome.stderr, outcome.stderr


def test_set_consts_refuses_a_node_id_another_robot_answers_to(capsys):
    from swarm_fg.cli.main import main
    from swarm_fg.sim import SimSettings, simulate
    from swarm_fg.sim.virtual_gateway import PtyGateway

    run = simulate(SimSettings("static", 3, 2.0, seed=1))
    with PtyGateway(run.config, run.events[:10], "legacy", speed=1.0) as gw:
        gw.start()
        assert main(["send", "--port", gw.device_path, "--timeout", "0.5", "set-consts", "2", "--node-id", "3"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "already robot 3's" in err[0]
        time.sleep(0.1)
        assert not [c for c in gw.commands_received if c.name == "set_consts"]
