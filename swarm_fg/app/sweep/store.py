"""The resumable result store of a sweep: one JSON record per finished run, keyed by the run's settings."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .spec import RunSpec

__all__ = ["ResultStore"]

log = logging.getLogger(__name__)


class ResultStore:
    """One JSON record per finished run in ``<out>/runs/<key>.json``, written atomically."""

    def __init__(self, out_dir: str | os.PathLike[str]) -> None:
        self.out_dir = Path(out_dir)
        self.runs_dir = self.out_dir / "runs"

    def path(self, key: str) -> Path:
        """File of the run with ``key``."""
        return self.runs_dir / f"{key}.json"

    def load(self, key: str) -> dict[str, Any] | None:
        """The stored record, or None if absent or unreadable (a half-written file counts as absent)."""
        try:
            rec = json.loads(self.path(key).read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            log.warning("ignoring unreadable run record %s: %s", self.path(key), exc)
            return None
        return rec if isinstance(rec, dict) and rec.get("key") == key else None

    def save(self, record: Mapping[str, Any]) -> Path:
        """Write ``record`` (its ``key`` names the file) atomically (:func:`swarm_fg.core.atomic.write_file`)."""
        from ...core.atomic import write_file

        return write_file(
            self.path(record["key"]),
            json.dumps(record, indent=1, allow_nan=False, default=str),
            "run-json",
            make_parents=True,
        )

    def pending(self, specs: Sequence[RunSpec], retry_failed: bool = True) -> list[RunSpec]:
        """The specs still to run: no record, or (with ``retry_failed``) a failed one."""
        out = []
        for s in specs:
            rec = self.load(s.key)
            if rec is None or (retry_failed and rec.get("status") != "ok"):
                out.append(s)
        return out

    def records(self, specs: Sequence[RunSpec]) -> list[dict[str, Any]]:
        """The stored records of ``specs``, in their order (missing ones left out)."""
        return [r for r in (self.load(s.key) for s in specs) if r is not None]
