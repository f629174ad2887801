"""FlexChannel over a folder of JSON files: the DSO emulator's (and the paper's) exchange.

Layout under ``root`` (created if missing)::

    inbox/      the DSO drops one message per ``*.json`` file
    outbox/     what the building publishes:
                  envelope-latest.json, envelope-<sequence>.json           (FlexEnvelope)
                  <type>-<request_id>-r<revision>-<n>.json                 (responses, statuses,
                                                                            delivery reports)
    archive/    every inbox file once read, as ``<received UTC>-<name>``
    rejected/   unusable files (moved from archive/ or inbox/) with ``<name>.reason.txt``

Rules for the writer of ``inbox/`` (the DSO): write to a dotfile or ``*.tmp`` in ``inbox/`` and
rename it to ``*.json`` when complete (atomic on one file system). Names are matched without
case (``.json``, ``.JSON``); a UTF-8 byte-order mark is accepted. Dotfiles and ``*.tmp`` are the
writer's and never touched. Anything else in ``inbox/`` (a directory, a FIFO or socket, another
suffix) is moved to ``rejected/`` with a reason, or, if it cannot be moved, logged once. As a
guard for writers that cannot rename, a file modified less than ``settle_s`` (0.2 s) ago is left
for the next ``receive()``. Files above ``max_bytes`` (1 MB) are moved to ``rejected/`` unread.

Rules for the reader of ``outbox/``: every file appears complete — each write is a temp dotfile in
the same folder, fsync'd, then ``os.replace``'d (and the folder fsync'd); ignore dotfiles.
Outbox files are never deleted by this module (housekeeping is the operator's).

Delivery is at-most-once per file: ``receive()`` moves a file to ``archive/`` before its owner
handles it, so a crash in between leaves it archived but unanswered; the DSO re-sends, and the
(request_id, revision) idempotency makes that safe. Nothing is ever deleted: a file ends in
``archive/`` or ``rejected/``.
"""

from __future__ import annotations

import json
import logging
import os
import re
import stat
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

from adapters.atomic import atomic_write, fsync_dir
from prosumer_daemon.ports import Incoming

log = logging.getLogger(__name__)
MAX_BYTES = 1_000_000
SETTLE_S = 0.2
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def _safe(text: object) -> str:
    return _SAFE.sub("_", str(text))[:128] or "x"


