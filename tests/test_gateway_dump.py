"""``GatewayLink.dump`` and ``command`` against robots that answer as the firmware does
(``firmware/robot/robot.ino``, handleCommand): a DUMP is answered with CONFIG and then the ACK
of its sequence number, back to back. The answer is that CONFIG, never one already on its way
(a boot, another host's DUMP, a session-start dump being replayed); a lost answer is asked
for again with a new sequence number; a refused command is an error."""

from __future__ import annotations

import dataclasses
import threading
import time

import pytest

from swarm_fg.app.gateway import GatewayLink
from swarm_fg.core.errors import ProtocolError
from swarm_fg.core.events import Command
from swarm_fg.io.serial_transport import SerialSource
from swarm_fg.protocol import legacy, v2
from swarm_fg.protocol.legacy import EepromData

OLD = EepromData(node_id=2, freq_hz=1000)
NEW = dataclasses.replace(OLD, freq_hz=1800)


class Robots:
    """A serial port to robots: each command the host writes is answered by ``script(n, seq)``
    (n = how many commands came before it), a list of (robot, message or None) whose frames get
    each robot's next frame sequence number (None: a frame lost on the radio, its number used)."""

    def __init__(self, script, gap_s: float = 0.0):
        self.script = script
        self.gap_s = gap_s  # between two robots' answers (a broadcast's spread)
        self.pending = b""
        self.later: list[tuple[float, bytes]] = []
        self.commands: list[v2.Frame] = []
        self.seq: dict[int, int] = {}
        self.lock = threading.Lock()

    @property
    def in_waiting(self) -> int:
        self._release()
        return len(self.pending)

    def _release(self) -> None:
        with self.lock:
            now = time.monotonic()
            while self.later and self.later[0][0] <= now:
                self.pending += self.later.pop(0)[1]

    def write(self, data: bytes) -> None:
        for frame in v2.V2Decoder().feed(data):
            t, last_robot = time.monotonic(), None
            for robot, msg in self.script(len(self.commands), frame.seq):
                if last_robot is not None and robot != last_robot:
                    t += self.gap_s
                last_robot = robot
                s = self.seq.get(robot, 100)
                self.seq[robot] = (s + 1) & 0xFFFF
                if msg is not None:
                    with self.lock:
                        self.later.append((t, v2.encode_message(msg, robot, v2.HOST_ID, s, 1000)))
            self.commands.append(frame)

    def flush(self) -> None:
        pass

    def read(self, n: int) -> bytes:
        self._release()
        if not self.pending:
            time.sleep(0.002)  # a port with a read timeout
        out, self.pending = self.pending[:7], self.pending[7:]  # a few bytes at a time, as a UART delivers them
        return out


def _ack(seq: int, status: int = v2.AckStatus.OK) -> v2.Ack:
    return v2.Ack(seq, legacy.Cmd.DUMP, status)


def test_a_config_already_on_its_way_is_not_taken_for_the_answer():
    port = Robots(lambda n, s: [(2, v2.Config(OLD)), (2, v2.Config(NEW)), (2, _ack(s))])
    assert GatewayLink(port, "v2").dump(2, 2.0) == {2: NEW}
    assert len(port.commands) == 1


def test_an_ack_of_another_command_does_not_answer_the_dump():
    port = Robots(lambda n, s: [(2, v2.Config(OLD)), (2, _ack((s + 1) & 0xFFFF)), (2, v2.Config(NEW)), (2, _ack(s))])
    assert GatewayLink(port, "v2").dump(2, 2.0) == {2: NEW}


def test_a_lost_answer_is_asked_for_again_with_a_new_sequence_number():
    def script(n, s):
        if n == 0:  # an old CONFIG still on its way, the answer lost, the ACK through
            return [(2, v2.Config(OLD)), (2, None), (2, _ack(s))]
        return [(2, v2.Config(NEW)), (2, _ack(s))]

    port = Robots(script)
    assert GatewayLink(port, "v2").dump(2, 2.0) == {2: NEW}
    assert len(port.commands) == 2 and port.commands[0].seq != port.commands[1].seq


