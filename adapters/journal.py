"""``FileWriteJournal``: the WriteJournal port as one small JSON file (a write-ahead note).

Touches one file (e.g. ``/var/lib/prosumer-daemon/write-journal.json``, on persistent storage:
``/run`` is emptied when the service stops). Every update replaces the file atomically
(``adapters.atomic``), so a process killed at any instant leaves either the previous note or the
new one, never a torn one. ``end`` removes the file.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

from adapters.atomic import atomic_write
from prosumer_daemon.errors import StorageError


class FileWriteJournal:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._note: dict | None = None

    def __repr__(self) -> str:
        return f"FileWriteJournal({self.path})"

    def begin(self, cycle_id: str, t0_utc: datetime, devices: Sequence[str],
              values: Mapping[str, float | bool | int]) -> None:
        self._note = {"cycle_id": cycle_id,
                      "t0_utc": t0_utc.astimezone(UTC).isoformat().replace("+00:00", "Z"),
                      "devices": list(devices), "written": [],
                      "values": {k: (v if isinstance(v, bool | int | float) else str(v))
                                 for k, v in values.items()}}
        self._save()

    def written(self, device: str) -> None:
        if self._note is None:
            raise StorageError(f"{self.path}: written({device!r}) before begin")
        self._note["written"].append(device)
        self._save()

    def end(self) -> None:
        self._note = None
        try:
            self.path.unlink(missing_ok=True)
        except OSError as err:
            raise StorageError(f"{self.path}: cannot remove the write journal: {err}") from err

    def interrupted(self) -> dict | None:
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None
        except OSError as err:
            return {"error": f"{self.path}: unreadable: {err}"}
        try:
            note = json.loads(text)
        except ValueError as err:
            return {"error": f"{self.path}: not JSON: {err}"}
        if not isinstance(note, dict) or not isinstance(note.get("cycle_id"), str):
            return {"error": f"{self.path}: no cycle_id in the write journal"}
        return note

    def _save(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(self.path, json.dumps(self._note, separators=(",", ":")).encode())
        except OSError as err:
            raise StorageError(f"{self.path}: cannot write the write journal: {err}") from err
