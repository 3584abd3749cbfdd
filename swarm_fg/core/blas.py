"""Run small dense linear algebra (the initializer's, the live covariances') on one BLAS thread.

The matrices here are small (at most a few hundred columns). Multi-threaded OpenBLAS gains
nothing on them and, on a loaded 2-core machine, was measured 15-35x *slower* (a 600 x 150
SVD: 1.4 s threaded vs 0.04 s on one thread). ``threadpoolctl`` limits the BLAS pool for the
duration of a call; without it this is a no-op.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

__all__ = ["single_thread_blas"]

_controller: Any = None


@contextlib.contextmanager
def single_thread_blas() -> Iterator[None]:
    """Context manager: BLAS limited to one thread inside (if threadpoolctl is installed)."""
    global _controller
    try:
        if _controller is None:
            from threadpoolctl import ThreadpoolController

            _controller = ThreadpoolController()
        limiter = _controller.limit(limits=1, user_api="blas")
    except ImportError:
        limiter = contextlib.nullcontext()
    with limiter:
        yield
