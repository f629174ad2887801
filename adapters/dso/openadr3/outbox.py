"""The VEN's outbox: reports waiting for the VTN, in order, kept on disk across restarts.

One JSON file per entry under ``folder`` (``<sequence>.json``, written with
:func:`adapters.atomic.atomic_write`), sent oldest first and deleted once the VTN took it.
An entry the VTN refuses for good is moved to ``folder/failed/`` with ``<name>.reason.txt``
beside it. A file that cannot be read at start-up goes there too. At most ``max_entries``
wait: beyond, the oldest envelope reports (superseded by every newer one) are dropped first,
then the oldest entries of any kind, each drop logged. Touches only ``folder``.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path

from adapters.atomic import atomic_write, fsync_dir

log = logging.getLogger(__name__)


class Outbox:
    """Thread-safe; ``entries()`` is a snapshot in sending order."""

    def __init__(self, folder: Path | str, max_entries: int = 5000):
        self.folder = Path(folder)
        self.failed = self.folder / "failed"
        self.failed.mkdir(parents=True, exist_ok=True)
        self.max_entries = max_entries
        self._lock = threading.Lock()
        self._entries: dict[int, dict] = {}
        for p in sorted(self.folder.glob("*.json")):
            try:
                seq = int(p.stem)
                self._entries[seq] = json.loads(p.read_text(encoding="utf-8"))
            except (ValueError, OSError) as err:
                self._set_aside(p, f"unreadable outbox entry: {err}")
        self._next = max(self._entries, default=0) + 1
        self.dropped = 0

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)

    def _path(self, seq: int) -> Path:
        return self.folder / f"{seq:012d}.json"

    def append(self, entry: dict) -> int:
        """Keep ``entry`` (JSON data) on disk; returns its sequence number."""
        data = _encode(entry)
        with self._lock:
            seq = self._next
            self._next += 1
            atomic_write(self._path(seq), data)
            self._entries[seq] = entry
            self._trim()
        return seq

    def _trim(self) -> None:
        while len(self._entries) > self.max_entries:
            envelopes = [s for s, e in self._entries.items() if e.get("kind") == "envelope"]
            seq = min(envelopes) if envelopes else min(self._entries)
            entry = self._entries.pop(seq)
            self._path(seq).unlink(missing_ok=True)
            self.dropped += 1
            log.warning("openadr3 outbox full (%d entries): dropped %s %s", self.max_entries,
                        entry.get("kind"), entry.get("name"))

    def entries(self) -> list[tuple[int, dict]]:
        with self._lock:
            return sorted(self._entries.items())

    def update(self, seq: int, entry: dict) -> None:
        with self._lock:
            if seq in self._entries:
                atomic_write(self._path(seq), _encode(entry))
                self._entries[seq] = entry

    def done(self, seq: int) -> None:
        with self._lock:
            if self._entries.pop(seq, None) is not None:
                self._path(seq).unlink(missing_ok=True)
                fsync_dir(self.folder)

    def fail(self, seq: int, reason: str) -> None:
        """The VTN will never take this entry: file it in ``failed/`` with the reason."""
        with self._lock:
            if self._entries.pop(seq, None) is not None:
                self._set_aside(self._path(seq), reason)

    def _set_aside(self, path: Path, reason: str) -> None:
        dest = self.failed / path.name
        try:
            os.replace(path, dest)
            atomic_write(dest.with_name(dest.name + ".reason.txt"), (reason + "\n").encode())
        except OSError as err:
            log.warning("openadr3 outbox: cannot set %s aside: %s", path.name, err)


def _encode(entry: dict) -> bytes:
    return json.dumps(entry, allow_nan=False, separators=(",", ":")).encode()
