"""The swarm-fg entry point: help, one-line errors, exit codes."""

from __future__ import annotations

import subprocess
import sys

from swarm_fg.cli.main import SUBCOMMAND_MODULES, build_parser, main
from swarm_fg.core.events import Odometry, RobotInfo, RunConfig
from swarm_fg.io.log import write_log


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm_fg.cli.main", *args], capture_output=True, text=True)


def test_help_lists_every_subcommand(capsys):
    # the top-level help in a fresh interpreter (the entry point as a user runs it); each
    # subcommand's help in-process, where main() builds that subcommand's parser as it would there
    res = _run("--help")
    assert res.returncode == 0
    parser = build_parser()
    names = parser._subparsers._group_actions[0].choices.keys()
    assert "info" in names
    for name in names:
        assert name in res.stdout
        capsys.readouterr()
        assert main([name, "--help"]) == 0, capsys.readouterr().err
        assert capsys.readouterr().out.startswith(f"usage: swarm-fg {name}")


def test_a_named_subcommand_alone_is_registered_and_parses_as_with_all():
    def names(parser):
        return set(parser._subparsers._group_actions[0].choices)

    every = names(build_parser())
    assert len(every) == len(SUBCOMMAND_MODULES)
    for argv in (["send", "--port", "/dev/x", "drive", "3", "100", "-100"], ["-v", "import", "mrclam", "d", "--out", "o"]):
        alone = build_parser(argv)
        assert names(alone) == {argv[0] if argv[0] != "-v" else "import"}
        assert vars(alone.parse_args(argv)) == vars(build_parser().parse_args(argv))
    for name in every:  # every command is found from its own name
        assert names(build_parser([name, "--help"])) == {name}
    assert names(build_parser(["bogus"])) == every  # so the error lists every choice
    assert names(build_parser(["--version"])) == every


def test_every_listed_module_is_present():
    import importlib.util

    missing = [m for m in SUBCOMMAND_MODULES if importlib.util.find_spec(f"swarm_fg.cli.{m}") is None]
    assert missing == [], f"subcommand modules listed but missing: {missing}"


def test_info_smoke_and_errors(tmp_path, capsys):
    p = tmp_path / "run.mcap"
    write_log(p, RunConfig(robots=(RobotInfo(1), RobotInfo(2))), [Odometry(0.0, 1, 0.1, 0.0), Odometry(2.0, 2, 0.1, 0.0)])
    assert main(["info", str(p)]) == 0
    out = capsys.readouterr().out
    assert "robots [1, 2]" in out and "odometry" in out
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a log")
    res = _run("info", str(bad))
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "not an MCAP log" in lines[0] and "Traceback" not in res.stderr
