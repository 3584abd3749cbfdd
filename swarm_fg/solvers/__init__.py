"""Factor-graph solvers: batch Levenberg-Marquardt and live iSAM2 over the same factors.

``estimate_batch(run, settings)`` -> SwarmEstimate "batch" (keyframes, marginal covariances);
``estimate_live(run, settings, sinks)`` -> SwarmEstimate "isam2" (the causal estimate).
"""

from __future__ import annotations

from ..graph.settings import EstimatorSettings
from .batch import estimate_batch
from .tracker import estimate_live

__all__ = ["EstimatorSettings", "estimate_batch", "estimate_live"]