class FileChannel:
    """The folder exchange; thread-safe (one lock around every folder operation)."""

    def __init__(self, root: Path | str, *, max_bytes: int = MAX_BYTES,
                 settle_s: float = SETTLE_S,
                 clock: Callable[[], datetime] = lambda: datetime.now(UTC)):
        self.root = Path(root)
        self.inbox, self.outbox = self.root / "inbox", self.root / "outbox"
        self.archive, self.rejected = self.root / "archive", self.root / "rejected"
        for d in (self.inbox, self.outbox, self.archive, self.rejected):
            d.mkdir(parents=True, exist_ok=True)
        self.max_bytes, self.settle_s, self.clock = max_bytes, settle_s, clock
        self._lock = threading.Lock()
        self._stuck: set[str] = set()  # inbox entries that could not be set aside (logged once)

    # --- in --------------------------------------------------------------------------------------
    def _ready(self) -> list[Path]:
        """Complete candidate files in the inbox, oldest first; anything else that is not the
        writer's (dotfiles, ``*.tmp``) is filed in ``rejected/`` (see the module docstring)."""
        now = time.time()
        out = []
        for p in self.inbox.iterdir():
            if p.name.startswith(".") or p.suffix.lower() == ".tmp":
                continue
            try:
                st = p.lstat()
            except FileNotFoundError:  # raced with the writer's rename
                continue
            if not stat.S_ISREG(st.st_mode) or p.suffix.lower() != ".json":
                what = ("a directory" if stat.S_ISDIR(st.st_mode) else
                        "not a regular file (FIFO, socket, link or device)"
                        if not stat.S_ISREG(st.st_mode) else f"suffix {p.suffix or '(none)'!r}")
                self._set_aside(p, f"{p.name}: {what}; the inbox takes *.json files only")
                continue
            if now - st.st_mtime < self.settle_s:
                continue
            out.append((st.st_mtime, p.name, p))
        return [p for _, _, p in sorted(out)]

    def _set_aside(self, path: Path, reason: str) -> None:
        dest = self._unique(self.rejected, f"{self.clock():%Y%m%dT%H%M%S%fZ}-{path.name}")
        try:
            os.replace(path, dest)  # a rename: works for directories and FIFOs alike
            self._reason(dest, reason)
        except OSError as err:
            if path.name not in self._stuck:
                self._stuck.add(path.name)
                log.warning("dso inbox: cannot move %s to rejected/: %s (%s)", path.name, err,
                            reason)

    def receive(self) -> list[Incoming]:
        """Read every complete inbox file, move it to ``archive/`` and return it."""
        items = []
        with self._lock:
            for path in self._ready():
                now = self.clock()
                target = self._unique(self.archive, f"{now:%Y%m%dT%H%M%S%fZ}-{path.name}")
                try:
                    size = path.stat().st_size
                    if size > self.max_bytes:
                        dest = self._unique(self.rejected, target.name)
                        os.replace(path, dest)
                        self._reason(dest, f"file of {size} bytes exceeds the limit of "
                                           f"{self.max_bytes} bytes; not read")
                        continue
                    raw = path.read_bytes()
                    os.replace(path, target)
                except FileNotFoundError:
                    continue
                fsync_dir(self.archive)
                items.append(Incoming(
                    source=f"file:inbox/{path.name}", raw=raw, received_utc=now,
                    meta={"name": path.name, "archived": str(target), "size": len(raw)}))
        return items

    def reject(self, incoming: Incoming, reason: str) -> Path:
        """Move a received file from ``archive/`` to ``rejected/`` and write why beside it."""
        with self._lock:
            src = Path(incoming.meta.get("archived", ""))
            dest = self._unique(self.rejected, src.name or _safe(incoming.source))
            if src.is_file():
                os.replace(src, dest)
            else:  # the archived copy is gone: keep the bytes we have
                atomic_write(dest, incoming.raw)
            self._reason(dest, reason)
            return dest

    def _reason(self, dest: Path, reason: str) -> None:
        text = f"{self.clock().isoformat()} {reason}\n"
        atomic_write(dest.with_name(dest.name + ".reason.txt"), text.encode("utf-8"))

    @staticmethod
    def _unique(folder: Path, name: str) -> Path:
        path, k = folder / name, 1
        while path.exists() or path.with_name(path.name + ".reason.txt").exists():
            path, k = folder / f"{name}.{k}", k + 1
        return path

    # --- out -------------------------------------------------------------------------------------
    def publish(self, message: dict) -> list[Path]:
        """Write one message to ``outbox/`` (an envelope also as ``envelope-latest.json``)."""
        data = json.dumps(message, ensure_ascii=False, indent=1, allow_nan=False).encode()
        kind = message.get("type", "Message")
        with self._lock:
            if kind == "FlexEnvelope":
                seq = self.outbox / f"envelope-{int(message['sequence'])}.json"
                atomic_write(seq, data)
                latest = self.outbox / "envelope-latest.json"
                atomic_write(latest, data)
                return [seq, latest]
            if "request_id" in message:
                stem = (f"{_safe(kind)}-{_safe(message['request_id'])}"
                        f"-r{int(message.get('revision', 1))}")
            else:
                stem = f"{_safe(kind)}-{_safe(message.get('message_id', 'x'))}"
            path = self.outbox / f"{stem}-{self._next_n(stem)}.json"
            atomic_write(path, data)
            return [path]

    def reply(self, incoming: Incoming, message: dict) -> list[Path]:
        """Answer a received file: the same as :meth:`publish` (names carry the request id)."""
        return self.publish(message)

    def _next_n(self, stem: str) -> int:
        pat = re.compile(re.escape(stem) + r"-(\d+)\.json$")
        ns = [int(m.group(1)) for p in self.outbox.iterdir() if (m := pat.match(p.name))]
        return max(ns, default=0) + 1
