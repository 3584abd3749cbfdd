"""Run small dense linear algebra (the initializer's, the live covariances') on one BLAS thread.

The matrices here are small (at most a few hundred columns): multi-threaded OpenBLAS gains
nothing on them and, on a loaded machine, costs far more CPU than one thread (measurements:
``docs/design-notes.md``, "Implementation cost choices"). ``threadpoolctl`` limits the BLAS pool
for the duration of a call; without it this is a no-op.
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
