"""The core layer: what every other layer shares, with no dependency but the standard library and numpy.

- ``events``: the event dataclasses (odometry, scans, truth, commands, estimates) in SI units;
- ``convert``: the one place firmware units become SI, and the one angle wrap;
- ``errors``: the ``SwarmFGError`` family the CLI turns into one-line messages;
- ``estimate``: ``SwarmEstimate``, what every estimator returns;
- ``run``: ``RunLog``, one run's events in memory, however they were read or made;
- ``live_update``: what the live tracker hands its sinks after each update, and the sink protocol;
- ``validate``: checks of numeric inputs and bounded work, shared by flags, TOML files and settings;
- ``atomic``: files written whole or not at all; ``tomlfile``, ``progress``, ``blas``: small helpers.
"""
