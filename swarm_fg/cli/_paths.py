"""Checks of the file arguments of ``swarm-fg`` commands, made before any long work and before
any output file is opened (an output opened for writing is truncated at once, so a clash found
later would already have destroyed the file).

Every check raises :class:`swarm_fg.core.errors.InputError`, one line naming the flag. ``label`` is
what the message calls the argument: a flag (``--out``) or a positional's role (``the run log``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Union

from ..core.atomic import Kind, check_target
from ..core.errors import InputError

__all__ = [
    "same_file",
    "input_file",
    "input_files",
    "output_file",
    "output_dir",
    "figure_file",
    "check_distinct",
    "check_kinds",
    "add_force_argument",
]

PathLike = Union[str, "os.PathLike[str]"]
#: (label, path) pairs; a None path (an option not given) is skipped
Named = Iterable[tuple[str, PathLike | None]]


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` name the same file: the same resolved path (symlinks, ``..``), or,
    when both exist, the same file on disk (hard links, case-insensitive file systems)."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.resolve() == pb.resolve():
            return True
        return pa.exists() and pb.exists() and os.path.samefile(pa, pb)
    except OSError:
        return False


def input_file(path: PathLike, label: str, allow_folder: bool = False) -> Path:
    """``path`` as an existing regular file (or, with ``allow_folder``, a folder): not a
    device, FIFO or socket, which may never end (/dev/zero) or block a reader forever."""
    p = Path(path)
    if p.is_dir():
        if allow_folder:
            return p
        raise InputError(f"{label} {p} is a folder, not a file")
    if not p.exists():
        raise InputError(f"{label} {p} does not exist")
    if not p.is_file():
        raise InputError(f"{label} {p} is not a regular file (a device, pipe or socket); give a file")
    return p


def input_files(named: Named) -> None:
    """:func:`input_file` on each (label, path) pair given (None paths skipped)."""
    for label, path in named:
        if path is not None:
            input_file(path, label)


def output_file(path: PathLike, label: str, make_parents: bool = False, kind: Kind | None = None) -> Path:
    """``path`` as a file that can be written: not an existing folder, in an existing folder
    (or, with ``make_parents``, the writer creates the missing folders: then no existing
    ancestor may be a file). With ``kind`` (a :data:`swarm_fg.core.atomic.Kind`) also
    what the writer would refuse: an existing file swarm_fg did not write (without ``--force``),
    or one another swarm-fg process is writing."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{label} {p} is a folder; give a file name")
    parent = p.parent
    if make_parents:
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise InputError(f"{label} {p}: {parent} is not a folder")
    if not parent.exists():
        raise InputError(f"{label} {p}: folder {parent} does not exist")
    if kind is not None:
        check_kinds([(label, p, kind)])
    return p


def check_kinds(outputs: Iterable[tuple[str, PathLike | None, Kind]]) -> None:
    """Refuse, before any work, outputs ``(label, path, kind)`` their writer would refuse (see
    :func:`swarm_fg.core.atomic.check_target`); a None path is skipped. The message names the flag."""
    for label, path, kind in outputs:
        if path is None:
            continue
        try:
            check_target(path, kind)
        except InputError as exc:
            raise InputError(f"{label}: {exc}") from None


def add_force_argument(p) -> None:
    """Add ``--force`` (replace existing output files swarm_fg did not write) to parser ``p``."""
    p.add_argument(
        "--force",
        action="store_true",
        help="replace existing output files even if swarm_fg did not write them (or a partial log "
        "left by a killed run)",
    )


def output_dir(path: PathLike, label: str) -> Path:
    """``path`` as a folder to write into (created with its parents if missing): not a file, and
    no existing ancestor a file."""
    p = Path(path)
    probe = p
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise InputError(f"{label} {p}: {probe} is a file, not a folder")
    return p


def figure_file(path: PathLike, label: str = "--plot") -> Path:
    """The file a figure saved as ``path`` ends up in, checked like :func:`output_file`.

    Matplotlib takes the format from the suffix; without one it writes PNG to ``PATH.png``
    (a trailing dot dropped). An unknown suffix is refused here, not after the work.
    """
    from matplotlib.backend_bases import FigureCanvasBase

    from ..calibration.plots import figure_path

    if Path(path).is_dir():
        raise InputError(f"{label} {path} is a folder; give a file name")
    target = figure_path(path)
    fmt = target.suffix[1:].lower()
    if fmt not in FigureCanvasBase.get_supported_filetypes():
        raise InputError(f"{label} {path}: unknown figure format {fmt!r} (use .png, .pdf or .svg)")
    return output_file(target, label)


def check_distinct(inputs: Named, outputs: Named) -> None:
    """Refuse an output that names the same file as an input, or as another output."""
    ins = [(label, p) for label, p in inputs if p is not None]
    outs = [(label, p) for label, p in outputs if p is not None]
    for i, (out_label, out) in enumerate(outs):
        for in_label, src in ins:
            if same_file(out, src):
                raise InputError(f"{out_label} {out} is the same file as {in_label} {src}: refusing to overwrite it")
        for other_label, other in outs[:i]:
            if same_file(out, other):
                raise InputError(f"{other_label} and {out_label} name the same file {out}")
