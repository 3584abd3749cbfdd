"""calibration layer of swarm_fg."""
