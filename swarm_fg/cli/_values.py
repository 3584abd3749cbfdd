"""argparse ``type=`` functions for the numeric flags of ``swarm-fg`` commands.

Each is a thin wrapper over a check of :mod:`swarm_fg.core.validate` (the same checks the settings
and TOML files go through): a bad value becomes argparse's one-line "argument --flag: ..."
error before the command starts.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TypeVar

from ..core import validate
from ..core.errors import InputError

_T = TypeVar("_T")

__all__ = [
    "finite_float",
    "positive_float",
    "non_negative_float",
    "fraction",
    "float_in",
    "int_in",
    "positive_int",
    "non_negative_int",
    "seed",
    "port",
    "float32",
    "image_size",
]


def _wrap(check: Callable[[str], _T], what: str) -> Callable[[str], _T]:
    """An argparse type calling ``check(text)``; its InputError becomes argparse's error."""

    def convert(text: str) -> _T:
        try:
            return check(text)
        except InputError as exc:
            raise argparse.ArgumentTypeError(str(exc).replace("value must", "must", 1)) from None

    convert.__name__ = what  # argparse names the type in "invalid <name> value" messages
    return convert


def finite_float(text: str) -> float:
    """Any finite number."""
    return validate.number(text, "value")


def positive_float(hi: float | None = None) -> Callable[[str], float]:
    """A finite number > 0 (and <= ``hi``)."""
    return _wrap(lambda t: validate.positive(t, "value", hi), "positive number")


def non_negative_float(hi: float | None = None) -> Callable[[str], float]:
    """A finite number >= 0 (and <= ``hi``)."""
    return _wrap(lambda t: validate.non_negative(t, "value", hi), "number >= 0")


def fraction(text: str) -> float:
    """A number in [0, 1]."""
    return validate.fraction(text, "value")


def float_in(
    lo: float | None, hi: float | None, lo_open: bool = False, hi_open: bool = False
) -> Callable[[str], float]:
    """A finite number in the interval [lo, hi] (open ends as asked)."""
    return _wrap(lambda t: validate.number(t, "value", lo, hi, lo_open=lo_open, hi_open=hi_open), "number")


def int_in(lo: int | None, hi: int | None) -> Callable[[str], int]:
    """A whole number in [lo, hi]."""
    return _wrap(lambda t: validate.integer(t, "value", lo, hi), "whole number")


def positive_int(hi: int) -> Callable[[str], int]:
    """A whole number 1..hi."""
    return int_in(1, hi)


def non_negative_int(hi: int) -> Callable[[str], int]:
    """A whole number 0..hi."""
    return int_in(0, hi)


def image_size(text: str) -> tuple[int, int]:
    """``WxH`` in pixels, each 1..100000."""
    parts = text.lower().split("x")
    if len(parts) != 2:
        raise InputError(f"value must look like 1920x1080, got {text!r}")
    w = validate.integer(parts[0], "the width", 1, 100_000)
    h = validate.integer(parts[1], "the height", 1, 100_000)
    return w, h


finite_float = _wrap(finite_float, "number")
fraction = _wrap(fraction, "number in 0..1")
seed = _wrap(lambda t: validate.seed(t, "value"), "seed")
port = _wrap(lambda t: validate.port(t, "value"), "port")
float32 = _wrap(lambda t: validate.float32(t, "value"), "number")
image_size = _wrap(image_size, "image size")
