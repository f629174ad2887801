"""Health signals for the service manager and the operator.

sd_notify without the systemd package: ``Notifier`` sends ``READY=1``, ``WATCHDOG=1``,
``STATUS=…`` and ``STOPPING=1`` datagrams to the AF_UNIX socket named by ``$NOTIFY_SOCKET``
(a path, or an abstract socket when it starts with ``@``). When the variable is unset every call
is a no-op returning False, so the daemon runs the same outside systemd. A failed send is
logged (once per kind of error) and never raises: health reporting must not stop the daemon.
``watchdog_interval_s()`` is half of ``$WATCHDOG_USEC`` (None when unset or not for this PID).

``write_status`` writes a small JSON status file (last cycle time, fallback level, per-source
health) atomically (temporary file in the same folder, fsync, ``os.replace``).
Touches: the notify socket, the status file, the environment (read only).
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
from collections.abc import Mapping
from datetime import datetime
from pathlib import Path

import structlog

_log = structlog.get_logger("prosumer.health")


def _address(value: str) -> str | bytes:
    return b"\0" + value[1:].encode() if value.startswith("@") else value


class Notifier:
    """sd_notify client. ``environ`` defaults to ``os.environ`` (read at every call)."""

    def __init__(self, environ: Mapping[str, str] | None = None):
        self._env = environ
        self._errors: set[str] = set()

    @property
    def _environ(self) -> Mapping[str, str]:
        return os.environ if self._env is None else self._env

    @property
    def enabled(self) -> bool:
        return bool(self._environ.get("NOTIFY_SOCKET"))

    def notify(self, message: str) -> bool:
        """Send one datagram (lines ``KEY=value``); True if sent, False if disabled or failed."""
        target = self._environ.get("NOTIFY_SOCKET")
        if not target:
            return False
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
                s.connect(_address(target))
                s.sendall(message.encode())
        except OSError as err:
            kind = type(err).__name__
            if kind not in self._errors:
                self._errors.add(kind)
                _log.warning("sd_notify_failed", socket=target, error=str(err))
            return False
        if self._errors:
            _log.info("sd_notify_recovered", socket=target)
            self._errors.clear()
        return True

    def ready(self) -> bool:
        return self.notify("READY=1")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify("STATUS=" + text.replace("\n", " "))

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def watchdog_interval_s(self) -> float | None:
        """Half the watchdog timeout in seconds, or None when no watchdog is set for us."""
        return watchdog_interval_s(self._environ)


def watchdog_interval_s(environ: Mapping[str, str] | None = None) -> float | None:
    """Half of ``$WATCHDOG_USEC`` in seconds; None if unset, invalid, or ``$WATCHDOG_PID`` names
    another process."""
    env = os.environ if environ is None else environ
    pid = env.get("WATCHDOG_PID")
    if pid and pid.strip() != str(os.getpid()):
        return None
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    return usec / 2e6 if usec > 0 else None


def status_document(*, last_cycle_utc: datetime | None, fallback_level: str,
                    sources: Mapping[str, str | bool], extra: Mapping | None = None) -> dict:
    """The status file's document (also what the status page shows as sources). ``sources``:
    source name → "ok"/"stale"/… or a bool. ``extra``: more JSON-serialisable fields (never
    secrets)."""
    return {
        "last_cycle_utc": (last_cycle_utc.isoformat().replace("+00:00", "Z")
                           if last_cycle_utc is not None else None),
        "fallback_level": fallback_level,
        "sources": {k: ("ok" if v is True else "failed" if v is False else v)
                    for k, v in sources.items()},
        **(extra or {}),
    }


def write_status(path: str | Path, *, last_cycle_utc: datetime | None = None,
                 fallback_level: str = "", sources: Mapping[str, str | bool] | None = None,
                 extra: Mapping | None = None, doc: Mapping | None = None) -> None:
    """Write the status file atomically: ``doc`` (a ``status_document``), or one built from the
    other arguments."""
    path = Path(path)
    if doc is None:
        doc = status_document(last_cycle_utc=last_cycle_utc, fallback_level=fallback_level,
                              sources=sources or {}, extra=extra)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes 0600; the operator's tools read this file
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=2, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_status(path: str | Path) -> dict:
    """The status file as a dict (for ``prosumer-daemon`` status commands and tests)."""
    return json.loads(Path(path).read_text(encoding="utf-8"))
