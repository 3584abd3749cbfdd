"""Decentralized estimation: each robot estimates its neighbourhood from its own odometry and
detections plus messages from robots in radio range.

* :mod:`.factors` — SE(2) factors as (J, r, W) at a linearization point;
* :mod:`.gaussian` — Gaussian messages over one pose;
* :mod:`.gbp` — Gaussian belief propagation on one robot's part of the graph (Robot Web);
* :mod:`.gbp_batch` — its factor messages stacked over many factors and robots;
* :mod:`.partition`, :mod:`.cell`, :mod:`.cell_radio` — a swarm split into spatial partitions
  that advance separately (``swarm_fg.app.decentral_dask`` runs them on Dask).
"""
