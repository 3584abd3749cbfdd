"""groundtruth layer of swarm_fg."""
