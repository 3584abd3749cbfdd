"""sim layer of swarm_fg."""
