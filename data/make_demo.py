"""Regenerate the small demo logs in this folder with the simulator (deterministic).

    python data/make_demo.py

``demo_flock.mcap``: 5 robots, flock scenario (firmware attraction/repulsion, one leader),
30 s, seed 1, the paper's noise — a quick fixture for CLI smoke tests and examples (~0.4 MB).
The same run with exact measurements is ``SimSettings(..., noise=False)``; simulate it on the fly.
"""

from __future__ import annotations

from pathlib import Path

from swarm_fg.io.log import write_log
from swarm_fg.sim import SimSettings, simulate

HERE = Path(__file__).resolve().parent

DEMOS = {
    "demo_flock.mcap": SimSettings("flock", robots=5, duration_s=30.0, seed=1),
}


def main() -> None:
    for name, settings in DEMOS.items():
        result = simulate(settings)
        n = write_log(HERE / name, result.config, result.events)
        s = result.stats
        print(f"{name}: {n} messages, {s['scans']} scans, {s['detections']} detections, "
              f"outlier share {100 * s['outlier_share']:.1f} %")


if __name__ == "__main__":
    main()
