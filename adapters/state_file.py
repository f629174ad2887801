"""A JSON document kept across restarts in one file (the ``StateStore`` port).

``save`` replaces the file atomically (``atomic.atomic_write``); ``load`` returns None when there
is no file and, when the file cannot be read or parsed, moves it aside as
``<name>.bad-<UTC>`` and raises ``StateUnreadable`` naming where it went. Touches only ``path``
and its folder.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

from adapters.atomic import atomic_write
from prosumer_daemon.errors import StateUnreadable


class JsonStateFile:
    def __init__(self, path: str | Path, indent: int | None = None):
        self.path = Path(path)
        self.indent = indent

    def load(self) -> dict | None:
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
            if not isinstance(doc, dict):
                raise ValueError(f"expected a JSON object, got {type(doc).__name__}")
            return doc
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as err:
            raise StateUnreadable(f"{self.path}: {err}"[:500], self.set_aside()) from err

    def set_aside(self) -> str | None:
        """Move the file to ``<name>.bad-<UTC>``; where it went (None: it could not be moved)."""
        bad = self.path.with_name(f"{self.path.name}.bad-{datetime.now(UTC):%Y%m%dT%H%M%SZ}")
        try:
            self.path.replace(bad)
        except OSError:
            return None
        return str(bad)

    def save(self, doc: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(doc, indent=self.indent) + ("\n" if self.indent else "")
        atomic_write(self.path, text.encode())
