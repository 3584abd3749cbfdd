"""init layer of swarm_fg."""
