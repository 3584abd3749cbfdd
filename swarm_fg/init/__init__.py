"""Direct estimation: robot poses from one round of relative observations, with a rigidity check.

Public interface (see ``docs/architecture.md``): :class:`RelObservation`, :func:`direct_estimate`
(method "fg": closed form + rigidity check + least squares; method "paper": the paper's SLSQP
from zeros), :class:`DirectResult`, :func:`initialize_from_scans`. Named test cases, including
the paper's Fig. 6/7 ones, live in :mod:`swarm_fg.init.cases`.
"""

from .direct import direct_estimate
from .scans import initialize_from_scans, observations_from_scans
from .types import DirectResult, RelObservation

__all__ = ["RelObservation", "DirectResult", "direct_estimate", "initialize_from_scans", "observations_from_scans"]
