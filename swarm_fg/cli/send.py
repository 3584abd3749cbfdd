"""``swarm-fg send --port DEVICE ACTION``: send one command to robots through the gateway.

Actions: ``drive ROBOT RIGHT LEFT`` (firmware speed units, positive = forward, |s| <= 1024),
``stop ROBOT``, ``auto ROBOT``, ``dump [ROBOT]`` (print each robot's EEPROM constants; 0 =
all), ``set-consts ROBOT [--field value ...]`` (dumps the robot, changes the given fields,
writes them back). ROBOT 0 is broadcast. v2 commands wait for the robot's acknowledgement
(retrying); legacy robots do not acknowledge. Invalid values are refused before anything is
sent.

While ``swarm-fg track --port DEVICE`` runs, the same command finds that session (its control
socket, reachable by the same user only) and the session sends it: recorded in its log, and for
legacy robots the odometry it implies fed to the tracker; a robot the session does not know is
refused. With no session running, the port is opened here.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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
    p = sub.add_parser(
        "send", help="send a command (drive/stop/auto/dump/set-consts) through the gateway", description=__doc__
    )
    p.add_argument("--port", required=True, help="gateway serial device, e.g. /dev/ttyACM0 or a simulator's /dev/pts/N")
    p.add_argument("--protocol", choices=("legacy", "v2"), default="legacy", help="gateway protocol (default: legacy)")
    p.add_argument(
        "--baud", type=_v.positive_int(10**8), default=115200, help="baud rate (USB CDC ignores it; default 115200)"
    )
    p.add_argument(
        "--timeout",
        type=_v.positive_float(3600.0),
        default=1.0,
        help="seconds to wait for replies/acknowledgements (default 1.0)",
    )
    p.add_argument("--json", action="store_true", help="print replies as JSON")
    acts = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    d = acts.add_parser("drive", help="set both wheel speeds (manual mode)")
    d.add_argument("robot", type=_v.int_in(0, 254), help="robot id (0 = all)")
    d.add_argument("right", type=_v.int_in(-(2**31), 2**31 - 1), help="right wheel, speed units (-1024..1024)")
    d.add_argument("left", type=_v.int_in(-(2**31), 2**31 - 1), help="left wheel, speed units (-1024..1024)")
    for name, text in (
        ("stop", "stop the wheels (legacy: DRIVE 0 0)"),
        ("auto", "run the on-board attraction/repulsion behaviour"),
    ):
        a = acts.add_parser(name, help=text)
        a.add_argument("robot", type=_v.int_in(0, 254), help="robot id (0 = all)")
    du = acts.add_parser("dump", help="print robots' EEPROM constants")
    du.add_argument("robot", type=_v.int_in(0, 254), nargs="?", default=0, help="robot id (default 0 = all)")
    sc = acts.add_parser("set-consts", help="change EEPROM constants of one robot")
    sc.add_argument("robot", type=_v.int_in(2, 254), help="robot id (not 0)")
    for name, typ, text in _FIELDS:
        sc.add_argument("--" + name.replace("_", "-"), dest=name, type=typ, default=None, help=text)
    sc.add_argument(
        "--verbose",
        dest="verbose_on",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="stream target lists over the radio",
    )
    p.set_defaults(func=run)


def _changes(args: argparse.Namespace) -> dict[str, Any]:
    """The EEPROM fields ``set-consts`` was asked to change."""
    changes = {name: getattr(args, name) for name, _, _ in _FIELDS if getattr(args, name, None) is not None}
    if getattr(args, "verbose_on", None) is not None:
        changes["verbose"] = args.verbose_on
    return changes


def _to_session(args: argparse.Namespace, changes: dict[str, Any]) -> int | None:
    """Forward the command to the ``swarm-fg track`` session owning ``--port``; None if none runs."""
    from ..core.errors import ProtocolError
    from ..io.control_socket import request

    req = {
        "action": args.action,
        "robot": args.robot,
        "right": getattr(args, "right", None),
        "left": getattr(args, "left", None),
        "changes": changes,
        "timeout": args.timeout,
        "protocol": args.protocol,
    }
    reply = request(args.port, req, timeout_s=max(5.0, 3 * args.timeout + 2.0))
    if reply is None:
        return None
    if not reply.get("ok"):
        raise ProtocolError(f"the session on {args.port} refused: {reply.get('error', 'no reason given')}")
    if args.json:
        print(json.dumps(reply))
    else:
        print(f"{args.action} -> robot {args.robot}: {reply.get('message', 'sent')}")
    return 0


def run(args: argparse.Namespace) -> int:
    changes = _changes(args) if args.action == "set-consts" else {}
    # a running session owns the port: it validates (app.gateway.check_command, as below), sends,
    # records and derives; asking it first keeps the gateway and numpy imports off this path
    forwarded = _to_session(args, changes)
    if forwarded is not None:
        return forwarded
    from ..app.gateway import check_command, open_link, set_constants

    cmd = check_command(
        args.action, args.robot, args.timeout, getattr(args, "right", None), getattr(args, "left", None), changes
    )
    ser, link = open_link(args.port, args.protocol, args.baud)
    try:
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
        if args.action == "set-consts":
            result = set_constants(link, cmd, changes, args.timeout)
        else:
            result = link.command(cmd, None, args.timeout)
        print(f"{cmd.name} -> robot {cmd.robot}: {result}")
        return 0
    finally:
        ser.close()
