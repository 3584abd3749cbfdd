"""Factor-graph solvers: batch Levenberg-Marquardt and live iSAM2 over the same factors.

``estimate_batch(run, settings)`` -> SwarmEstimate "batch" (keyframes, marginal covariances);
``estimate_live(run, settings, sinks)`` -> SwarmEstimate "isam2" (the causal estimate).
"""

from __future__ import annotations

from typing import Any, Sequence

from ..core.estimate import SwarmEstimate
from ..core.live_update import LiveSink
from ..core.run import RunLog
from .settings import EstimatorSettings

__all__ = ["EstimatorSettings", "estimate_batch", "estimate_live"]

# The two entry points import their modules when called, for one known cycle only: graph.builder
# imports solvers.settings (which runs this __init__) and solvers.batch/tracker import
# graph.builder. Removed when settings move to graph/settings.py: then import them here.


def estimate_batch(run: RunLog, settings: EstimatorSettings | None = None, **kwargs: Any) -> SwarmEstimate:
    """Batch LM estimate of a whole run; see :func:`swarm_fg.solvers.batch.estimate_batch`."""
    from .batch import estimate_batch as _batch

    return _batch(run, settings, **kwargs)


def estimate_live(run: RunLog, settings: EstimatorSettings | None = None, sinks: Sequence[LiveSink] = ()) -> SwarmEstimate:
    """Replay a run through the live tracker; see :func:`swarm_fg.solvers.tracker.estimate_live`."""
    from .tracker import estimate_live as _live

    return _live(run, settings, sinks)
