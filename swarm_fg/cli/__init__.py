"""Entry points: one module per ``swarm-fg`` subcommand, each with ``register(subparsers)``."""
