"""``GatewayLink.dump`` over v2 takes a robot's answer to *this* DUMP: its newest CONFIG at its
ACK of the DUMP's sequence number (the firmware sends CONFIG, then the ACK), not a CONFIG that
was already on its way (a reboot, another host's DUMP, a session-start dump being replayed)."""

from __future__ import annotations

import dataclasses

from swarm_fg.app.gateway import GatewayLink
from swarm_fg.protocol import legacy, v2
from swarm_fg.protocol.legacy import EepromData


class ScriptedPort:
    """A serial port whose replies to the first write are ``answer(seq)`` (bytes), read in pieces."""

    def __init__(self, answer):
        self.answer = answer
        self.pending = b""
        self.written: list[bytes] = []

    @property
    def in_waiting(self) -> int:
        return len(self.pending)

    def write(self, data: bytes) -> None:
        self.written.append(data)
        if len(self.written) == 1:
            (frame,) = v2.V2Decoder().feed(data)
            self.pending += self.answer(frame.seq)

    def flush(self) -> None:
        pass

    def read(self, n: int) -> bytes:
        out, self.pending = self.pending[:7], self.pending[7:]
        return out


OLD = EepromData(node_id=2, freq_hz=1000)
NEW = dataclasses.replace(OLD, freq_hz=1800)


def _config(robot: int, data: EepromData, seq: int) -> bytes:
    return v2.encode_message(v2.Config(data), robot, 1, seq, 1000)


def _ack(robot: int, acked: int, seq: int) -> bytes:
    return v2.encode_message(v2.Ack(acked, legacy.Cmd.DUMP), robot, 1, seq, 2000)


def test_a_config_before_the_answer_is_not_taken_for_it():
    port = ScriptedPort(lambda s: _config(2, OLD, 10) + _config(2, NEW, 11) + _ack(2, s, 12))
    assert GatewayLink(port, "v2").dump(2, 2.0) == {2: NEW}


def test_an_ack_of_another_dump_does_not_end_the_wait():
    port = ScriptedPort(
        lambda s: _config(2, OLD, 10) + _ack(2, (s + 1) & 0xFFFF, 11) + _config(2, NEW, 12) + _ack(2, s, 13)
    )
    assert GatewayLink(port, "v2").dump(2, 2.0) == {2: NEW}


def test_a_config_after_its_ack_counts_when_none_came_before():
    port = ScriptedPort(lambda s: _ack(2, s, 10) + _config(2, NEW, 11))
    assert GatewayLink(port, "v2").dump(2, 2.0) == {2: NEW}


def test_broadcast_keeps_each_robots_answer_and_a_robot_whose_ack_was_lost():
    three = dataclasses.replace(OLD, node_id=3, freq_hz=1400)
    port = ScriptedPort(
        lambda s: (
            _config(2, OLD, 10) + _config(2, NEW, 11) + _ack(2, s, 12) + _config(2, OLD, 13) + _config(3, three, 20)
        )
    )
    assert GatewayLink(port, "v2").dump(0, 0.3) == {2: NEW, 3: three}
