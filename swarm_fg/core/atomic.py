"""Atomic, exclusive, non-destructive output files.

Every file swarm_fg writes goes through :class:`AtomicOutput` (streamed: MCAP logs) or
:func:`write_file` (written at once: exports, reports, calibration files, figures):

* the data goes to ``NAME.partial`` beside the target; when it is complete it is fsynced and
  renamed onto ``NAME``, so an existing ``NAME`` is replaced in one step or not at all. On an
  exception (Ctrl-C included) the partial file is removed and the old target is untouched; a
  killed process leaves only ``NAME.partial`` (a killed log is still readable by ``read_log``);
* the partial file is held under an exclusive ``flock`` while it is written: a second process
  writing the same output is refused ("... is being written by another swarm-fg process");
* an existing target that swarm_fg did not write (judged from its contents, per ``kind``) is not
  overwritten unless overwriting is allowed (:func:`overwrite_allowed`, the CLI's ``--force``);
  an empty file is always replaced;
* ``ENOSPC``, ``EIO`` and the like become one-line :class:`~swarm_fg.core.errors.InputError` naming
  the target ("cannot write X: No space left on device").

A target that exists and is a character device (``/dev/null``, ``/dev/full``) is written
directly, without a partial file or lock; a FIFO, socket, block device or a symlink loop is
refused (opening a FIFO would block until a reader comes, maybe for ever). An existing target
without write permission is not replaced unless overwriting is allowed.

Within an :func:`output_session` (the CLI runs every command in one) the outputs of a command
are committed together: :meth:`AtomicOutput.commit` only finishes the partial file (flushed,
fsynced, still locked) and the session renames every finished output onto its target at its
end, with SIGINT and SIGTERM held off; an exception before that throws every partial away, so a
failing command leaves all its old outputs intact. :func:`check_target` inside a session also
takes the output's lock (creating an empty ``NAME.partial``), held until the session ends: a
second swarm-fg writing the same output is refused when it starts, not when it is done.

Why one module of ~800 lines: the output kinds and their recognisers, the partial file and its
lock, the overwrite rule and the session that commits a command's outputs together are one
protocol over the same partial names and locks; split apart, each part would reach into the
others' state (the session already does, within this module).
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import fcntl
import json
import os
import signal
import stat
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Union

from .errors import InputError

__all__ = [
    "AtomicOutput",
    "write_file",
    "write_files",
    "check_target",
    "overwrite_allowed",
    "partial_path",
    "KINDS",
    "FileKind",
    "Kind",
    "PARTIAL_SUFFIX",
    "render_figure",
    "save_figure",
    "output_session",
    "OutputSession",
    "commit_outputs",
    "commit_immediately",
    "readable_path",
    "IMMEDIATE_KINDS",
]

PathLike = Union[str, "os.PathLike[str]"]
PARTIAL_SUFFIX = ".partial"
_HEAD = 64 * 1024
_TAIL = 8 * 1024
_MCAP_MAGIC = b"\x89MCAP0\r\n"

_FORCE: contextvars.ContextVar[bool] = contextvars.ContextVar("swarm_fg_overwrite_allowed", default=False)


@contextlib.contextmanager
def overwrite_allowed(allowed: bool = True) -> Iterator[None]:
    """Within this block, outputs may replace existing files swarm_fg did not write (``--force``)."""
    token = _FORCE.set(bool(allowed))
    try:
        yield
    finally:
        _FORCE.reset(token)


def partial_path(target: PathLike) -> Path:
    """The file an output is written to before it is complete: ``NAME.partial`` beside it."""
    p = Path(target)
    return p.with_name(p.name + PARTIAL_SUFFIX)


# ----------------------------------------------------------------------------- ownership


def _mcap_ours(head: bytes, tail: bytes) -> bool:
    """An MCAP file whose header names the library ``swarm_fg``."""
    if not head.startswith(_MCAP_MAGIC) or len(head) < 21 or head[8] != 0x01:
        return False
    at = 17
    plen = int.from_bytes(head[at : at + 4], "little")
    at += 4 + plen
    llen = int.from_bytes(head[at : at + 4], "little")
    return head[at + 4 : at + 4 + llen] == b"swarm_fg"


def _tum_ours(head: bytes, tail: bytes) -> bool:
    """Planar TUM lines as :func:`swarm_fg.io.export.write_tum` writes them (z, qx, qy zero)."""
    lines = head.split(b"\n")
    if len(head) >= _HEAD:
        lines = lines[:-1]  # the head may end inside a line
    rows = [ln.split() for ln in lines if ln.strip()]
    try:
        return bool(rows) and all(len(r) == 8 and all(float(v) == 0.0 for v in r[3:6]) for r in rows)
    except ValueError:
        return False


def _starts(prefix: bytes) -> Callable[[bytes, bytes], bool]:
    """A recogniser of files beginning with ``prefix``."""
    return lambda head, tail: head.startswith(prefix)


def _json_with(key: str) -> Callable[[bytes, bytes], bool]:
    """A recogniser of JSON objects holding ``key`` at the top level."""

    def ours(head: bytes, tail: bytes) -> bool:
        if len(head) < _HEAD:
            try:
                doc = json.loads(head)
            except ValueError:
                return False
            return isinstance(doc, dict) and key in doc
        return head.lstrip().startswith(b"{") and f'"{key}"'.encode() in head

    return ours


def _markdown_with(marker: bytes) -> Callable[[bytes, bytes], bool]:
    """A recogniser of markdown files with a ``# `` title holding ``marker``."""
    return lambda head, tail: head.startswith(b"# ") and marker in head


