"""viz layer of swarm_fg."""
