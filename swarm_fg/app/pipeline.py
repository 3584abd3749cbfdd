"""Orchestration: event source -> live tracker (iSAM2) -> sinks (views, streams, log files).

:class:`LiveTracker` is the one live pipeline used by ``swarm-fg track`` for a replayed log and
for a serial port alike: events go in in time order with :meth:`LiveTracker.feed`, each keyframe
tick runs one iSAM2 update, and every sink receives a :class:`swarm_fg.core.live_update.LiveUpdate`.
Ground truth, when the source has it, is passed to sinks for display only; the estimator never
sees it. No gtsam here (it lives in :mod:`swarm_fg.solvers`).
"""

from __future__ import annotations

import logging
from typing import Callable, Iterable, Sequence

import numpy as np

from ..core.estimate import SwarmEstimate
from ..core.events import Event, GroundTruth, Odometry, PoseEstimate, RawSerial, RunConfig, Scan
from ..core.live_update import LiveSink, LiveUpdate
from ..graph.settings import EstimatorSettings

__all__ = ["LiveTracker", "EstimateLogSink", "run_source"]

log = logging.getLogger(__name__)


class EstimateLogSink:
    """A sink that writes each live pose as a PoseEstimate (method of the update) to a LogWriter."""

    def __init__(self, writer) -> None:
        self.writer = writer
        self.written = 0

    def on_update(self, update: LiveUpdate) -> None:
        """Write one PoseEstimate per robot in ``update``."""
        for rid in sorted(update.poses):
            p = update.poses[rid]
            c = update.covs.get(rid)
            cov = tuple(float(x) for x in np.asarray(c).ravel()) if c is not None else ()
            self.writer.write(PoseEstimate(update.t, rid, float(p[0]), float(p[1]), float(p[2]), update.method, cov))
            self.written += 1

    def close(self) -> None:
        """Nothing to release (the writer belongs to the caller)."""


class LiveTracker:
    """The live estimation pipeline: feed events, get causal estimates, notify sinks.

    ``config``: the run's robots and anchors; ``settings``: estimator settings (defaults from the
    paper); ``sinks``: :class:`swarm_fg.core.live_update.LiveSink` objects called after every update.
    """

    def __init__(self, config: RunConfig, settings: EstimatorSettings | None = None, sinks: Sequence[LiveSink] = ()) -> None:
        from ..solvers.live import IncrementalSmoother

        self.config = config
        self.settings = settings or EstimatorSettings()
        self.sinks = list(sinks)
        self.smoother = IncrementalSmoother(config, self.settings)
        self._truth: dict[int, GroundTruth] = {}
        self._failed_sinks: set[int] = set()
        self.updates_sent = 0

    def feed(self, event: Event) -> None:
        """Take one event (time-ordered). Odometry and scans drive the estimate; ground truth is
        kept for the sinks' display only; anything else is ignored."""
        if isinstance(event, GroundTruth):
            self._truth[event.robot] = event
            return
        if not isinstance(event, (Odometry, Scan)):
            return
        self.smoother.flag_outliers = bool(self.sinks)  # only views show them
        for res in self.smoother.feed(event):
            self._publish(res)

    def feed_all(self, events: Iterable[Event]) -> None:
        """Feed many events."""
        for e in events:
            self.feed(e)

    def finish(self) -> SwarmEstimate:
        """End of the stream: last update, then the causal estimate (method "isam2")."""
        res = self.smoother.finish()
        if res is not None:
            self._publish(res)
        return self.smoother.causal_estimate("isam2")

    def smoothed_estimate(self, covariance: bool = False) -> SwarmEstimate:
        """The smoother's current keyframe trajectories (full mode: equals the batch solution)."""
        return self.smoother.smoothed_estimate(covariance=covariance)

    @property
    def factor_count(self) -> int:
        """Factors held by iSAM2 (equals :attr:`factors_added` in full-smoother mode)."""
        return self.smoother.factor_count

    @property
    def factors_added(self) -> int:
        """Factors handed to iSAM2 so far."""
        return self.smoother.factors_added

    def _publish(self, res) -> None:
        update = LiveUpdate(
            t=res.t, poses=res.poses, covs=res.covs, detections=res.detections, outliers=res.outliers,
            truth=dict(self._truth), method="isam2", status=dict(res.status))
        self.updates_sent += 1
        for i, sink in enumerate(self.sinks):
            if i in self._failed_sinks:
                continue
            try:
                sink.on_update(update)
            except Exception as exc:  # a broken view must not stop the estimator
                log.warning("sink %s failed and is disabled: %s", type(sink).__name__, exc)
                self._failed_sinks.add(i)

    def close(self) -> None:
        """Close every sink."""
        for sink in self.sinks:
            try:
                sink.close()
            except Exception as exc:
                log.warning("closing sink %s: %s", type(sink).__name__, exc)


def run_source(source: Iterable[tuple[RawSerial, list[Event]]], tracker: LiveTracker, writer=None,
               should_stop: Callable[[], bool] | None = None) -> int:
    """Drive ``tracker`` from a byte source yielding ``(RawSerial, events)``; the raw bytes are
    written to ``writer`` (a LogWriter, optional) before the decoded events. Returns events fed.

    ``should_stop()`` is asked after each chunk: a stop (Ctrl-C) then ends the session between
    chunks, with every chunk's bytes, events and updates complete (re-decoding the recording
    gives the recorded events)."""
    n = 0
    for raw, events in source:
        if writer is not None:
            writer.write(raw)
        for e in events:
            if writer is not None:
                writer.write(e)
            tracker.feed(e)
            n += 1
        if should_stop is not None and should_stop():
            break
    return n
