"""The shared machine's speed at the moment of a measurement.

This 2-core machine is shared, and its speed drifts by up to 2x within an hour (a fixed
pure-Python loop takes 0.14-0.28 s). Benchmarks record :func:`reference_loop_s` beside their
timings, so that figures taken at different moments can be read against the machine's state
(compare ratios measured in the same run, and absolute figures by this loop, not by the clock).
"""

from __future__ import annotations

import time

__all__ = ["reference_loop_s"]


def reference_loop_s() -> float:
    """CPU seconds of a fixed pure-Python loop (3 million float additions)."""
    c0 = time.process_time()
    acc = 0.0
    for i in range(3_000_000):
        acc += i * 0.5
    return time.process_time() - c0
