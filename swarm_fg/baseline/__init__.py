"""baseline layer of swarm_fg."""
