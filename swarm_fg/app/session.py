"""Commands in a live session: the session owns the port and every command goes through it.

:class:`CommandSession` sits beside a running :class:`~swarm_fg.io.serial_transport.SerialSource`:
it validates each command (values, and a robot the registry knows), has the source's iterating
thread send it (so it is recorded in ``/commands`` and ``/raw_serial`` and, for legacy robots, the
odometry it implies is derived and fed to the tracker), remembers which robots it moved, stops them
when the session ends (:meth:`stop_moved`), and stops them after ``dead_man_s`` without a command
or an operator request. It serves ``swarm-fg send`` through the control socket
(:meth:`handle`, :mod:`swarm_fg.io.control_socket`) and runs scripts (:mod:`swarm_fg.app.script`).
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from ..core.errors import InputError, ProtocolError, SwarmFGError
from ..core.events import Command, RunConfig
from .gateway import check_command

__all__ = ["CommandSession"]


class CommandSession:
    """Validated commands through ``source`` (a SerialSource being iterated by another thread)."""

    def __init__(
        self,
        source: Any,
        config: RunConfig,
        dead_man_s: float | None = None,
        say: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.source = source
        self.config = config
        self.dead_man_s = dead_man_s
        self._say = say or (lambda text: print(f"swarm-fg track: {text}", file=sys.stderr, flush=True))
        self._clock = clock
        self._lock = threading.Lock()
        self.moved: set[int] = set()  #: robots a drive or auto of this session set moving (a stop takes them out)
        self.ever_moved: set[int] = set()
        self.sent: list[Command] = []
        self.last_activity = clock()
        self.latency_s: list[float] = []  #: issue-to-written time of each command sent, s
        self._watch: threading.Thread | None = None
        self._closed = threading.Event()

    # ---------------------------------------------------------------- commands
    def check(
        self,
        action: str,
        robot: int,
        right: int | None = None,
        left: int | None = None,
        changes: Mapping[str, Any] | None = None,
        timeout_s: float = 1.0,
    ) -> Command:
        """The validated Command; ProtocolError for bad values or a robot this session does not know."""
        if action not in ("drive", "stop", "auto", "dump", "set-consts", "set_consts"):
            raise ProtocolError(f"unknown command {action!r}; use drive, stop, auto, dump or set-consts")
        action = "set-consts" if action == "set_consts" else action
        if not isinstance(robot, int) or isinstance(robot, bool):
            raise ProtocolError(f"robot must be an integer id, got {robot!r}")
        cmd = check_command(action, robot, timeout_s, right, left, changes)
        if robot != 0 and robot not in self.config.robot_ids:
            known = ", ".join(str(r) for r in self.config.robot_ids)
            raise ProtocolError(f"robot {robot} is not in this session's registry (robots {known})")
        return cmd

    def command(
        self,
        action: str,
        robot: int,
        right: int | None = None,
        left: int | None = None,
        changes: Mapping[str, Any] | None = None,
        timeout_s: float = 1.0,
    ) -> str:
        """Validate and send one command through the session; what happened, in words."""
        t_issued = self._clock()
        self.last_activity = t_issued
        cmd = self.check(action, robot, right, left, changes, timeout_s)
        if cmd.name == "dump":
            found = self.dump(robot, timeout_s)
            return (
                "no robot answered"
                if not found
                else "; ".join(
                    f"robot {rid}: " + ", ".join(f"{k}={v}" for k, v in dataclasses.asdict(e).items())
                    for rid, e in sorted(found.items())
                )
            )
        eeprom = None
        if cmd.name == "set_consts":
            eeprom = self._eeprom_with(robot, dict(changes or {}), timeout_s)
        self.source.submit(cmd, eeprom, timeout_s=max(5.0, timeout_s))
        self.latency_s.append(self._clock() - t_issued)
        with self._lock:
            self.sent.append(cmd)
            robots = set(self.config.robot_ids) if robot == 0 else {robot}
            if cmd.name in ("drive", "auto") and not (cmd.name == "drive" and cmd.right_speed == cmd.left_speed == 0):
                self.moved |= robots
                self.ever_moved |= robots
            elif cmd.name in ("stop", "drive"):
                self.moved -= robots
        return "sent through the session" + (
            " (v2: acknowledged delivery, retried by the session)"
            if self.source.protocol == "v2" and robot != 0
            else ""
        )

    def dump(self, robot: int, timeout_s: float, retries: int = 3) -> dict[int, Any]:
        """Send DUMP through the session and wait for the robots' EEPROM constants (0 = all, the
        whole timeout); only answers to this DUMP count, never the constants already on record.

        v2: the answer rule and the re-sends of :meth:`swarm_fg.app.gateway.GatewayLink.dump`. Legacy:
        the replies that arrive after the DUMP was sent."""
        if self.source.protocol != "v2":
            return self._dump_legacy(robot, timeout_s)
        from ..protocol.commands import DumpResend

        answers = self.source.watch_dumps()
        try:
            resend = DumpResend(robot, timeout_s, retries, self._submit_dump(robot, timeout_s))
            end = resend.t_sent + timeout_s
            while self._clock() < end:
                if robot != 0 and robot in answers.answers:
                    break
                if resend.due(answers, self._clock()):
                    resend.sent(self._submit_dump(robot, timeout_s))
                time.sleep(0.01)
            return answers.result(robot)
        finally:
            self.source.unwatch_dumps(answers)

    def _submit_dump(self, robot: int, timeout_s: float) -> float:
        self.source.submit(Command(0.0, robot, "dump"), timeout_s=max(5.0, timeout_s))
        return self._clock()

    def _dump_legacy(self, robot: int, timeout_s: float) -> dict[int, Any]:
        conv = self.source.converter
        before = dict(conv.eeprom)
        end = self._submit_dump(robot, timeout_s) + timeout_s
        wanted = set(self.config.robot_ids) if robot == 0 else {robot}

        def fresh() -> dict[int, Any]:
            return {r: e for r, e in conv.eeprom.items() if r in wanted and e is not before.get(r)}

        while self._clock() < end and not (robot != 0 and fresh()):
            time.sleep(0.01)
        return fresh()

    def _eeprom_with(self, robot: int, changes: dict, timeout_s: float) -> Any:
        current = self.dump(robot, timeout_s).get(robot)  # what the robot holds now, not the session's record
        if current is None:
            raise ProtocolError(f"robot {robot} did not answer DUMP; cannot build its full EEPROM data")
        node_id = changes.get("node_id")
        if (
            node_id is not None
            and node_id != robot
            and node_id in set(self.config.robot_ids) | set(self.source.converter.eeprom)
        ):
            raise ProtocolError(f"--node-id {node_id} is already robot {node_id}'s address; choose a free id")
        eeprom = dataclasses.replace(current, **changes)
        eeprom.pack()  # validates every field before sending
        return eeprom

    def handle(self, req: dict) -> dict:
        """A control-socket request -> its reply (``{"ok": ..., "message"|"error": ...}``)."""
        self.last_activity = self._clock()
        action = req.get("action")
        if self.source is None:
            return {"ok": False, "error": "the session is starting; try again"}
        if action == "ping":
            return {
                "ok": True,
                "message": "session running",
                "port": self.source.port,
                "protocol": self.source.protocol,
                "robots": list(self.config.robot_ids),
            }
        try:
            if req.get("protocol") not in (None, self.source.protocol):
                raise InputError(
                    f"the session on {self.source.port} speaks {self.source.protocol}, "
                    f"not {req.get('protocol')} (--protocol {self.source.protocol})"
                )
            timeout = req.get("timeout", 1.0)
            if not isinstance(timeout, (int, float)) or not 0 < timeout <= 3600:
                raise InputError(f"timeout must be 0..3600 s, got {timeout!r}")
            changes = req.get("changes") or {}
            if not isinstance(changes, dict):
                raise InputError("changes must be a table of EEPROM fields")
            message = self.command(
                str(action), req.get("robot"), req.get("right"), req.get("left"), changes, float(timeout)
            )
            return {"ok": True, "message": message}
        except SwarmFGError as exc:
            return {"ok": False, "error": str(exc)}
        except (TypeError, ValueError) as exc:
            return {"ok": False, "error": f"invalid command: {exc}"}

    # ---------------------------------------------------------------- safe ends
    def stop_moved(self, reason: str, robots: set[int] | None = None) -> list[int]:
        """Send a stop to every robot this session moved (or ``robots``) and say so; the robots stopped.
        A port that is gone is said too (nothing can be sent then)."""
        with self._lock:
            todo = sorted(self.ever_moved if robots is None else robots)
        if not todo:
            return []
        ended = getattr(self.source, "ended", None)
        if ended and ended.startswith("port closed"):
            self._say(f"{reason}: the gateway is gone; could not send stop to robots {todo}")
            return []
        done = []
        for r in todo:
            try:
                self.source.send(Command(0.0, r, "stop"))
                done.append(r)
            except Exception as exc:  # noqa: BLE001 - the others still get theirs
                self._say(f"{reason}: stop to robot {r} failed: {exc}")
        with self._lock:
            self.moved -= set(done)
        if done:
            self._say(f"{reason}: sent stop to robots {done}")
        return done

    def start_dead_man(self) -> None:
        """Watch for ``dead_man_s`` without a command or operator request: stop the moving robots then."""
        if self.dead_man_s is None or self._watch is not None:
            return

        def watch() -> None:
            while not self._closed.wait(min(0.1, self.dead_man_s / 4)):
                idle = self._clock() - self.last_activity
                with self._lock:
                    moving = set(self.moved)
                if moving and idle > self.dead_man_s:
                    try:
                        for r in sorted(moving):
                            self.source.submit(Command(0.0, r, "stop"), timeout_s=5.0)
                        with self._lock:
                            self.moved -= moving
                        self._say(
                            f"dead-man: no command or operator for {self.dead_man_s:g} s; "
                            f"sent stop to robots {sorted(moving)}"
                        )
                    except SwarmFGError as exc:
                        self._say(f"dead-man: stop failed: {exc}")

        self._watch = threading.Thread(target=watch, name="swarm-fg dead-man", daemon=True)
        self._watch.start()

    def close(self) -> None:
        """Stop the dead-man watch (call before the session's final stops)."""
        self._closed.set()
        if self._watch is not None:
            self._watch.join(timeout=6.0)