def _figure_ours(head: bytes, tail: bytes) -> bool:
    """A PNG, PDF or SVG that names Matplotlib as its producer."""
    return b"Matplotlib" in head or b"Matplotlib" in tail


#: kind -> (what the message calls it, recogniser(head bytes, tail bytes))
KINDS: dict[str, tuple[str, Callable[[bytes, bytes], bool]]] = {
    "mcap": ("an MCAP log", _mcap_ours),
    "tum": ("a TUM trajectory", _tum_ours),
    "csv": ("a trajectory CSV", _starts(b"t_s,robot,x_m,y_m,theta_rad")),
    "sweep-csv": ("a sweep table", _starts(b"scenario,")),
    "scales-csv": ("a self-calibration scales CSV", _starts(b"robot,quantity,value,sigma")),
    "summary-json": ("a comparison summary", _json_with("methods")),
    "sweep-json": ("a sweep summary", _json_with("grid")),
    "run-json": ("a sweep run record", _json_with("key")),
    "report-md": ("a comparison report", _markdown_with(b"| method | status |")),
    "sweep-md": ("a sweep table", _starts(b"# Sweep results")),
    "figure": ("a Matplotlib figure", _figure_ours),
    "calibration": ("a calibration file", _starts(b"# swarm_fg calibration file")),
    "camera": ("a camera calibration", _starts(b"# swarm_fg camera calibration")),
    "registry": ("a robot registry", _starts(b"# robot registry written by swarm_fg")),
}


@dataclass(frozen=True)
class FileKind:
    """An output kind defined by a layer above this one (gateway bytes: :data:`swarm_fg.protocol.stream.GATEWAY_BYTES`):
    what messages call it, and its recogniser(head bytes, tail bytes). A ``kind`` argument is a
    key of :data:`KINDS` or one of these."""

    description: str
    recognise: Callable[[bytes, bytes], bool]


Kind = str | FileKind


def _kind(kind: Kind) -> tuple[str, Callable[[bytes, bytes], bool]]:
    return (kind.description, kind.recognise) if isinstance(kind, FileKind) else KINDS[kind]


