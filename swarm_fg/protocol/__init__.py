"""protocol layer of swarm_fg."""
