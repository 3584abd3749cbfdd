"""The application layer: jobs that combine estimators and edges (the live pipeline, compare, sweeps).

The CLI calls these; they call the estimation layers and the edges (I/O, views) below them.
"""
