"""Gaussian messages over one pose (x_m, y_m, theta_rad) in moment-point form.

A message is ``exp(-1/2 (x - mean)^T lam (x - mean))`` with ``lam`` (3, 3) positive
semi-definite, possibly singular (``mean`` is then any minimiser). Keeping a point instead of an
information vector lets headings be unwrapped next to the variable's current estimate before
messages are added, so a belief near +-pi is not torn apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Gaussian", "combine", "subtract", "from_information", "heading_offset"]

_RIDGE = 1e-9  # relative eigenvalue below which an information axis counts as empty


def heading_offset(mean_th: Any, at_th: Any, ref_th: Any) -> Any:
    """``mean_th - ref_th`` (rad) for a mean heading unwrapped next to ``at_th``: the offset
    from ``at_th`` as it is, plus ``at_th - ref_th`` wrapped to [-pi, pi) (arrays alike)."""
    return (mean_th - at_th) + ((at_th - ref_th + math.pi) % (2.0 * math.pi) - math.pi)


@dataclass(frozen=True)
class Gaussian:
    """A Gaussian message over one pose: ``mean`` (3,), information ``lam`` (3, 3); ``at``
    (rad): the heading the mean's heading is unwrapped next to (the point a message was computed
    at; None: the mean's own heading, i.e. the mean is taken as wrapped)."""

    mean: np.ndarray
    lam: np.ndarray
    at: float | None = None

    @property
    def at_heading(self) -> float:
        """``at``, or the mean's heading when there is none."""
        return float(self.mean[2]) if self.at is None else self.at

    def eta_about(self, ref: np.ndarray) -> np.ndarray:
        """Information vector in coordinates ``x - ref`` (3,): the heading's offset unwrapped
        near ``at`` (a barely determined message's mean can lie many turns away; only the
        points' difference is wrapped)."""
        dx = self.mean - ref
        dx[2] = heading_offset(self.mean[2], self.at_heading, ref[2])
        return self.lam @ dx


def from_information(ref: np.ndarray, eta: np.ndarray, lam: np.ndarray) -> Gaussian:
    """The message with information ``lam`` and vector ``eta`` in coordinates ``x - ref``."""
    lam = 0.5 * (lam + lam.T)
    w, v = np.linalg.eigh(lam)
    if w.min() < 0:  # rounding in Schur complements: never let a message carry negative information
        lam = (v * np.clip(w, 0.0, None)) @ v.T
    # pseudo-inverse: along axes the message says nothing about, the point stays at ref
    dx = np.linalg.pinv(lam, rcond=_RIDGE, hermitian=True) @ eta
    return Gaussian(ref + dx, lam, float(ref[2]))


def combine(ref: np.ndarray, messages: list[Gaussian]) -> tuple[np.ndarray, np.ndarray]:
    """Sum of ``messages`` as ``(eta, lam)`` in coordinates ``x - ref``."""
    eta = np.zeros(3)
    lam = np.zeros((3, 3))
    for m in messages:
        eta += m.eta_about(ref)
        lam += m.lam
    return eta, lam


def subtract(belief: Gaussian, message: Gaussian | None) -> Gaussian:
    """``belief / message`` (a belief without one incoming message), information clipped to
    positive semi-definite (a message the belief has not yet absorbed cannot make it negative)."""
    if message is None:
        return belief
    ref = belief.mean
    lam = belief.lam - message.lam
    eta = -message.eta_about(ref)
    w, v = np.linalg.eigh(0.5 * (lam + lam.T))
    if w.min() < 0:
        lam = (v * np.clip(w, 0.0, None)) @ v.T
    return from_information(ref, eta, lam)
