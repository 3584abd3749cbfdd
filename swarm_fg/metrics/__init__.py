"""metrics layer of swarm_fg."""
