"""graph layer of swarm_fg."""
