"""swarm_fg: relative localization of a low-cost robot swarm with a factor graph.

The core (events, models, estimators) never imports matplotlib, cv2 or serial; those are
loaded lazily by the edges (``io``, ``viz``, ``groundtruth``) and the CLI.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
