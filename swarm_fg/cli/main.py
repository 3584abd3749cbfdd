"""``swarm-fg``: the command-line entry point.

Each subcommand lives in its own module ``swarm_fg.cli.<name>`` exposing
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``. Heavy imports
happen inside ``func`` so ``swarm-fg --help`` stays fast. Library errors
(:class:`swarm_fg.core.errors.SwarmFGError`) become one line on stderr and a non-zero exit code.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import sys
import typing

from .. import __version__
from ..core.atomic import output_session, overwrite_allowed
from ..core.errors import SwarmFGError
from ._extras import missing_extra

__all__ = ["main", "build_parser", "OneLineArgumentParser", "SUBCOMMAND_MODULES"]

#: Subcommand modules, in the order ``--help`` lists them.
SUBCOMMAND_MODULES = (
    "demo",
    "simulate",
    "simulate_decentral",
    "batch",
    "track",
    "ukf",
    "compare",
    "export",
    "import_cmd",
    "calibrate",
    "mocap",
    "decode",
    "send",
    "info",
    "sweep",
)


class OneLineArgumentParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr with a pointer to ``--help``
    (exit code 2); subcommand parsers are made of the same class."""

    def error(self, message: str) -> typing.NoReturn:
        """Print ``PROG: error: MESSAGE (see PROG --help)`` and exit with code 2."""
        text = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: error: {text} (see {self.prog} --help)\n")


#: the command name each subcommand module registers, where it differs from the module's name
_COMMAND_NAMES = {"import_cmd": "import", "simulate_decentral": "simulate-decentral"}


def _command_in(argv: list[str]) -> str | None:
    """The subcommand module ``argv`` names (its first word that is not an option), or None."""
    first = next((a for a in argv if not a.startswith("-")), None)
    for name in SUBCOMMAND_MODULES:
        if first == _COMMAND_NAMES.get(name, name):
            return name
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser: with ``argv`` naming a subcommand, only that one is registered (each
    subcommand's options cost some milliseconds to build); otherwise every subcommand is."""
    parser = OneLineArgumentParser(
        prog="swarm-fg",
        description=(
            "Relative localization for low-cost robot swarms: simulate runs, estimate poses with a "
            "factor graph (live iSAM2 or batch), compare with the paper's UKF, talk to the gateway."
        ),
    )
    parser.add_argument("--version", action="version", version=f"swarm-fg {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    only = _command_in(argv) if argv is not None else None
    for name in SUBCOMMAND_MODULES if only is None else (only,):
        importlib.import_module(f"{__package__}.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``swarm-fg``; returns the process exit code."""
    parser = build_parser(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error already printed in one line
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    session = None
    try:
        # (the command's outputs are renamed into place together at the end of the session; from
        # then on a Ctrl-C or SIGTERM no longer interrupts it: the command has succeeded)
        with overwrite_allowed(getattr(args, "force", False)), output_session(restore_signals=False) as session:
            code = int(args.func(args) or 0)
        _flush_stdout()
        return code
    except SwarmFGError as exc:
        text = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        print(f"swarm-fg {args.command}: error: {text}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"swarm-fg {args.command}: interrupted", file=sys.stderr)
        return 130
    except ImportError as exc:
        extra = missing_extra(exc)
        if extra is not None:
            hint = " (or run it with --serial)" if extra == "sweep" else ""
            print(
                f"swarm-fg {args.command} needs the {extra} extra: pip install 'swarm-fg[{extra}]'{hint}",
                file=sys.stderr,
            )
            return 1
        # a Ctrl-C that lands inside an extension module's initialisation (gtsam's is slow)
        # surfaces as an ImportError whose context is the KeyboardInterrupt
        if not isinstance(exc.__cause__ or exc.__context__, KeyboardInterrupt):
            raise
        print(f"swarm-fg {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as exc:
        if exc.errno not in _STDOUT_ERRORS:
            raise
        _silence_stdout()
        print(f"swarm-fg {args.command}: error: cannot write standard output: {exc.strerror}", file=sys.stderr)
        return 1
    finally:
        if session is not None:
            session.restore_signals()


#: errors of a full or failing standard output (``--json > /dev/full``): one line, not a traceback
_STDOUT_ERRORS = (errno.ENOSPC, errno.EIO, errno.EFBIG, errno.EDQUOT)


def _flush_stdout() -> None:
    """Flush standard output now, so a full disk under it is reported (OSError) instead of at exit."""
    sys.stdout.flush()


def _silence_stdout() -> None:
    """Point the standard output descriptor at /dev/null, so the interpreter's final flush of the
    unwritable buffer does not print a second error."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError):
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
