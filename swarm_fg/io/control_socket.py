"""The live session's control socket: how ``swarm-fg send`` reaches a running ``swarm-fg track``.

While ``swarm-fg track --port DEV`` runs it owns the port: it listens on a Unix domain socket named
from the port's resolved path, in ``$XDG_RUNTIME_DIR/swarm-fg/`` or else a per-user ``0700`` folder
``/tmp/swarm-fg-<uid>/``. Only the same user can connect (the folder's mode, the socket's ``0600``
and the peer's credentials are all checked). One request per connection: a JSON object on one line
in, a JSON object on one line out (``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``).

:func:`socket_path` names the socket; :class:`ControlServer` serves a handler in a thread;
:func:`request` asks a running session, or returns None when no session listens on that port.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import stat
import struct
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..core.errors import InputError

__all__ = ["socket_dir", "socket_path", "ControlServer", "request"]

log = logging.getLogger(__name__)

_MAX_REQUEST_BYTES = 64 * 1024


def socket_dir(create: bool = False) -> Path:
    """The per-user folder of control sockets; InputError if it exists but another user could reach it."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isdir(runtime) and os.stat(runtime).st_uid == os.getuid():
        d = Path(runtime) / "swarm-fg"
    else:
        d = Path("/tmp") / f"swarm-fg-{os.getuid()}"
    if create:
        try:
            d.mkdir(mode=0o700, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create the control socket folder {d}: {exc.strerror}") from None
    try:
        st = os.lstat(d)
    except FileNotFoundError:
        return d
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise InputError(
            f"the control socket folder {d} is not a folder of this user's alone (mode 0700); "
            "remove it or fix its owner and mode"
        )
    return d


def socket_path(port: str, create_dir: bool = False) -> Path:
    """The control socket of the session owning serial port ``port`` (named from its resolved path)."""
    resolved = os.path.realpath(port)
    tag = "".join(c if c.isalnum() else "-" for c in resolved.strip("/"))[-40:]
    digest = hashlib.sha1(resolved.encode("utf-8", "surrogateescape")).hexdigest()[:10]
    return socket_dir(create_dir) / f"{tag}-{digest}.sock"


def _peer_uid(conn: socket.socket) -> int | None:
    if not hasattr(socket, "SO_PEERCRED"):
        return None
    creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return struct.unpack("3i", creds)[1]


def _read_line(conn: socket.socket) -> bytes:
    buf = b""
    while b"\n" not in buf:
        chunk = conn.recv(4096)
        if not chunk:
            break
        buf += chunk
        if len(buf) > _MAX_REQUEST_BYTES:
            raise ValueError("request too long")
    return buf.split(b"\n", 1)[0]


class ControlServer:
    """Serve ``handler(request: dict) -> reply dict`` on the control socket of ``port``, one thread.

    InputError if another live session already owns the port's socket. :meth:`close` stops serving
    and removes the socket.
    """

    def __init__(self, port: str, handler: Callable[[dict], dict]) -> None:
        self.path = socket_path(port, create_dir=True)
        self.handler = handler
        if self.path.exists() or self.path.is_symlink():
            if request(port, {"action": "ping"}, timeout_s=1.0) is not None:
                raise InputError(f"another swarm-fg session owns {port} (control socket {self.path})")
            self.path.unlink()  # a stale socket of a session that died
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            self._sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        self._sock.listen(8)
        self._sock.settimeout(0.2)
        self._stop = threading.Event()
        self.requests = 0
        self._thread = threading.Thread(target=self._serve, name="swarm-fg control", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=self._one, args=(conn,), daemon=True).start()

    def _one(self, conn: socket.socket) -> None:
        with conn:
            try:
                conn.settimeout(5.0)
                uid = _peer_uid(conn)
                if uid is not None and uid != os.getuid():
                    reply: dict[str, Any] = {"ok": False, "error": "this session takes commands from its own user only"}
                else:
                    req = json.loads(_read_line(conn).decode("utf-8"))
                    if not isinstance(req, dict):
                        raise ValueError("a request is a JSON object")
                    self.requests += 1
                    reply = self.handler(req)
            except (ValueError, UnicodeDecodeError) as exc:
                reply = {"ok": False, "error": f"bad request: {exc}"}
            except OSError:
                return
            except Exception as exc:
                log.exception("control request failed")
                reply = {"ok": False, "error": f"the session failed on this request: {exc}"}
            try:
                conn.sendall(json.dumps(reply).encode("utf-8") + b"\n")
            except OSError:
                pass

    def close(self) -> None:
        """Stop serving and remove the socket."""
        self._stop.set()
        try:
            self._sock.close()
        except OSError:
            pass
        self._thread.join(timeout=2.0)
        try:
            self.path.unlink()
        except OSError:
            pass


def request(port: str, req: dict, timeout_s: float = 5.0) -> dict | None:
    """Send ``req`` to the session owning ``port`` and return its reply; None if no session listens
    there (no socket, or a stale one). InputError if the folder is unsafe or the session does not answer."""
    path = socket_path(port)
    if not path.exists():
        return None
    st = os.lstat(path)
    if not stat.S_ISSOCK(st.st_mode) or st.st_uid != os.getuid():
        raise InputError(f"{path} is not this user's control socket; remove it")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.settimeout(timeout_s)
        try:
            s.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            return None  # stale: the session that made it is gone
        s.sendall(json.dumps(req).encode("utf-8") + b"\n")
        line = _read_line(s)
    except TimeoutError:
        raise InputError(f"the session owning {port} did not answer within {timeout_s:g} s") from None
    except OSError as exc:
        raise InputError(f"cannot reach the session owning {port}: {exc}") from None
    finally:
        s.close()
    try:
        reply = json.loads(line.decode("utf-8"))
    except ValueError:
        raise InputError(f"the session owning {port} sent an unreadable reply") from None
    return reply if isinstance(reply, dict) else None
