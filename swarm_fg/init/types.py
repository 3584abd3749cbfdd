"""Inputs and outputs of direct estimation: relative observations and the solved configuration.

Frames: an observation is measured in the **observer's** body frame (x forward, y left); its
bearing is counter-clockwise from the observer's forward axis, in (-pi, pi]. Poses in a
:class:`DirectResult` are world-frame (x_m, y_m, theta_rad) with the gauge robot at (0, 0, 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import InputError

__all__ = ["RelObservation", "DirectResult", "ObservationArrays", "observation_arrays"]


@dataclass(frozen=True, slots=True)
class RelObservation:
    """Robot ``observer`` sees robot ``target`` at ``range_m`` and ``bearing_rad`` (its own frame)."""

    observer: int  #: observer robot id
    target: int  #: observed robot id
    range_m: float  #: range from observer to target, m (> 0)
    bearing_rad: float  #: bearing of the target from the observer's forward axis, rad, CCW


@dataclass(frozen=True)
class DirectResult:
    """The configuration one round of relative observations determines.

    ``poses`` holds only the robots whose full pose (x, y, theta) the observations pin down
    relative to the gauge robot; everything else is listed in ``unconstrained`` (never a guess).
    """

    status: str  #: "ok" (every robot determined), "under_determined" (see ``unconstrained``) or "failed"
    poses: dict[int, np.ndarray]  #: robot id -> (3,) world pose (x_m, y_m, theta_rad), gauge robot at 0
    unconstrained: tuple[int, ...]  #: robots whose pose is not determined (incl. ``position_only``)
    residual_rms: float  #: RMS of the local-frame displacement residuals ||R(theta_n)^T (p_m - p_n) - d'_nm||, m
    runtime_s: float  #: wall-clock time of the solve, s
    message: str  #: what happened, for a user
    position_only: dict[int, np.ndarray] = field(default_factory=dict)  #: robot id -> (2,) position, m, heading free
    gauge_robot: int | None = None  #: robot placed at (0, 0, 0); the first id unless it is not determined
    method: str = "fg"  #: "fg" (rigidity-checked least squares) or "paper" (SLSQP from zeros)
    n_observations: int = 0  #: observations used (after dropping self-detections and unknown ids)
    n_self_detections: int = 0  #: observations with observer == target, dropped
    ambiguous: bool = False  #: several distinct configurations fit equally well (locally but not globally rigid)


@dataclass(frozen=True)
class ObservationArrays:
    """Observations as index arrays over ``ids`` (internal working form), length M each."""

    ids: tuple[int, ...]  #: robot ids, index i <-> ids[i]
    observer: np.ndarray  #: (M,) int observer index
    target: np.ndarray  #: (M,) int target index
    range_m: np.ndarray  #: (M,) float, m
    bearing_rad: np.ndarray  #: (M,) float, rad
    n_self: int  #: dropped self-detections
    n_unknown: int  #: dropped observations involving ids not in ``ids``
    n_invalid: int  #: dropped observations with a non-finite or non-positive range / non-finite bearing

    @property
    def local_xy(self) -> np.ndarray:
        """(M, 2) target position in the observer's frame, m: range * (cos, sin)(bearing)."""
        return np.column_stack((self.range_m * np.cos(self.bearing_rad), self.range_m * np.sin(self.bearing_rad)))

    def __len__(self) -> int:
        return int(self.observer.shape[0])


def observation_arrays(robot_ids: Sequence[int], observations: Sequence[RelObservation]) -> ObservationArrays:
    """Validate ids and turn observations into index arrays, dropping self/unknown/invalid ones.

    Raises InputError for an empty or duplicated ``robot_ids``.
    """
    ids = tuple(int(r) for r in robot_ids)
    if not ids:
        raise InputError("direct estimation needs at least one robot id")
    if len(set(ids)) != len(ids):
        raise InputError(f"robot ids must be unique, got {list(ids)}")
    m = len(observations)
    observer_id = np.fromiter((ob.observer for ob in observations), np.int64, m)
    target_id = np.fromiter((ob.target for ob in observations), np.int64, m)
    r = np.fromiter((ob.range_m for ob in observations), float, m)
    b = np.fromiter((ob.bearing_rad for ob in observations), float, m)
    self_mask = observer_id == target_id
    order = np.argsort(np.asarray(ids, dtype=np.int64))
    sorted_ids = np.asarray(ids, dtype=np.int64)[order]

    def lookup(values: np.ndarray) -> np.ndarray:
        pos = np.minimum(np.searchsorted(sorted_ids, values), len(ids) - 1)
        return np.where(sorted_ids[pos] == values, order[pos], -1)

    oi, oj = lookup(observer_id), lookup(target_id)
    known = (oi >= 0) & (oj >= 0)
    valid = np.isfinite(r) & np.isfinite(b) & (r > 0)
    keep = ~self_mask & known & valid
    n_self = int(self_mask.sum())
    n_unknown = int((~self_mask & ~known).sum())
    n_invalid = int((~self_mask & known & ~valid).sum())
    obs_i, obs_j, rng, brg = oi[keep], oj[keep], r[keep], b[keep]
    return ObservationArrays(
        ids=ids,
        observer=np.asarray(obs_i, dtype=np.int64),
        target=np.asarray(obs_j, dtype=np.int64),
        range_m=np.asarray(rng, dtype=float),
        bearing_rad=np.asarray(brg, dtype=float),
        n_self=n_self,
        n_unknown=n_unknown,
        n_invalid=n_invalid,
    )
