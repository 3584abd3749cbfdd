"""Shared motion and measurement models (numpy only), used by the simulator, graph and UKF."""
