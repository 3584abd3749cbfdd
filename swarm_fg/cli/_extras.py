"""The optional extras (pyproject.toml's ``[project.optional-dependencies]``) as the CLI sees them.

The core commands never import these modules. A command that does, without them installed, ends
with one line naming the extra to install (:func:`swarm_fg.cli.main.main` turns the
ModuleNotFoundError into it); :func:`require` raises it up front, before any work.
"""

from __future__ import annotations

import importlib

__all__ = ["EXTRAS", "missing_extra", "require"]

#: top-level module -> the extra that installs it
EXTRAS = {
    "cv2": "camera",
    "foxglove": "view",
    "distributed": "sweep",
    "dask": "sweep",
}


def missing_extra(exc: BaseException) -> str | None:
    """The extra whose module ``exc`` (a ModuleNotFoundError) failed to import, or None."""
    if not isinstance(exc, ModuleNotFoundError) or not exc.name:
        return None
    return EXTRAS.get(exc.name.partition(".")[0])


def require(module: str) -> None:
    """Import ``module`` now (ModuleNotFoundError when its extra is not installed)."""
    importlib.import_module(module)