def test_a_silent_robot_gets_its_retries_then_no_answer():
    port = Robots(lambda n, s: [(2, v2.Config(OLD))] if n == 0 else [])  # a boot CONFIG, then nothing
    assert GatewayLink(port, "v2").dump(2, 0.4, retries=3) == {}
    assert len(port.commands) == 4


def test_a_broadcast_keeps_each_robots_answer_and_drops_a_lost_one():
    three = dataclasses.replace(OLD, node_id=3, freq_hz=1400)
    four = dataclasses.replace(OLD, node_id=4, freq_hz=1600)
    port = Robots(
        lambda n, s: [
            (2, v2.Config(OLD)),
            (2, v2.Config(NEW)),
            (2, _ack(s)),  # verified
            (3, v2.Config(three)),
            (3, None),  # its ACK lost: its newest CONFIG counts
            (4, v2.Config(four)),
            (4, None),
            (4, _ack(s)),  # ACKed, answer lost: the CONFIG before is not its answer
        ]
    )
    assert GatewayLink(port, "v2").dump(0, 0.3) == {2: NEW, 3: three}
    assert len(port.commands) == 1  # broadcasts are not retried


def test_a_refused_command_is_an_error_not_a_success():
    port = Robots(lambda n, s: [(2, v2.Ack(s, legacy.Cmd.SET_CONSTS, v2.AckStatus.BAD_ARGS))])
    with pytest.raises(ProtocolError, match="refused set_consts"):
        GatewayLink(port, "v2").command(Command(0.0, 2, "set_consts"), NEW, 1.0)
    ok = Robots(lambda n, s: [(2, v2.Ack(s, legacy.Cmd.SET_CONSTS))])
    assert GatewayLink(ok, "v2").command(Command(0.0, 2, "set_consts"), NEW, 1.0).startswith("acknowledged")


class LegacyPort:
    """A legacy gateway port holding a stale DUMP reply (OLD) until the input buffer is reset;
    the answer to the DUMP written is NEW."""

    def __init__(self):
        self.pending = legacy.encode_reply(2, legacy.Cmd.DUMP, OLD.pack())

    @property
    def in_waiting(self) -> int:
        return len(self.pending)

    def reset_input_buffer(self) -> None:
        self.pending = b""

    def write(self, data: bytes) -> None:
        self.pending += legacy.encode_reply(2, legacy.Cmd.DUMP, NEW.pack())

    def flush(self) -> None:
        pass

    def read(self, n: int) -> bytes:
        out, self.pending = self.pending[:7], self.pending[7:]
        return out


def test_legacy_dump_discards_what_was_waiting_before_it():
    assert GatewayLink(LegacyPort(), "legacy").dump(2, 1.0) == {2: NEW}


def test_hosts_start_their_sequence_numbers_at_random(monkeypatch):
    # the firmware drops (ACKs without executing) a command numbered like the last one it
    # executed, and remembers it across host sessions: every host starting at 0 would lose its first command
    import swarm_fg.io.serial_transport as transport
    from swarm_fg.sim import SimSettings, simulate

    stop = Command(0.0, 2, "stop")
    links = {GatewayLink(Robots(lambda n, s: []), "v2").encoder.encode(stop)[1] for _ in range(8)}
    port = Robots(lambda n, s: [])
    monkeypatch.setattr(transport, "open_serial", lambda *a, **k: port)
    config = simulate(SimSettings("circle", 3, 1.0, seed=2)).config
    for _ in range(8):
        SerialSource("/dev/null", config, "v2").send(stop)
    sessions = {f.seq for f in port.commands}
    assert len(links) > 1 and len(sessions) > 1


