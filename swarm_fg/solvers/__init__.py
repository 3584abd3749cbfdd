"""solvers layer of swarm_fg."""
