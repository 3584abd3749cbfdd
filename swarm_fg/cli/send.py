"""``swarm-fg send --port DEVICE ACTION``: send one command to robots through the gateway.

Actions: ``drive ROBOT RIGHT LEFT`` (firmware speed units, positive = forward, |s| <= 1024),
``stop ROBOT``, ``auto ROBOT``, ``dump [ROBOT]`` (print each robot's EEPROM constants; 0 =
all), ``set-consts ROBOT [--field value ...]`` (dumps the robot, changes the given fields,
writes them back). ROBOT 0 is broadcast. v2 commands wait for the robot's acknowledgement
(retrying); legacy robots do not acknowledge. Invalid values are refused before anything is
sent.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from typing import Any

from . import _values as _v

__all__ = ["register", "run"]

_U32 = 0xFFFFFFFF
#: (field, argparse type: the range its EEPROM field holds, help)
_FIELDS = (
    ("node_id", _v.int_in(2, 254), "new radio node id (2..254; not another robot's)"),
    ("target_separation_cm", _v.int_in(0, _U32), "behaviour: desired spacing, cm"),
    ("attraction", _v.float32, "behaviour: AttractionConst"),
    ("repulsion", _v.float32, "behaviour: RepulsionConst"),
    ("sensor_calib1", _v.float32, "range power law A (cm), SensorCalib1"),
    ("sensor_calib2", _v.float32, "range power law 1/B, SensorCalib2"),
    ("angular_velocity_const", _v.int_in(0, _U32), "behaviour: speed units per rad"),
    ("linear_velocity_const", _v.int_in(0, _U32), "behaviour: speed units per force unit"),
    ("freq_hz", _v.int_in(733, 20000), "IR beacon frequency, Hz (733..20000)"),
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("send", help="send a command (drive/stop/auto/dump/set-consts) through the gateway", description=__doc__)
    p.add_argument("--port", required=True, help="gateway serial device, e.g. /dev/ttyACM0 or a simulator's /dev/pts/N")
    p.add_argument("--protocol", choices=("legacy", "v2"), default="legacy", help="gateway protocol (default: legacy)")
    p.add_argument("--baud", type=_v.positive_int(10**8), default=115200, help="baud rate (USB CDC ignores it; default 115200)")
    p.add_argument("--timeout", type=_v.positive_float(3600.0), default=1.0, help="seconds to wait for replies/acknowledgements (default 1.0)")
    p.add_argument("--json", action="store_true", help="print replies as JSON")
    acts = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    d = acts.add_parser("drive", help="set both wheel speeds (manual mode)")
    d.add_argument("robot", type=_v.int_in(0, 254), help="robot id (0 = all)")
    d.add_argument("right", type=_v.int_in(-2**31, 2**31 - 1), help="right wheel, speed units (-1024..1024)")
    d.add_argument("left", type=_v.int_in(-2**31, 2**31 - 1), help="left wheel, speed units (-1024..1024)")
    for name, text in (("stop", "stop the wheels (legacy: DRIVE 0 0)"), ("auto", "run the on-board attraction/repulsion behaviour")):
        a = acts.add_parser(name, help=text)
        a.add_argument("robot", type=_v.int_in(0, 254), help="robot id (0 = all)")
    du = acts.add_parser("dump", help="print robots' EEPROM constants")
    du.add_argument("robot", type=_v.int_in(0, 254), nargs="?", default=0, help="robot id (default 0 = all)")
    sc = acts.add_parser("set-consts", help="change EEPROM constants of one robot")
    sc.add_argument("robot", type=_v.int_in(2, 254), help="robot id (not 0)")
    for name, typ, text in _FIELDS:
        sc.add_argument("--" + name.replace("_", "-"), dest=name, type=typ, default=None, help=text)
    sc.add_argument("--verbose", dest="verbose_on", action=argparse.BooleanOptionalAction, default=None,
                    help="stream target lists over the radio")
    p.set_defaults(func=run)


def _validate(args: argparse.Namespace) -> Any:
    from ..core.errors import ProtocolError
    from ..core.events import Command
    from ..protocol.legacy import validate_speed

    if not (args.timeout > 0 and math.isfinite(args.timeout)):
        raise ProtocolError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    robot = args.robot
    if robot == 1 or not 0 <= robot <= 254:
        raise ProtocolError(f"robot id {robot} is not a robot address (0 = broadcast, 2..254)")
    if args.action == "drive":
        return Command(0.0, robot, "drive", validate_speed(args.right, "right speed"), validate_speed(args.left, "left speed"))
    if args.action == "set-consts":
        if robot == 0:
            raise ProtocolError("set-consts goes to one robot (its id, not 0)")
        if args.freq_hz is not None and not 733 <= args.freq_hz <= 20000:
            raise ProtocolError(f"beacon frequency {args.freq_hz} Hz is outside 733..20000 (the beacon timer is 16-bit)")
        if args.node_id is not None and not 2 <= args.node_id <= 254:
            raise ProtocolError(f"node id {args.node_id} must be 2..254")
        # the firmware computes range = pow(m / SensorCalib1, SensorCalib2): 1, 1 is its "uncalibrated" identity
        if args.sensor_calib1 is not None and not args.sensor_calib1 > 0:
            raise ProtocolError(f"--sensor-calib1 (A, cm) must be > 0, got {args.sensor_calib1}")
        if args.sensor_calib2 is not None and args.sensor_calib2 == 0:
            raise ProtocolError("--sensor-calib2 (1/B) must be nonzero (0 makes every range 1 cm)")
        for name in ("angular_velocity_const", "linear_velocity_const"):
            value = getattr(args, name, None)
            if value is not None and value <= 0:
                raise ProtocolError(f"--{name.replace('_', '-')} must be > 0 (the behaviour would not move), got {value}")
        return Command(0.0, robot, "set_consts")
    return Command(0.0, robot, args.action)


class _Link:
    """Minimal request/reply helper over an open port (no registry needed)."""

    def __init__(self, ser: Any, protocol: str) -> None:
        from ..protocol import legacy, v2
        from ..protocol.commands import CommandEncoder

        self.ser = ser
        self.protocol = protocol
        self.encoder = CommandEncoder(protocol, first_seq=int(time.monotonic() * 1000) & 0xFFFF)
        self.dec: Any = v2.V2Decoder() if protocol == "v2" else legacy.LegacyDecoder()

    def write(self, data: bytes) -> None:
        self.ser.write(data)
        self.ser.flush()

    def read_frames(self, until: float) -> list[Any]:
        out: list[Any] = []
        while time.monotonic() < until:
            data = self.ser.read(max(1, self.ser.in_waiting))
            if data:
                out += self.dec.feed(data)
                if out:
                    return out
        return out

    def dump(self, robot: int, timeout_s: float) -> dict[int, Any]:
        from ..core.events import Command
        from ..protocol import legacy, v2

        data, _ = self.encoder.encode(Command(0.0, robot, "dump"))
        self.write(data)
        found: dict[int, Any] = {}
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for f in self.read_frames(end):
                if self.protocol == "legacy" and isinstance(f, legacy.ReplyFrame) and f.cmd == legacy.Cmd.DUMP:
                    found[f.sender] = legacy.EepromData.unpack(f.payload)
                elif self.protocol == "v2":
                    msg = v2.parse_message(f)
                    if isinstance(msg, v2.Config):
                        found[f.src] = msg.data
            if robot != 0 and robot in found:
                break
        return found

    def command(self, cmd: Any, eeprom: Any, timeout_s: float, retries: int = 3) -> str:
        from ..core.errors import ProtocolError
        from ..protocol import v2
        from ..protocol.commands import CommandLink

        data, seq = self.encoder.encode(cmd, eeprom)
        self.write(data)
        if self.protocol == "legacy":
            return "sent (legacy robots do not acknowledge)"
        if cmd.robot == 0:
            return "broadcast sent (broadcasts are not retried)"
        link = CommandLink(timeout_s=max(0.05, timeout_s / (retries + 1)), max_retries=retries)
        t0 = time.monotonic()
        link.sent(seq, cmd.robot, data, 0.0)
        while link.pending:
            for again in link.poll(time.monotonic() - t0):
                self.write(again)
            for f in self.read_frames(time.monotonic() + 0.02):
                msg = v2.parse_message(f)
                if isinstance(msg, v2.Ack) and link.on_ack(f.src, msg):
                    status = v2.AckStatus(msg.status).name if msg.status in (0, 1, 2) else str(msg.status)
                    return f"acknowledged by robot {f.src} ({status}, {link.counts['command_retries']} retries)"
        raise ProtocolError(f"robot {cmd.robot} did not acknowledge {cmd.name} after {retries} retries")


def _check_node_id_free(link: "_Link", args: argparse.Namespace) -> None:
    """Refuse a new --node-id that another robot answering a broadcast DUMP already has (two
    robots on one radio address could no longer be told apart)."""
    from ..core.errors import ProtocolError

    if args.node_id is None or args.node_id == args.robot:
        return
    if args.node_id in link.dump(0, args.timeout):
        raise ProtocolError(f"--node-id {args.node_id} is already robot {args.node_id}'s address; choose a free id")


def run(args: argparse.Namespace) -> int:
    from ..core.errors import ProtocolError
    from ..io.serial_transport import open_serial

    cmd = _validate(args)
    ser = open_serial(args.port, args.baud, timeout_s=0.02)
    try:
        link = _Link(ser, args.protocol)
        if args.action == "dump":
            found = link.dump(args.robot, args.timeout)
            if args.json:
                print(json.dumps({str(k): dataclasses.asdict(v) for k, v in sorted(found.items())}, indent=2))
            else:
                for rid, e in sorted(found.items()):
                    print(f"robot {rid}: " + ", ".join(f"{k}={v}" for k, v in dataclasses.asdict(e).items()))
                if not found:
                    print("no robot answered")
            return 0 if found else 1
        eeprom = None
        if args.action == "set-consts":
            current = link.dump(args.robot, args.timeout).get(args.robot)
            if current is None:
                raise ProtocolError(f"robot {args.robot} did not answer DUMP; cannot build its full EEPROM data")
            _check_node_id_free(link, args)
            changes = {name: getattr(args, name) for name, _, _ in _FIELDS if getattr(args, name) is not None}
            if args.verbose_on is not None:
                changes["verbose"] = args.verbose_on
            eeprom = dataclasses.replace(current, **changes)
            eeprom.pack()  # validates every field before sending
        result = link.command(cmd, eeprom, args.timeout)
        print(f"{cmd.name} -> robot {cmd.robot}: {result}")
        return 0
    finally:
        ser.close()