def test_a_new_node_id_is_acknowledged_from_the_new_address():
    # the firmware takes the new NodeID before it ACKs a SET_CONSTS
    renamed = dataclasses.replace(OLD, node_id=9)
    port = Robots(lambda n, s: [(9, v2.Ack(s, legacy.Cmd.SET_CONSTS))])
    said = GatewayLink(port, "v2").command(Command(0.0, 2, "set_consts"), renamed, 1.0)
    assert said.startswith("acknowledged by robot 9") and len(port.commands) == 1


@pytest.fixture
def session(monkeypatch):
    """A CommandSession over a SerialSource on a ``Robots`` port (the source iterated by a thread,
    as in ``track --port``): ``session(script, gap_s)``."""
    import swarm_fg.io.serial_transport as transport
    from swarm_fg.app.session import CommandSession
    from swarm_fg.sim import SimSettings, simulate

    config = simulate(SimSettings("circle", 3, 1.0, seed=2)).config  # robots 2, 3, 4
    started = []

    def make(script, gap_s=0.0):
        port = Robots(script, gap_s)
        monkeypatch.setattr(transport, "open_serial", lambda *a, **k: port)
        src = SerialSource("/dev/null", config, "v2", read_timeout_s=0.005)
        src.converter.eeprom.update({r: dataclasses.replace(OLD, node_id=r) for r in config.robot_ids})  # on record
        reader = threading.Thread(target=lambda: [None for _ in src], daemon=True)
        reader.start()
        started.append((src, reader))
        return CommandSession(src, config, say=lambda text: None), port

    yield make
    for src, reader in started:
        src.request_stop()
        reader.join(2.0)


def test_a_session_dump_takes_the_answer_not_the_record_or_a_config_on_its_way(session):
    s, _ = session(lambda n, q: [(2, v2.Config(OLD)), (2, v2.Config(NEW)), (2, _ack(q))])
    assert s.dump(2, 1.0) == {2: NEW}
    silent, _ = session(lambda n, q: [])
    assert silent.dump(2, 0.3) == {}  # no answer: not the constants on record


def test_a_session_broadcast_dump_waits_for_every_robot(session):
    three, four = (dataclasses.replace(NEW, node_id=r) for r in (3, 4))
    s, _ = session(
        lambda n, q: [
            (2, v2.Config(NEW)),
            (2, _ack(q)),
            (3, v2.Config(three)),
            (3, _ack(q)),
            (4, v2.Config(four)),
            (4, _ack(q)),
        ],
        gap_s=0.05,
    )
    assert s.dump(0, 0.5) == {2: NEW, 3: three, 4: four}


def test_a_session_re_asks_when_the_answer_was_lost(session):
    s, port = session(lambda n, q: [(2, None), (2, _ack(q))] if n == 0 else [(2, v2.Config(NEW)), (2, _ack(q))])
    assert s.dump(2, 1.0) == {2: NEW}
    assert len({f.seq for f in port.commands}) == 2


@pytest.mark.parametrize("status", [v2.AckStatus.OK, v2.AckStatus.BAD_ARGS, None])
def test_a_session_records_written_constants_only_when_the_robot_says_ok(monkeypatch, status):
    import swarm_fg.io.serial_transport as transport
    from swarm_fg.sim import SimSettings, simulate

    answer = [] if status is None else [(2, v2.Ack(0, legacy.Cmd.SET_CONSTS, status))]
    port = Robots(lambda n, q: [(r, dataclasses.replace(m, acked_seq=q)) for r, m in answer])
    monkeypatch.setattr(transport, "open_serial", lambda *a, **k: port)
    config = simulate(SimSettings("circle", 3, 1.0, seed=2)).config
    src = SerialSource("/dev/null", config, "v2", read_timeout_s=0.005, command_timeout_s=0.05, idle_timeout_s=0.5)
    src.converter.eeprom[2] = OLD
    src.send(Command(0.0, 2, "set_consts"), NEW)
    for _ in src:
        if src.pending_commands == 0:
            break
    assert src.converter.eeprom[2] == (NEW if status == v2.AckStatus.OK else OLD)