def _is_regular_or_missing(path: Path) -> bool:
    """Whether ``path`` is absent or a regular file (following symlinks); False for a character
    device (written directly) or a folder. InputError for a target that cannot be an output: a
    FIFO, a socket, a block device, a symlink loop or a path that cannot be looked at."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return True
    except OSError as exc:
        raise _write_error(path, exc) from None
    if stat.S_ISREG(mode):
        return True
    if stat.S_ISCHR(mode) or stat.S_ISDIR(mode):
        return False  # (a folder: the CLI's path checks name it; opening it fails in one line)
    what = (
        "a FIFO (named pipe)"
        if stat.S_ISFIFO(mode)
        else "a socket"
        if stat.S_ISSOCK(mode)
        else "a block device"
        if stat.S_ISBLK(mode)
        else "not a regular file"
    )
    raise InputError(f"cannot write {path}: it is {what}, not a regular file")


def _read_only(path: Path) -> bool:
    """Whether the existing file ``path`` has no write permission (for root: no write bit at all)."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    if not stat.S_IMODE(st.st_mode) & 0o222:
        return True
    return not os.access(path, os.W_OK)


def _read_only_error(target: Path) -> InputError:
    """The refusal to replace a write-protected file."""
    return InputError(f"{target} is read-only: refusing to replace it (give --force to replace it)")


def _written_by_us(path: Path, kind: Kind) -> bool:
    """Whether the existing regular file ``path`` is empty or recognisably a ``kind`` swarm_fg wrote."""
    try:
        with open(path, "rb") as f:
            head = f.read(_HEAD)
            size = os.fstat(f.fileno()).st_size
            tail = b""
            if size > _HEAD:
                f.seek(max(_HEAD, size - _TAIL))
                tail = f.read(_TAIL)
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    return size == 0 or _kind(kind)[1](head, tail)


def _locker_pid(fd: int) -> int | None:
    """The pid holding a flock on the file of ``fd``, from /proc/locks (None if unknown)."""
    st = os.fstat(fd)
    want = (os.major(st.st_dev), os.minor(st.st_dev), st.st_ino)
    try:
        with open("/proc/locks") as f:
            lines = f.read().splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split()
        if "->" in parts or len(parts) < 6 or parts[1] != "FLOCK":
            continue
        try:
            major, minor, ino = parts[5].split(":")
            if (int(major, 16), int(minor, 16), int(ino)) == want:
                return int(parts[4])
        except ValueError:
            continue
    return None


def _busy_error(target: Path, fd: int) -> InputError:
    """The refusal of an output another process holds."""
    pid = _locker_pid(fd)
    return InputError(
        f"{target} is being written by another swarm-fg process ({f'pid {pid}' if pid else 'pid unknown'})"
    )


def _stale_partial_error(target: Path, part: Path, size: int) -> InputError:
    """The refusal to reuse a log left by a killed writer (it may hold the only copy of a recording)."""
    return InputError(
        f"{part} ({size} bytes) is left from an interrupted swarm-fg run writing {target}; "
        "move it away (it is readable as a log) or give --force to replace it"
    )


def check_target(path: PathLike, kind: Kind) -> None:
    """Refuse, before any work, an output ``path`` that :class:`AtomicOutput` would refuse: an
    existing file that is not a ``kind`` swarm_fg wrote (unless overwriting is allowed), one
    being written by another process, or (logs) a partial log left by a killed writer."""
    target = Path(path)
    if not _is_regular_or_missing(target):
        return
    real = Path(os.path.realpath(target))
    if real.exists() and not _FORCE.get():
        if not _written_by_us(real, kind):
            raise _foreign_error(target, kind)
        if _read_only(real):
            raise _read_only_error(target)
    part = partial_path(real)
    session = _SESSION.get()
    if session is not None:
        session.lock(target, real, part, kind)
        return
    try:
        fd = os.open(part, os.O_RDONLY)
    except OSError:
        return
    try:
        _lock_and_check(fd, target, part, kind)
    finally:
        os.close(fd)


