"""Calibration files: TOML, SI units, with the method, date and source recorded.

Layout (``format = "swarm_fg.calibration/1"``)::

    format = "swarm_fg.calibration/1"

    [meta]
    method = "power law m = A d_m^B, log-log least squares, saturated points excluded"
    date = "2026-12-14T10:00:00+00:00"      # when the calibration was made (ISO 8601, UTC)
    source = "calib.csv"                    # the data it was made from
    tool = "swarm-fg 0.1.0"

    [default]              # optional: applies to every robot without its own entry
    range_a = 0.1026       # magnitude = range_a * d_m ** range_b  (d in metres)
    range_b = -1.883

    [[robots]]             # per receiver (any RobotInfo field may be given)
    id = 3
    range_a = 0.11
    range_b = -1.9
    d_min_m = 0.31         # extra keys (fit quality, valid range) are kept but not applied
    wheel_base_m = 0.11

    [noise]                # optional: from `swarm-fg calibrate noise`
    sigma_range_m = 0.072          # recommended for a robust-kernel estimator
    sigma_bearing_rad = 0.02
    robust = "cauchy"              # the kernel huber_k is the width of (sigmas)
    huber_k = 2.385

    [[pairs]]              # optional: per receiver x transmitter pair
    receiver = 3
    transmitter = 5
    range_a = 0.095
    range_b = -1.9

Only :class:`swarm_fg.core.events.RobotInfo` fields (``range_a``, ``range_b``, ``wheel_base_m``,
``beacon_hz``, ``bin``) are applied to a run; the rest documents the fit. Pair calibrations go
into ``RunConfig.params["range_pairs"]`` (a list of ``{receiver, transmitter, range_a,
range_b}``) so that a converter that knows the transmitter can use them, see
:func:`range_law_for`.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.atomic import write_file
from ..core.errors import ConfigError
from ..core.events import RobotInfo, RunConfig
from ..core.tomlfile import read_toml
from .range_fit import RANGE_EXPONENT_MAX

__all__ = [
    "FORMAT",
    "CalibrationFile",
    "load_calibration",
    "load_calibration_file",
    "noise_estimator_overrides",
    "NOISE_ESTIMATOR_KEYS",
    "save_calibration",
    "apply_calibration",
    "range_law_for",
    "utc_now_iso",
]

log = logging.getLogger(__name__)

FORMAT = "swarm_fg.calibration/1"
_ROBOT_FIELDS = {f.name for f in dataclasses.fields(RobotInfo)} - {"id"}


def utc_now_iso() -> str:
    """The current time as an ISO 8601 UTC string (seconds resolution)."""
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


@dataclass
class CalibrationFile:
    """The content of one calibration file (SI units)."""

    meta: dict[str, Any] = field(default_factory=dict)  #: method, date, source, tool, ...
    robots: dict[int, dict[str, Any]] = field(default_factory=dict)  #: id -> entry (RobotInfo fields + extras)
    pairs: dict[tuple[int, int], dict[str, Any]] = field(default_factory=dict)  #: (receiver, transmitter) -> entry
    default: dict[str, Any] | None = None  #: entry for robots without their own
    noise: dict[str, Any] | None = None  #: measured noise / recommended estimator sigmas ([noise] table)

    def robot_fields(self, robot_id: int) -> dict[str, Any]:
        """The RobotInfo fields this file sets for ``robot_id`` (its own entry, else the default)."""
        entry = self.robots.get(robot_id, self.default or {})
        return {k: v for k, v in entry.items() if k in _ROBOT_FIELDS}


def _check_law(entry: Mapping[str, Any], where: str) -> None:
    if "range_a" in entry or "range_b" in entry:
        a, b = entry.get("range_a"), entry.get("range_b")
        if not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
            raise ConfigError(f"{where}: range_a and range_b must both be numbers")
        if not (a > 0 and math.isfinite(a)) or not (b < RANGE_EXPONENT_MAX and math.isfinite(b)):
            raise ConfigError(
                f"{where}: need range_a > 0 and range_b < {RANGE_EXPONENT_MAX} (magnitude falls with "
                f"distance), got range_a={a}, range_b={b}"
            )


def load_calibration_file(path: str | os.PathLike[str]) -> CalibrationFile:
    """Read and validate a calibration TOML file; ConfigError/InputError with the reason."""
    p = Path(path)
    data = read_toml(p, "calibration file")
    fmt = data.get("format", FORMAT)
    if fmt != FORMAT:
        raise ConfigError(f"{p}: unsupported calibration format {fmt!r} (expected {FORMAT!r})")
    out = CalibrationFile(meta=dict(data.get("meta", {})))
    if "default" in data:
        _check_law(data["default"], f"{p} [default]")
        out.default = dict(data["default"])
    if "noise" in data:
        out.noise = dict(data["noise"])
    for i, entry in enumerate(data.get("robots", [])):
        if "id" not in entry or not isinstance(entry["id"], int):
            raise ConfigError(f"{p}: robots entry {i} has no integer 'id'")
        _check_law(entry, f"{p} robot {entry['id']}")
        out.robots[int(entry["id"])] = {k: v for k, v in entry.items() if k != "id"}
    for i, entry in enumerate(data.get("pairs", [])):
        try:
            key = (int(entry["receiver"]), int(entry["transmitter"]))
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"{p}: pairs entry {i} needs integer 'receiver' and 'transmitter'") from None
        _check_law(entry, f"{p} pair {key}")
        out.pairs[key] = {k: v for k, v in entry.items() if k not in ("receiver", "transmitter")}
    return out


#: [noise] keys that are estimator settings (swarm_fg.solvers.EstimatorSettings field names)
NOISE_ESTIMATOR_KEYS = ("sigma_range_m", "sigma_range_per_m", "sigma_bearing_rad", "huber_k")


def noise_estimator_overrides(noise: Mapping[str, Any] | None) -> dict[str, Any]:
    """The estimator settings a ``[noise]`` table recommends (``sigma_range_m``, m, the core of
    good readings beside the robust kernel; ``robust``, the kernel's name, and ``huber_k``, its
    width in sigmas; ``sigma_bearing_rad``, rad), as ``EstimatorSettings.with_overrides``
    keywords; ConfigError on a non-positive value or a kernel name that is not a string (the
    settings check the name)."""
    out: dict[str, Any] = {}
    if noise and "robust" in noise:
        if not isinstance(noise["robust"], str):
            raise ConfigError(f"[noise] robust must be a kernel name, got {noise['robust']!r}")
        out["robust"] = noise["robust"]
    for key in NOISE_ESTIMATOR_KEYS:
        if noise and key in noise:
            v = noise[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"[noise] {key} must be a positive number, got {v!r}")
            out[key] = float(v)
    return out


def load_calibration(path: str | os.PathLike[str]) -> dict[int, dict[str, Any]]:
    """Per-robot RobotInfo fields from a calibration file: ``{robot_id: {"range_a": .., ...}}``.

    Only robots with their own ``[[robots]]`` entry are listed (the ``[default]`` entry and
    pairs are in :func:`load_calibration_file`).
    """
    cal = load_calibration_file(path)
    return {rid: cal.robot_fields(rid) for rid in cal.robots}


def _clean_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (list, tuple)):
        return [_clean_value(x) for x in v]
    if isinstance(v, dict):
        return {k: _clean_value(x) for k, x in v.items() if _clean_value(x) is not None}
    if hasattr(v, "item"):  # numpy scalar
        return v.item()
    return v


def save_calibration(path: str | os.PathLike[str], cal: CalibrationFile) -> Path:
    """Write ``cal`` as TOML (None/NaN values are left out; a missing date is set to now)."""
    import tomlkit

    doc: dict[str, Any] = {"format": FORMAT}
    meta = dict(cal.meta)
    meta.setdefault("date", utc_now_iso())
    doc["meta"] = _clean_value(meta)
    if cal.default is not None:
        doc["default"] = _clean_value(cal.default)
    if cal.noise is not None:
        doc["noise"] = _clean_value(cal.noise)
    if cal.robots:
        doc["robots"] = [_clean_value({"id": rid, **e}) for rid, e in sorted(cal.robots.items())]
    if cal.pairs:
        doc["pairs"] = [
            _clean_value({"receiver": k[0], "transmitter": k[1], **e}) for k, e in sorted(cal.pairs.items())
        ]
    text = "# swarm_fg calibration file: SI units; magnitude = range_a * d_m ** range_b\n" + tomlkit.dumps(doc)

    return write_file(path, text, "calibration", make_parents=True)


def apply_calibration(
    config: RunConfig, calibration: CalibrationFile | Mapping[int, Mapping[str, Any]], use_default: bool = True
) -> RunConfig:
    """A copy of ``config`` with the calibrated RobotInfo fields (range_a, range_b, ...) replaced.

    ``calibration`` is a :class:`CalibrationFile` or a ``{robot_id: fields}`` mapping as
    returned by :func:`load_calibration`. Robots absent from it keep their values (or take the
    file's ``[default]`` when ``use_default``); calibration entries for robots not in the run
    are ignored with a log message. Pair laws go to ``params["range_pairs"]``.
    """
    if isinstance(calibration, CalibrationFile):
        cal = calibration
    else:
        cal = CalibrationFile(robots={int(k): dict(v) for k, v in calibration.items()})
    robots = []
    for r in config.robots:
        if r.id in cal.robots or (use_default and cal.default is not None):
            fields = cal.robot_fields(r.id)
            robots.append(dataclasses.replace(r, **fields))
        else:
            robots.append(r)
    unknown = sorted(set(cal.robots) - set(config.robot_ids))
    if unknown:
        log.info("calibration entries for robots not in this run ignored: %s", unknown)
    params = dict(config.params)
    if cal.pairs:
        params["range_pairs"] = [
            {"receiver": k[0], "transmitter": k[1], "range_a": float(e["range_a"]), "range_b": float(e["range_b"])}
            for k, e in sorted(cal.pairs.items())
            if "range_a" in e
        ]
    if cal.meta:
        params["calibration"] = {k: v for k, v in cal.meta.items() if isinstance(v, (str, int, float))}
    return dataclasses.replace(config, robots=tuple(robots), params=params)


def range_law_for(config: RunConfig, receiver: int, transmitter: int | None = None) -> tuple[float, float]:
    """The ``(a, b)`` power law to convert a magnitude seen by ``receiver`` from ``transmitter``.

    The pair law from ``config.params["range_pairs"]`` when one exists for the pair, else the
    receiver's ``range_a``/``range_b``. ConfigError when the receiver is uncalibrated (a = 0).
    """
    if transmitter is not None:
        for e in config.params.get("range_pairs", ()):
            if e["receiver"] == receiver and e["transmitter"] == transmitter:
                return float(e["range_a"]), float(e["range_b"])
    r = config.robot(receiver)
    if not r.range_a > 0:
        raise ConfigError(f"robot {receiver} has no range calibration (range_a = 0); apply a calibration file")
    return r.range_a, r.range_b
