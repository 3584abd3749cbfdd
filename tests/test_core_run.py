"""RunLog.from_events: a mixed event stream split into the typed streams, each time-ordered."""

from __future__ import annotations

import pytest

from swarm_fg.core.errors import InputError
from swarm_fg.core.events import (Command, Detection, GroundTruth, Odometry, PoseEstimate, RawSerial, RobotInfo,
                                  RunConfig, Scan)
from swarm_fg.core.run import RunLog
from swarm_fg.io.log import read_log, write_log

CONFIG = RunConfig(robots=(RobotInfo(1, bin=0), RobotInfo(2, bin=1)))


def _events() -> list:
    return [
        Odometry(0.5, 1, 0.1, 0.0),
        GroundTruth(0.2, 1, 0.0, 0.0, 0.0),
        Odometry(0.1, 2, 0.2, 0.0),
        Scan(0.4, 1, (Detection(0.3, 1.0, 0.5, 2),)),
        Odometry(0.1, 1, 0.3, 0.0),  # same time as robot 2's: keeps its place after it
        Command(0.3, 1, "stop"),
        RawSerial(0.0, b"\x01\x02"),
        PoseEstimate(0.6, 1, 0.0, 0.0, 0.0, "isam2"),
        PoseEstimate(0.2, 1, 0.0, 0.0, 0.0, "isam2"),
        PoseEstimate(0.2, 2, 0.0, 0.0, 0.0, "batch"),
    ]


def test_from_events_splits_and_orders_each_stream():
    run = RunLog.from_events(CONFIG, iter(_events()))
    assert run.config == CONFIG
    assert [(e.t, e.robot) for e in run.odometry] == [(0.1, 2), (0.1, 1), (0.5, 1)]
    assert [e.t for e in run.scans] == [0.4] and [e.t for e in run.ground_truth] == [0.2]
    assert [e.name for e in run.commands] == ["stop"] and [e.data for e in run.raw_serial] == [b"\x01\x02"]
    assert {m: [e.t for e in es] for m, es in run.estimates.items()} == {"isam2": [0.2, 0.6], "batch": [0.2]}


def test_from_events_equals_a_written_and_read_log(tmp_path):
    events = [e for e in _events() if not isinstance(e, PoseEstimate)]
    write_log(tmp_path / "run.mcap", CONFIG, events)
    back = read_log(tmp_path / "run.mcap")
    run = RunLog.from_events(CONFIG, events)
    for stream in ("odometry", "scans", "ground_truth", "commands", "raw_serial"):
        assert list(getattr(run, stream)) == list(getattr(back, stream)), stream


def test_from_events_refuses_what_is_not_an_event():
    with pytest.raises(InputError, match="not an event"):
        RunLog.from_events(CONFIG, [Odometry(0.0, 1, 0.0, 0.0), (0.0, 1)])