def _foreign_error(target: Path, kind: Kind) -> InputError:
    """The refusal to overwrite a file swarm_fg did not write."""
    return InputError(
        f"{target} exists and is not {_kind(kind)[0]} written by swarm_fg: refusing to overwrite "
        "it (give --force to replace it)"
    )


def _lock_and_check(fd: int, target: Path, part: Path, kind: Kind) -> None:
    """Take the exclusive lock on the open partial file ``fd`` without waiting, and refuse a killed
    writer's log left in it (unless --force): InputError naming ``target``."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise _busy_error(target, fd) from None
    size = os.fstat(fd).st_size
    if kind == "mcap" and size and not _FORCE.get():
        raise _stale_partial_error(target, part, size)


def _write_error(target: Path, exc: OSError) -> InputError:
    """An OSError while writing ``target`` as one line."""
    return InputError(f"cannot write {target}: {exc.strerror or exc}")


# ----------------------------------------------------------------------------- writing


class AtomicOutput:
    """A binary output file written to ``NAME.partial`` and renamed onto ``NAME`` by :meth:`commit`.

    A file-like object (``write``, ``flush``, ``tell``); as a context manager it commits on
    success and discards (removes the partial file) on an exception. ``kind`` (a key of
    :data:`KINDS`) says which existing files it may replace. Opening takes the output's lock and
    checks the target; every failure is an InputError naming the target.
    """

    def __init__(self, path: PathLike, kind: Kind) -> None:
        self.target = Path(path)
        self.kind = kind
        self._direct = not _is_regular_or_missing(self.target)
        #: the file written: the target with symlinks resolved (a link's file is replaced, not the link)
        self.real = self.target if self._direct else Path(os.path.realpath(self.target))
        self.partial = None if self._direct else partial_path(self.real)
        self._file = None
        self._pending = False  #: finished, waiting for its session to rename it
        self._open()

    def _open(self) -> None:
        """Take the lock on a fresh or stale partial file, check the target, start empty."""
        if self._direct:
            try:
                self._file = open(self.target, "wb")
            except OSError as exc:
                raise _write_error(self.target, exc) from None
            return
        fd = self._locked_partial()
        try:
            size = os.fstat(fd).st_size
            if self.kind == "mcap" and size and not _FORCE.get():
                raise _stale_partial_error(self.target, self.partial, size)
            if self.real.exists() and not _FORCE.get():
                if not _written_by_us(self.real, self.kind):
                    raise _foreign_error(self.target, self.kind)
                if _read_only(self.real):
                    raise _read_only_error(self.target)
            os.ftruncate(fd, 0)
            self._copy_mode(fd)
            self._file = os.fdopen(fd, "wb")
        except BaseException:
            with contextlib.suppress(OSError):
                if os.fstat(fd).st_size == 0:
                    os.unlink(self.partial)  # (still under the lock: nobody else uses it)
            os.close(fd)
            raise

    def _locked_partial(self) -> int:
        """An fd of the partial file under an exclusive flock (retried if the file was renamed away meanwhile);
        in a session, the lock :func:`check_target` took, or the one of an earlier output of the same file
        (which this one replaces)."""
        session = _SESSION.get()
        if session is not None:
            fd = session.take_lock(self.partial)
            if fd is not None:
                return fd
        for _ in range(100):
            try:
                fd = os.open(self.partial, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError as exc:
                raise _write_error(self.target, exc) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                err = _busy_error(self.target, fd)
                os.close(fd)
                raise err from None
            try:
                same = os.stat(self.partial).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                return fd
            os.close(fd)
        raise InputError(f"cannot write {self.target}: its partial file {self.partial} keeps changing")

    def _copy_mode(self, fd: int) -> None:
        """Give the partial file the permission bits of the target it replaces."""
        try:
            os.fchmod(fd, stat.S_IMODE(os.stat(self.real).st_mode))
        except OSError:
            pass

    @property
    def closed(self) -> bool:
        """Whether the output is committed (or finished for its session to rename) or discarded."""
        return self._file is None or self._pending

    def write(self, data: bytes) -> int:
        """Append ``data``; InputError on a write error (e.g. a full disk)."""
        try:
            return self._file.write(data)
        except OSError as exc:
            raise _write_error(self.target, exc) from None

    def flush(self) -> None:
        """Hand the buffered data to the OS (the partial file is then complete up to here)."""
        try:
            self._file.flush()
        except OSError as exc:
            raise _write_error(self.target, exc) from None

    def tell(self) -> int:
        """Bytes written so far."""
        return self._file.tell()

    def commit(self) -> Path:
        """Flush, fsync and rename the partial file onto the target; returns the target. Once only."""
        f = self._file
        if f is None or self._pending:
            return self.target
        session = _SESSION.get()
        defer = session is not None and session.defer and self.kind not in IMMEDIATE_KINDS and not self._direct
        try:
            f.flush()
            if not self._direct:
                os.fsync(f.fileno())
                if defer:
                    session.add_pending(self)  # renamed with the session's other outputs at its end
                    self._pending = True
                    return self.target
                os.replace(self.partial, self.real)
                _fsync_dir(self.real.parent)
        except OSError as exc:
            self.discard()
            raise _write_error(self.target, exc) from None
        self._file = None
        _close_quietly(f)
        return self.target

    def _finish_pending(self) -> None:
        """For a session: rename the finished partial file onto the target."""
        f = self._file
        if f is None:
            return
        try:
            os.replace(self.partial, self.real)
            _fsync_dir(self.real.parent)
        except OSError as exc:
            self.discard()
            raise _write_error(self.target, exc) from None
        self._file = None
        _close_quietly(f)

    def discard(self) -> None:
        """Remove the partial file (the target keeps its old contents); safe to call twice."""
        f, self._file = self._file, None
        if f is None:
            return
        if not self._direct:
            with contextlib.suppress(OSError):
                os.unlink(self.partial)
        _close_quietly(f)

    def keep(self) -> Path:
        """Flush and close, leaving the data in the partial file (a live recording that failed); returns it."""
        f, self._file = self._file, None
        if f is None:
            return self.partial or self.target
        with contextlib.suppress(OSError):
            f.flush()
            if not self._direct:
                os.fsync(f.fileno())
        _close_quietly(f)
        return self.partial or self.target

    def __enter__(self) -> AtomicOutput:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def _close_quietly(f) -> None:
    """Close ``f``, ignoring a failing final flush (the data is either committed or thrown away)."""
    with contextlib.suppress(OSError):
        f.close()  # (a buffered file closes its descriptor even when the final flush fails)


def _fsync_dir(folder: Path) -> None:
    """fsync a folder so a rename in it survives a crash (best effort)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.EBADF, errno.EISDIR):
            raise
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------- sessions

