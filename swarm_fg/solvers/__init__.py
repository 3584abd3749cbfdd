"""Factor-graph solvers: batch Levenberg-Marquardt and live iSAM2 over the same factors.

``estimate_batch(run, settings)`` -> SwarmEstimate "batch" (keyframes, marginal covariances);
``estimate_live(run, settings, sinks)`` -> SwarmEstimate "isam2" (the causal estimate).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

from ..graph.settings import EstimatorSettings

if TYPE_CHECKING:  # pragma: no cover
    from ..core.estimate import SwarmEstimate
    from ..io.log import RunLog
    from ..core.live_update import LiveSink

__all__ = ["EstimatorSettings", "estimate_batch", "estimate_live"]


def estimate_batch(run: "RunLog", settings: EstimatorSettings | None = None, **kwargs) -> "SwarmEstimate":
    """Batch LM estimate of a whole run; see :func:`swarm_fg.solvers.batch.estimate_batch`."""
    from .batch import estimate_batch as _batch

    return _batch(run, settings, **kwargs)


def estimate_live(run: "RunLog", settings: EstimatorSettings | None = None, sinks: Sequence["LiveSink"] = ()) -> "SwarmEstimate":
    """Replay a run through the live tracker (iSAM2, causal); returns each robot's live pose as
    known at each update time (method "isam2"); ``info["latency_s"]`` per update."""
    from ..app.pipeline import LiveTracker

    from ..core.events import merge_events

    tracker = LiveTracker(run.config, settings, sinks)
    if not sinks:  # nothing to show between updates: the whole log at once (same updates, numpy odometry)
        tracker.smoother.feed_log(run.odometry_by_robot(), run.scans)
        return tracker.finish()
    # ground truth goes to the sinks for display only (the tracker never estimates with it)
    for e in merge_events(run.odometry, run.scans, run.ground_truth):
        tracker.feed(e)
    return tracker.finish()
