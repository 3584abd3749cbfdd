"""Reading the project's input text and TOML files (settings, calibration, registries, grids, sweeps)
with one error policy."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

from .errors import ConfigError, InputError

__all__ = ["read_text", "read_toml"]


def read_text(path: str | os.PathLike[str], what: str, encoding: str = "utf-8") -> str:
    """The text of the file at ``path``; ``what`` names it in errors ("sweep file", ...).

    Raises InputError when the file is missing or cannot be read or decoded.
    """
    p = Path(path)
    try:
        return p.read_text(encoding=encoding)
    except FileNotFoundError:
        raise InputError(f"no such {what}: {p}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {what} {p}: {exc}") from None


def read_toml(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """Parse the TOML file at ``path``; ``what`` names it in errors ("robot registry", ...).

    Raises InputError when the file cannot be read and ConfigError when it is not valid TOML.
    """
    p = Path(path)
    text = read_text(p, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {p} is not valid TOML: {exc}") from None