#: kinds committed at once even in a session: checkpoints that must survive a later failure
#: (a sweep's per-run records, from which it resumes)
IMMEDIATE_KINDS = frozenset({"run-json"})

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class OutputSession:
    """The outputs of one command (see the module docstring): locks taken by :func:`check_target`,
    finished outputs waiting to be renamed together by :meth:`commit`."""

    def __init__(self) -> None:
        #: partial path -> (fd under flock, whether this session created the file)
        self._locks: dict[Path, tuple[int, bool]] = {}
        #: finished outputs, by partial path, in commit order
        self._pending: dict[Path, AtomicOutput] = {}
        #: whether commits wait for the end (False after :func:`commit_immediately`)
        self.defer = True
        #: signals (SIGINT / SIGTERM) that arrived while, or after, the outputs were renamed
        self.late_signals: list[int] = []
        self._saved_handlers: dict[int, object] = {}

    # -- locks
    def lock(self, target: Path, real: Path, part: Path, kind: Kind) -> None:
        """Take (and hold to the end) the lock on ``part``; InputError if another process holds it,
        or (logs) if it holds a killed writer's data, or if it cannot be created."""
        if part in self._locks or part in self._pending:
            return
        if not real.parent.is_dir():
            return  # (a folder the writer creates: nothing to lock yet)
        created = True
        try:
            fd = os.open(part, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            created = False
            try:
                fd = os.open(part, os.O_RDWR)
            except OSError as exc:
                raise _write_error(target, exc) from None
        except OSError as exc:
            raise _write_error(target, exc) from None
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise InputError(f"cannot write {target}: its partial file {part} is not a regular file")
            _lock_and_check(fd, target, part, kind)
        except BaseException:
            if created:
                with contextlib.suppress(OSError):
                    os.unlink(part)
            os.close(fd)
            raise
        self._locks[part] = (fd, created)

    def take_lock(self, part: Path) -> int | None:
        """The locked fd of ``part`` for an AtomicOutput about to write it (None if not held):
        the one :meth:`lock` took, or that of an earlier output of the same file, thrown away."""
        earlier = self._pending.pop(part, None)
        if earlier is not None:
            # a second output of the same file in one command: the later one wins
            fd = os.dup(earlier._file.fileno())
            f, earlier._file = earlier._file, None
            _close_quietly(f)
            try:
                os.ftruncate(fd, 0)
            except OSError:
                pass
            self._locks[part] = (fd, False)
        held = self._locks.pop(part, None)
        if held is None:
            return None
        fd = held[0]
        try:
            same = os.stat(part).st_ino == os.fstat(fd).st_ino
        except OSError:
            same = False
        if not same:  # (renamed or removed behind our back: lock afresh)
            os.close(fd)
            return None
        os.lseek(fd, 0, os.SEEK_SET)
        return fd

    def add_pending(self, out: AtomicOutput) -> None:
        """A finished output to rename at the end (never one written directly to a device)."""
        assert out.partial is not None, "a device output has nothing to rename"
        self._pending[out.partial] = out

    # -- the end
    def commit(self) -> list[Path]:
        """Rename every finished output onto its target, with SIGINT/SIGTERM held off (from here
        on a signal no longer interrupts the command: it has succeeded); release the locks."""
        self._hold_signals()
        done = []
        try:
            pending = list(self._pending.values())
            self._pending.clear()
            for i, out in enumerate(pending):
                try:
                    out._finish_pending()
                except BaseException:
                    for rest in pending[i + 1 :]:
                        rest.discard()
                    raise
                done.append(out.target)
        finally:
            self.release()
        return done

    def abort(self) -> None:
        """Throw every finished output away (the old targets stay) and release the locks."""
        pending = list(self._pending.values())
        self._pending.clear()
        for out in pending:
            out.discard()
        self.release()

    def release(self) -> None:
        """Give up the locks not used by an output (their empty partial files created here removed)."""
        locks = list(self._locks.items())
        self._locks.clear()
        for part, (fd, created) in locks:
            with contextlib.suppress(OSError):
                if created and os.fstat(fd).st_size == 0 and os.stat(part).st_ino == os.fstat(fd).st_ino:
                    os.unlink(part)
            with contextlib.suppress(OSError):
                os.close(fd)

    def _hold_signals(self) -> None:
        """Record, instead of acting on, SIGINT and SIGTERM until :meth:`restore_signals` (main thread only)."""
        if self._saved_handlers or threading.current_thread() is not threading.main_thread():
            return
        for sig in _SIGNALS:
            try:
                self._saved_handlers[sig] = signal.signal(sig, lambda signum, frame: self.late_signals.append(signum))
            except (ValueError, OSError):
                pass

    def restore_signals(self) -> None:
        """Put back the signal handlers :meth:`commit` replaced."""
        saved, self._saved_handlers = self._saved_handlers, {}
        for sig, handler in saved.items():
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(sig, handler)


_SESSION: contextvars.ContextVar[OutputSession | None] = contextvars.ContextVar("swarm_fg_output_session", default=None)


@contextlib.contextmanager
def output_session(restore_signals: bool = True) -> Iterator[OutputSession]:
    """Run a command's writing in one :class:`OutputSession`: on a normal exit every output is
    renamed into place together (signals held off from then until the block is left, or with
    ``restore_signals=False`` until the caller calls :meth:`OutputSession.restore_signals`); on an
    exception every unfinished or finished output is thrown away and the old files stay."""
    session = OutputSession()
    token = _SESSION.set(session)
    try:
        try:
            yield session
        except BaseException:
            session.abort()
            raise
        session.commit()
    finally:
        _SESSION.reset(token)
        if restore_signals:
            session.restore_signals()


def commit_outputs() -> list[Path]:
    """Rename the current session's finished outputs now (before a step that needs them on disk,
    e.g. a playback another program reads them during); later outputs are committed at the end."""
    session = _SESSION.get()
    if session is None:
        return []
    done = []
    pending = list(session._pending.values())
    session._pending.clear()
    for out in pending:
        out._finish_pending()
        done.append(out.target)
    return done


def commit_immediately() -> None:
    """From here on, outputs of the current session are renamed as soon as each is complete (a live
    recording, which must not wait for anything else); the locks are still held from the start."""
    session = _SESSION.get()
    if session is not None:
        commit_outputs()
        session.defer = False


def readable_path(target: PathLike) -> Path:
    """Where the data of output ``target`` can be read now: its finished partial file while the
    current session has not renamed it yet, else ``target``."""
    session = _SESSION.get()
    t = Path(target)
    if session is not None:
        try:
            part = partial_path(Path(os.path.realpath(t)))
        except OSError:
            return t
        if part in session._pending:
            return part
    return t


def write_file(path: PathLike, data: bytes | str, kind: Kind, make_parents: bool = False) -> Path:
    """Write ``data`` (str: UTF-8) to ``path`` atomically as a ``kind`` output; returns the path.

    With ``make_parents`` missing folders are created. InputError for every failure."""
    p = Path(path)
    if make_parents:
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create folder {p.parent}: {exc.strerror}") from None
    payload = data.encode("utf-8") if isinstance(data, str) else data
    with AtomicOutput(p, kind) as out:
        out.write(payload)
    return p


def write_files(items: list[tuple[PathLike, bytes | str, Kind]]) -> list[Path]:
    """Write several ``(path, data, kind)`` outputs as one: every partial file is written before
    any is renamed into place, so a refusal or a write error (a full disk) changes none of the
    targets. Returns the paths."""
    outs: list[AtomicOutput] = []
    try:
        for path, data, kind in items:
            outs.append(AtomicOutput(path, kind))
            outs[-1].write(data.encode("utf-8") if isinstance(data, str) else data)
            outs[-1].flush()
    except BaseException:
        for out in outs:
            out.discard()
        raise
    for i, out in enumerate(outs):
        try:
            out.commit()
        except BaseException:
            for rest in outs[i + 1 :]:
                rest.discard()
            raise
    return [Path(p) for p, _, _ in items]


def render_figure(fig, path: PathLike, **savefig_kw) -> bytes:
    """A matplotlib figure rendered in memory in the format of ``path``'s suffix (PNG without one)."""
    import io

    p = Path(path)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format=p.suffix[1:].lower() or "png", **savefig_kw)
    except ValueError as exc:  # an unknown format
        raise InputError(f"cannot write {p}: {exc}") from None
    return buf.getvalue()


def save_figure(fig, path: PathLike, **savefig_kw) -> Path:
    """Render a matplotlib figure (format from the suffix) and write it atomically to ``path``."""
    return write_file(path, render_figure(fig, path, **savefig_kw), "figure")
