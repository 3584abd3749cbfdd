"""Reading the project's input text, TOML and JSON files (settings, calibration, registries, grids,
sweeps, camera calibrations) with one error policy: every failure is one line naming the file.

A configuration file above :data:`MAX_CONFIG_BYTES` is refused unread; one nested too deeply
for the parser (RecursionError) or too big for memory (MemoryError) is refused too.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Any

from .errors import ConfigError, InputError

__all__ = ["read_text", "read_toml", "read_json", "parse_json", "MAX_CONFIG_BYTES"]

#: largest settings, registry, grid, calibration or camera file read, bytes (16 MiB; real ones are a few kB)
MAX_CONFIG_BYTES = 16 * 1024 * 1024


def read_text(path: str | os.PathLike[str], what: str, encoding: str = "utf-8") -> str:
    """The text of the file at ``path``; ``what`` names it in errors ("sweep file", ...).

    Raises InputError when the file is missing or cannot be read or decoded.
    """
    p = Path(path)
    try:
        if p.is_file() and p.stat().st_size > MAX_CONFIG_BYTES:
            raise InputError(
                f"{what} {p} is {p.stat().st_size:,} bytes, over the limit of {MAX_CONFIG_BYTES:,} "
                "for a configuration file"
            )
        return p.read_text(encoding=encoding)
    except FileNotFoundError:
        raise InputError(f"no such {what}: {p}") from None
    except MemoryError:
        raise InputError(f"cannot read {what} {p}: out of memory") from None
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
    except RecursionError:
        raise ConfigError(f"{what} {p} is nested too deeply to read") from None
    except MemoryError:
        raise ConfigError(f"{what} {p} is too big to read (out of memory)") from None


def parse_json(text: str | bytes, what: str, where: str = "") -> Any:
    """``text`` parsed as JSON; ConfigError (naming ``what`` and ``where``) when it is not JSON,
    nests too deeply or does not fit in memory."""
    name = f"{what} {where}".strip()
    try:
        return json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{name} is not valid JSON: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{name} is nested too deeply to read") from None
    except MemoryError:
        raise ConfigError(f"{name} is too big to read (out of memory)") from None


def read_json(path: str | os.PathLike[str], what: str) -> Any:
    """Parse the JSON file at ``path`` (at most :data:`MAX_CONFIG_BYTES`); InputError when it cannot
    be read, ConfigError when it is not valid JSON or nests too deeply."""
    p = Path(path)
    return parse_json(read_text(p, what), what, str(p))
