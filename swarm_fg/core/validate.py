"""Checks of numeric inputs and of the amount of work a request asks for, shared by the
command-line flags (through :mod:`swarm_fg.cli._values`), the settings dataclasses and the
TOML files they are loaded from.

Every check returns the value (converted) or raises ``error`` (:class:`InputError` unless a
caller passes :class:`ConfigError`) with one line naming the value and saying what is allowed.
A request whose work would exceed one of the limits below is refused before it starts, with
the reason and the limit.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any

from .errors import InputError

__all__ = [
    "MAX_ROBOTS",
    "MAX_SEED",
    "MAX_DURATION_S",
    "MAX_SIM_ROBOT_SECONDS",
    "MAX_KEYFRAMES",
    "MAX_TIME_BINS",
    "MAX_UKF_OUTPUTS",
    "MAX_SWEEP_RUNS",
    "MIN_SIGMA",
    "MAX_LIST_ITEMS",
    "MAX_BOARD_SIDE",
    "MAX_PLAYBACK_SPEED",
    "number",
    "positive",
    "non_negative",
    "fraction",
    "integer",
    "seed",
    "port",
    "float32",
    "check_work",
    "check_sim_work",
    "check_keyframes",
    "check_time_bins",
    "check_ukf_outputs",
    "check_numeric_fields",
    "MAX_SIGMA",
    "MAX_SETTING_MAGNITUDE",
    "MAX_RANGE_M",
    "setting_bound",
]

#: robots of one simulated run or registry
MAX_ROBOTS = 1000
#: largest random seed (numpy takes any non-negative integer; 32 bits keep run keys and logs portable)
MAX_SEED = 2**32 - 1
#: longest run or window a command accepts, s (a bit over 11 days)
MAX_DURATION_S = 1e6
#: simulated robots x seconds of one run (200 robots for 5000 s; a 20-robot hour is 72 000)
MAX_SIM_ROBOT_SECONDS = 1e6
#: keyframes of one factor-graph estimate, all robots (20 robots x 1 h at 0.1 s is 720 000)
MAX_KEYFRAMES = 1e6
#: evaluation times of one comparison (duration / dt)
MAX_TIME_BINS = 1e6
#: pose outputs of one UKF run, all robots (robots x duration / output interval)
MAX_UKF_OUTPUTS = 1e7
#: runs of one sweep grid
MAX_SWEEP_RUNS = 100_000
#: items of one integer list or range given as text ("1-10")
MAX_LIST_ITEMS = 100_000
#: squares along a side of a calibration board
MAX_BOARD_SIDE = 100
#: pseudo-terminal playback speed, x real time
MAX_PLAYBACK_SPEED = 1e6
#: smallest measurement or prior sigma of an estimator (m or rad; 1/sigma^2 must stay finite)
MIN_SIGMA = 1e-6
#: largest sigma (or sigma growth rate) of a settings field, m or rad (10 km: its square, times a
#: distance or a time, must stay finite; a physically sensible sigma is well below a metre)
MAX_SIGMA = 1e4
#: largest magnitude of any other numeric settings field (sums and squares of it stay finite)
MAX_SETTING_MAGNITUDE = 1e12
#: longest range a detection may report, m (the IR sensor reaches ~1 m, cameras tens of metres);
#: estimators drop and count detections beyond it like other invalid ones
MAX_RANGE_M = 1e4


def _as_float(value: Any, name: str, error: type[Exception]) -> float:
    """``value`` as a float: numbers and numeric text; bools and other objects refused."""
    if isinstance(value, bool):
        raise error(f"{name} must be a number, got {value!r}")
    if isinstance(value, numbers.Real):
        try:
            return float(value)
        except OverflowError:
            raise error(f"{name} must be a finite number, got {value}") from None
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            raise error(f"{name} must be a number, got {value!r}") from None
    raise error(f"{name} must be a number, got {value!r}")


def number(
    value: Any,
    name: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    error: type[Exception] = InputError,
) -> float:
    """``value`` as a finite float in [lo, hi] (an open end with ``lo_open``/``hi_open``)."""
    x = _as_float(value, name, error)
    if not math.isfinite(x):
        raise error(f"{name} must be a finite number, got {x}")
    too_low = lo is not None and (x <= lo if lo_open else x < lo)
    too_high = hi is not None and (x >= hi if hi_open else x > hi)
    if too_low or too_high:
        raise error(f"{name} must be {_interval(lo, hi, lo_open, hi_open)}, got {x:g}")
    return x


def _interval(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    """Words for an allowed interval: "positive", ">= 0 and <= 1e+06", ..."""
    parts = []
    if lo == 0 and lo_open:
        parts.append("positive")
    elif lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    return " and ".join(parts)


def positive(value: Any, name: str, hi: float | None = None, *, error: type[Exception] = InputError) -> float:
    """``value`` as a finite float > 0 (and <= ``hi``)."""
    return number(value, name, 0.0, hi, lo_open=True, error=error)


def non_negative(value: Any, name: str, hi: float | None = None, *, error: type[Exception] = InputError) -> float:
    """``value`` as a finite float >= 0 (and <= ``hi``)."""
    return number(value, name, 0.0, hi, error=error)


def fraction(value: Any, name: str, *, error: type[Exception] = InputError) -> float:
    """``value`` as a float in [0, 1]."""
    return number(value, name, 0.0, 1.0, error=error)


def integer(
    value: Any, name: str, lo: int | None = None, hi: int | None = None, *, error: type[Exception] = InputError
) -> int:
    """``value`` as an int in [lo, hi]: ints, whole floats and integer text; bools refused."""
    if isinstance(value, bool):
        raise error(f"{name} must be a whole number, got {value!r}")
    if isinstance(value, str):
        text = value.strip()
        try:
            n = int(text)
        except ValueError:
            raise error(f"{name} must be a whole number, got {value!r}") from None
    elif isinstance(value, numbers.Integral):
        n = int(value)
    elif isinstance(value, numbers.Real) and math.isfinite(value) and float(value).is_integer():
        n = int(value)
    else:
        raise error(f"{name} must be a whole number, got {value!r}")
    if (lo is not None and n < lo) or (hi is not None and n > hi):
        shown = n if abs(n) < 10**15 else f"{float(n):.3g}"
        raise error(f"{name} must be {_int_interval(lo, hi)}, got {shown}")
    return n


def _int_interval(lo: int | None, hi: int | None) -> str:
    """Words for an allowed integer interval."""
    if lo is not None and hi is not None:
        return f"{lo}..{hi}"
    return f">= {lo}" if lo is not None else f"<= {hi}"


def seed(value: Any, name: str = "seed", *, error: type[Exception] = InputError) -> int:
    """A random seed: an integer 0..MAX_SEED."""
    return integer(value, name, 0, MAX_SEED, error=error)


def port(value: Any, name: str = "port", *, error: type[Exception] = InputError) -> int:
    """A TCP port 0..65535 (0: any free port)."""
    return integer(value, name, 0, 65535, error=error)


#: largest finite float32
_FLOAT32_MAX = 3.4028234663852886e38


def float32(value: Any, name: str, *, error: type[Exception] = InputError) -> float:
    """A finite number that fits a 32-bit float field (firmware constants)."""
    return number(value, name, -_FLOAT32_MAX, _FLOAT32_MAX, error=error)


def check_work(
    what: str, amount: float, limit: float, advice: str = "", *, error: type[Exception] = InputError
) -> None:
    """Refuse a request of ``amount`` units of work above ``limit``; ``what`` names the units."""
    if not amount <= limit:
        shown = "unbounded" if not math.isfinite(amount) else f"{amount:.3g}"
        raise error(f"{what} would be {shown}, over the limit of {limit:g}" + (f"; {advice}" if advice else ""))


def check_sim_work(robots: int, duration_s: float, *, error: type[Exception] = InputError) -> None:
    """Refuse a simulated run beyond MAX_ROBOTS, MAX_DURATION_S or MAX_SIM_ROBOT_SECONDS."""
    integer(robots, "robots", 1, MAX_ROBOTS, error=error)
    positive(duration_s, "duration (s)", MAX_DURATION_S, error=error)
    check_work(
        "the simulation (robots x seconds)",
        robots * duration_s,
        MAX_SIM_ROBOT_SECONDS,
        "simulate fewer robots or a shorter time",
        error=error,
    )


def check_keyframes(robots: int, duration_s: float, interval_s: float, *, error: type[Exception] = InputError) -> None:
    """Refuse a factor-graph estimate of more than MAX_KEYFRAMES keyframes (robots x duration / interval)."""
    check_work(
        f"the keyframes ({robots} robots x {duration_s:g} s / {interval_s:g} s)",
        robots * duration_s / interval_s,
        MAX_KEYFRAMES,
        "use a longer keyframe interval",
        error=error,
    )


def check_time_bins(duration_s: float, dt_s: float, *, error: type[Exception] = InputError) -> None:
    """Refuse an evaluation on more than MAX_TIME_BINS times (duration / dt)."""
    check_work(
        f"the evaluation times ({duration_s:g} s / dt {dt_s:g} s)",
        duration_s / dt_s,
        MAX_TIME_BINS,
        "use a longer --dt",
        error=error,
    )


def check_ukf_outputs(
    robots: int, duration_s: float, interval_s: float, *, error: type[Exception] = InputError
) -> None:
    """Refuse a UKF run writing more than MAX_UKF_OUTPUTS poses (robots x duration / output interval)."""
    check_work(
        f"the UKF outputs ({robots} robots x {duration_s:g} s / {interval_s:g} s)",
        robots * duration_s / interval_s,
        MAX_UKF_OUTPUTS,
        "use a longer output interval",
        error=error,
    )


def check_numeric_fields(obj: Any, prefix: str = "", *, error: type[Exception] = InputError) -> None:
    """Every field of the dataclass ``obj`` annotated as a number holds a finite number (an int
    field a whole number; None where the annotation allows it); a bool field holds a bool."""
    for f in dataclasses.fields(obj):
        kind, optional = _field_kind(f)
        value = getattr(obj, f.name)
        label = f"{prefix}{f.name}"
        if kind is None or (value is None and optional):
            continue
        if kind == "bool":
            if not isinstance(value, bool):
                raise error(f"{label} must be true or false, got {value!r}")
        elif kind == "int":
            integer(value, label, error=error)
        else:
            bound = setting_bound(f.name)
            number(value, label, -bound, bound, error=error)


def setting_bound(name: str) -> float:
    """The largest magnitude a numeric settings field ``name`` may hold: MAX_SIGMA for sigmas
    (names holding ``sigma``), else MAX_SETTING_MAGNITUDE (a bound that keeps the estimators'
    arithmetic finite; a time of 1e9 s still means "never")."""
    if "sigma" in name:
        return MAX_SIGMA
    return MAX_SETTING_MAGNITUDE


def _field_kind(f: dataclasses.Field) -> tuple[str | None, bool]:
    """("bool" | "int" | "float" | None, whether None is allowed) from a field's annotation."""
    text = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    parts = {p.strip() for p in text.replace("Optional[", "").replace("]", "").split("|")}
    optional = "None" in parts or "Optional[" in text
    parts.discard("None")
    if parts == {"bool"}:
        return "bool", optional
    if parts == {"int"}:
        return "int", optional
    if parts in ({"float"}, {"int", "float"}):
        return "float", optional
    return None, optional
