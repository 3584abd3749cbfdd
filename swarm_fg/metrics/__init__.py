"""metrics layer of swarm_fg: alignment (alignment.py) and scoring against truth (scoring.py)."""

from .alignment import align_se2, aligned_position_errors, apply_se2
from .scoring import ErrorStats, MethodMetrics, evaluate, interpolate_trajectory, truth_arrays

__all__ = [
    "align_se2",
    "apply_se2",
    "aligned_position_errors",
    "ErrorStats",
    "MethodMetrics",
    "evaluate",
    "interpolate_trajectory",
    "truth_arrays",
]
