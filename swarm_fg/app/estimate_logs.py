"""Ready-made estimates to score: the ``/estimates/<method>`` channels of estimate logs, checked to
be of the run scored (``swarm-fg compare --estimates``)."""

from __future__ import annotations

__all__ = ["load_estimates", "check_same_run"]


def check_same_run(path: str, config, run_config) -> None:
    """InputError when the estimate log's stored run configuration ``config`` is not of the run
    scored (``run_config``): other robots, or a different source, scenario or seed where both say."""
    from ..core.errors import InputError

    ids, run_ids = sorted(config.robot_ids), sorted(run_config.robot_ids)
    if ids != run_ids:
        raise InputError(f"{path} estimates robots {ids}, the run has robots {run_ids}: not an estimate of this run")
    for name, unset in (("source", "unknown"), ("scenario", None), ("seed", None)):
        mine, theirs = getattr(config, name), getattr(run_config, name)
        if mine != unset and theirs != unset and mine != theirs:
            raise InputError(
                f"{path} was estimated on a run with {name} {mine!r}, this run has {name} {theirs!r}: "
                "not an estimate of this run"
            )


def load_estimates(paths: list[str], taken: set[str], run_config=None) -> dict:
    """Read every ``/estimates/<method>`` of the given logs as SwarmEstimates, named uniquely;
    with ``run_config``, refuse a log whose stored configuration is of another run."""
    from ..core.errors import InputError
    from ..core.estimate import SwarmEstimate
    from ..io.log import read_log

    out = {}
    for path in paths:
        log = read_log(path)
        if not log.estimates:
            raise InputError(f"{path} holds no estimates (/estimates/<method> channels)")
        if run_config is not None:
            check_same_run(path, log.config, run_config)
        for method, events in log.estimates.items():
            name = method
            if name in taken or name in out:
                name = f"{method}@{path.rsplit('/', 1)[-1]}"
            out[name] = SwarmEstimate.from_pose_events(method, events)
    return out
