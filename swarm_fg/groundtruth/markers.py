"""Which ArUco markers sit where on which robot: the marker map (MAP.toml).

Board frame (per robot): x and y in the marker plane, z out of the markers toward the camera,
metres; a marker drawn upright has its top edge toward board +y (OpenCV's marker frame).
The robot's heading is the board +x direction turned by ``heading_offset_rad`` (CCW), and
the robot's centre is ``center_offset_m`` (robot frame: forward, left) from the board origin.

MAP.toml (``format = "swarm_fg.markers/1"``)::

    format = "swarm_fg.markers/1"
    dictionary = "DICT_6X6_250"
    marker_size_m = 0.071                  # default for every marker (printed black square side)
    heading_offset_rad = -1.5707963267948966   # default: robot forward = board -y (original boards)

    [[robots]]                             # a two-marker board: first id at +x, second at -x,
    id = 2                                 # inner edges gap_m apart (default marker_size_m / 2)
    markers = [0, 1]

    [[robots]]                             # one marker centred on the robot
    id = 7
    markers = [12]
    heading_offset_rad = 0.0               # forward = marker +x (its right edge)

    [[robots]]                             # any layout: marker centres (and in-plane rotation)
    id = 9
    center_offset_m = [0.0, 0.0]
    layout = [{id = 20, x_m = 0.0, y_m = 0.04}, {id = 21, x_m = 0.0, y_m = -0.04, yaw_rad = 0.0}]

:func:`swarm_thesis_marker_map` builds the original project's convention (robot k carries
markers 2(k-2) at +x and 2(k-2)+1 at -x, 7.1 cm, 3.55 cm gap, forward = board -y).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ConfigError
from ..core.tomlfile import read_toml

__all__ = [
    "MarkerPlacement",
    "RobotBoard",
    "MarkerMap",
    "load_marker_map",
    "marker_map_from_dict",
    "swarm_thesis_marker_map",
    "marker_map_to_toml",
]

FORMAT = "swarm_fg.markers/1"
SWARM_THESIS_MARKER_SIZE_M = 0.071
SWARM_THESIS_GAP_M = 0.0355


@dataclass(frozen=True)
class MarkerPlacement:
    """One marker on a board: centre and in-plane rotation in the board frame."""

    id: int
    x_m: float
    y_m: float
    size_m: float  #: side of the black square, m
    yaw_rad: float = 0.0  #: rotation of the marker about board z, CCW

    def object_points(self) -> np.ndarray:
        """(4, 3) corners TL, TR, BR, BL in the board frame, m (z = 0)."""
        h = 0.5 * self.size_m
        local = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        xy = local @ np.array([[c, s], [-s, c]]) + [self.x_m, self.y_m]
        return np.column_stack([xy, np.zeros(4)])


@dataclass(frozen=True)
class RobotBoard:
    """The markers one robot carries and how its pose follows from the board's."""

    robot: int
    markers: tuple[MarkerPlacement, ...]
    heading_offset_rad: float = 0.0  #: robot heading = yaw of board +x + this, rad CCW
    center_offset_m: tuple[float, float] = (0.0, 0.0)  #: robot centre from board origin (forward, left), m

    @property
    def marker_ids(self) -> tuple[int, ...]:
        """Ids of this board's markers."""
        return tuple(m.id for m in self.markers)

    def placement(self, marker_id: int) -> MarkerPlacement:
        """The placement of ``marker_id`` on this board."""
        for m in self.markers:
            if m.id == marker_id:
                return m
        raise KeyError(marker_id)


@dataclass(frozen=True)
class MarkerMap:
    """All robots' boards plus the dictionary they are printed from."""

    boards: tuple[RobotBoard, ...]
    dictionary: str = "DICT_6X6_250"
    _by_marker: dict[int, RobotBoard] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        by: dict[int, RobotBoard] = {}
        robots = set()
        for b in self.boards:
            if b.robot in robots:
                raise ConfigError(f"robot {b.robot} appears twice in the marker map")
            robots.add(b.robot)
            for m in b.markers:
                if m.id in by:
                    raise ConfigError(f"marker {m.id} is on robots {by[m.id].robot} and {b.robot}")
                by[m.id] = b
        object.__setattr__(self, "_by_marker", by)

    def board_of(self, marker_id: int) -> RobotBoard | None:
        """The board carrying ``marker_id`` (None for markers not in the map)."""
        return self._by_marker.get(marker_id)

    @property
    def robot_ids(self) -> tuple[int, ...]:
        """Robot ids in map order."""
        return tuple(b.robot for b in self.boards)


def _pair_layout(ids: list[int], size: float, gap: float) -> tuple[MarkerPlacement, ...]:
    off = 0.5 * (gap + size)
    return (MarkerPlacement(ids[0], off, 0.0, size), MarkerPlacement(ids[1], -off, 0.0, size))


#: plausible marker edge lengths, m (a value outside is most likely in the wrong unit: cm, mm)
MARKER_SIZE_RANGE_M = (0.005, 1.0)


