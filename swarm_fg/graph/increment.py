"""What one keyframe tick hands a solver: :class:`GraphIncrement` (new factors and variables
only, never a factor twice), and :class:`KeyframeRef`, one keyframe of one robot."""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam

from ..core.events import Detection

__all__ = ["GraphIncrement", "KeyframeRef", "TIME_TOLERANCE_S"]

#: times within this of each other (s) are the same instant (ticks, keyframes, detections)
TIME_TOLERANCE_S = 1e-9


@dataclass(frozen=True)
class KeyframeRef:
    """One keyframe: robot id, index, time (s) and gtsam key."""

    robot: int
    index: int
    t: float
    key: int


@dataclass
class GraphIncrement:
    """What one tick adds: factors and variables never handed out before.

    ``key_times``: keyframe time (s) of every variable in ``values`` and of landmarks refreshed
    (fixed-lag timestamps); ``keyframes``: the keyframes created at this tick for robots in the
    graph (their latest pose at ``t``); ``detections``: (observer, Detection) turned into factors,
    with the index of each in ``factors``.
    """

    t: float
    factors: gtsam.NonlinearFactorGraph = field(default_factory=gtsam.NonlinearFactorGraph)
    values: gtsam.Values = field(default_factory=gtsam.Values)
    key_times: dict[int, float] = field(default_factory=dict)
    keyframes: list[KeyframeRef] = field(default_factory=list)
    detections: list[tuple[int, Detection]] = field(default_factory=list)
    detection_factor_index: list[int] = field(default_factory=list)
    joined: list[int] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        """True when nothing was added."""
        return self.factors.size() == 0 and self.values.size() == 0

    def absorb(self, later: GraphIncrement) -> GraphIncrement:
        """Append the next tick's increment (disjoint new values) to this one; returns self."""
        offset = self.factors.size()
        self.factors.push_back(later.factors)
        self.values.insert(later.values)
        self.key_times.update(later.key_times)
        self.keyframes.extend(later.keyframes)
        self.detections.extend(later.detections)
        self.detection_factor_index.extend(i + offset for i in later.detection_factor_index)
        self.joined.extend(later.joined)
        self.t = later.t
        return self

    def add_detection_factor(self, observer: int, det: Detection, factor: gtsam.NonlinearFactor) -> None:
        """Append the factor of ``observer``'s detection ``det``, recording its index."""
        self.detection_factor_index.append(self.factors.size())
        self.factors.push_back(factor)
        self.detections.append((observer, det))
