"""After a set-consts, the host's record of the robot's constants and the simulator pty's DUMP
reply both hold the written constants."""

from __future__ import annotations

import dataclasses
import json

import pytest

from swarm_fg.cli.main import main
from swarm_fg.core.events import Command
from swarm_fg.io.serial_transport import SerialSource
from swarm_fg.sim.virtual_gateway import PtyGateway, robot_eeprom


@pytest.fixture(scope="module")
def run():
    from swarm_fg.sim import SimSettings, simulate

    return simulate(SimSettings("circle", 3, 5.0, seed=2))


@pytest.mark.parametrize("protocol", ["v2", "legacy"])
def test_set_consts_updates_the_host_record_and_a_later_dump(run, protocol, capsys):
    with PtyGateway(run.config, run.events[:10], protocol, speed=1.0) as gw:
        gw.start()
        before = robot_eeprom(run.config, 2)
        assert before.freq_hz != 1800
        written = dataclasses.replace(before, freq_hz=1800, attraction=1.5)
        src = SerialSource(gw.device_path, run.config, protocol, idle_timeout_s=5.0)
        try:
            src.converter.eeprom[2] = before  # as a DUMP at the session's start left it
            src.send(Command(0.0, 2, "set_consts"), written)
            if protocol == "v2":  # recorded at the robot's OK
                assert src.converter.eeprom[2] == before
                for _ in src:
                    if src.pending_commands == 0:
                        break
            # the host's record (StreamConverter: AUTO motion, range calibration) is the written one
            assert src.converter.eeprom[2] == written
            # playback (its first frames are the session-start DUMP replies, the run's constants) is over
            # before the next reader opens the port: a legacy DUMP reply carries no sequence number, so a
            # stale one still on its way would be taken for the answer
            assert gw.join(5.0)
        finally:
            src.close()
        # the simulated robot answers a later DUMP with what was written
        assert main(["send", "--port", gw.device_path, "--protocol", protocol, "--json", "dump", "2"]) == 0
        dumped = json.loads(capsys.readouterr().out)
        assert dumped["2"]["freq_hz"] == 1800 and dumped["2"]["attraction"] == pytest.approx(1.5)
        assert 2 in gw.eeprom_written
        # another robot still answers with the run's constants
        assert main(["send", "--port", gw.device_path, "--protocol", protocol, "--json", "dump", "3"]) == 0
        assert json.loads(capsys.readouterr().out)["3"]["freq_hz"] == robot_eeprom(run.config, 3).freq_hz
