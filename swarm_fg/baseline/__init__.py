"""Baselines to beat: the paper's per-robot UKF (:mod:`swarm_fg.baseline.ukf`).

``estimate_ukf(run, settings)`` -> SwarmEstimate "ukf" (causal); ``UKFSettings`` holds the
paper's numbers. Import from the submodule (filterpy is loaded only there).
"""

__all__: list[str] = []