def _number(value: Any, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """``value`` as a float in [lo, hi]; ConfigError naming ``what`` otherwise (booleans are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{what} must be a number, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(f"{what} must be in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def _size(value: Any, what: str) -> float:
    lo, hi = MARKER_SIZE_RANGE_M
    return _number(value, f"{what} (m; a marker's edge is {lo * 1e3:g} mm to {hi:g} m)", lo, hi)


def _heading(value: Any, what: str) -> float:
    return _number(value, f"{what} (rad)", -2 * math.pi, 2 * math.pi)


def marker_map_from_dict(data: Mapping[str, Any], where: str = "marker map") -> MarkerMap:
    """Build a :class:`MarkerMap` from parsed MAP.toml content; ConfigError when invalid (a wrong
    type, or a size, offset or gap outside what a robot's marker board can be: a unit mistake)."""
    if data.get("format", FORMAT) != FORMAT:
        raise ConfigError(f"{where}: unsupported marker map format {data.get('format')!r}")
    size0 = _size(data.get("marker_size_m", SWARM_THESIS_MARKER_SIZE_M), f"{where}: marker_size_m")
    off0 = _heading(data.get("heading_offset_rad", 0.0), f"{where}: heading_offset_rad")
    boards = []
    entries = data.get("robots", [])
    if not isinstance(entries, list) or not all(isinstance(e, Mapping) for e in entries):
        raise ConfigError(f"{where}: 'robots' must be a list of [[robots]] tables")
    if not entries:
        raise ConfigError(f"{where}: no [[robots]] entries")
    for i, e in enumerate(entries):
        if isinstance(e.get("id"), bool) or not isinstance(e.get("id"), int):
            raise ConfigError(f"{where}: robots entry {i} has no integer 'id'")
        here = f"{where}: robot {e['id']}"
        size = _size(e.get("marker_size_m", size0), f"{here}: marker_size_m")
        try:
            if "layout" in e:
                placements = tuple(
                    MarkerPlacement(
                        int(m["id"]),
                        _number(m.get("x_m", 0.0), f"{here}: layout x_m", -1.0, 1.0),
                        _number(m.get("y_m", 0.0), f"{here}: layout y_m", -1.0, 1.0),
                        _size(m.get("size_m", size), f"{here}: layout size_m"),
                        _heading(m.get("yaw_rad", 0.0), f"{here}: layout yaw_rad"),
                    )
                    for m in e["layout"]
                )
            else:
                ids = [int(x) for x in e.get("markers", [])]
                if len(ids) == 1:
                    placements = (MarkerPlacement(ids[0], 0.0, 0.0, size),)
                elif len(ids) == 2:
                    gap = _number(e.get("gap_m", 0.5 * size), f"{here}: gap_m (m)", 0.0, 1.0)
                    placements = _pair_layout(ids, size, gap)
                else:
                    raise ConfigError(f"{here}: 'markers' must list 1 or 2 ids (use 'layout' for other boards)")
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{here}: bad marker layout ({exc})") from None
        if not placements:
            raise ConfigError(f"{here} has no markers")
        co = e.get("center_offset_m", [0.0, 0.0])
        if not isinstance(co, (list, tuple)) or len(co) != 2:
            raise ConfigError(f"{here}: center_offset_m must be [x, y] in metres, got {co!r}")
        center = tuple(_number(c, f"{here}: center_offset_m", -1.0, 1.0) for c in co)
        heading = _heading(e.get("heading_offset_rad", off0), f"{here}: heading_offset_rad")
        boards.append(RobotBoard(int(e["id"]), placements, heading, (center[0], center[1])))
    return MarkerMap(tuple(boards), str(data.get("dictionary", "DICT_6X6_250")))


def load_marker_map(path: str | os.PathLike[str]) -> MarkerMap:
    """Read MAP.toml; InputError if missing, ConfigError if invalid."""
    p = Path(path)
    data = read_toml(p, "marker map")
    return marker_map_from_dict(data, str(p))


def swarm_thesis_marker_map(
    robot_ids: Iterable[int] = (2, 3, 4, 5, 6),
    marker_size_m: float = SWARM_THESIS_MARKER_SIZE_M,
    gap_m: float = SWARM_THESIS_GAP_M,
) -> MarkerMap:
    """The original convention: robot k has markers 2(k-2) (+x) and 2(k-2)+1 (-x); forward = board -y."""
    boards = []
    for k in robot_ids:
        i = int(k) - 2
        if i < 0:
            raise ConfigError(f"the original convention numbers robots from 2, got {k}")
        boards.append(RobotBoard(int(k), _pair_layout([2 * i, 2 * i + 1], marker_size_m, gap_m), -0.5 * math.pi))
    return MarkerMap(tuple(boards), "DICT_6X6_250")


def marker_map_to_toml(mm: MarkerMap) -> str:
    """MAP.toml text for ``mm`` (explicit layouts)."""
    import tomlkit

    doc: dict[str, Any] = {"format": FORMAT, "dictionary": mm.dictionary, "robots": []}
    for b in mm.boards:
        doc["robots"].append(
            {
                "id": b.robot,
                "heading_offset_rad": b.heading_offset_rad,
                "center_offset_m": list(b.center_offset_m),
                "layout": [
                    {"id": m.id, "x_m": m.x_m, "y_m": m.y_m, "size_m": m.size_m, "yaw_rad": m.yaw_rad}
                    for m in b.markers
                ],
            }
        )
    return tomlkit.dumps(doc)
