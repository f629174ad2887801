"""Hot reload of the site configuration: the daemon keeps running on the last good version.

``ConfigReloader(path).poll()`` re-reads the file when its mtime, size or content hash changed.
A valid edit replaces the running ``SiteParams`` and says which sections changed; an invalid one
is rejected with its ``ConfigError`` message (logged once per bad version of the file) and the
last good config stays. Sections whose change needs a rebuild of the optimisation problem
(``STRUCTURAL``: rooms, grid, horizon, model step, devices, …) set ``structural``; comfort bands,
weights, solver options and flex parameters are Parameters or options and need none (a band
change lives inside ``rooms``, so a rooms change that touches only bands is not structural).
The checks are those of ``check-config`` (plausibility included); the warnings of a loaded
version are logged once (``config_warning``) and kept in ``warnings``. What the operator sees of
a rejected edit (``status.json``, the sd_notify ``STATUS=`` line) comes from ``rejected`` and
``summary()``; ``version`` is the content hash of the version in force.
Touches: reads the config file.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import structlog

from prosumer_daemon.config import check_site_config
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.errors import ConfigError

# Sections of SiteParams whose change rebuilds the problem (the rest re-enter as Parameters).
STRUCTURAL = frozenset({"rooms", "grid", "horizon", "model_dt_min", "space_heating", "dhw",
                        "battery", "ev", "pv", "timezone"})
_log = structlog.get_logger("prosumer.reload")


@dataclass(frozen=True)
class Rejection:
    """A rejected edit of the site file: its content hash (12 hex digits), when it was seen,
    the ``ConfigError`` text and its problems (``<yaml.path> (line N): <message>``)."""

    version: str
    at_utc: datetime
    message: str
    problems: tuple[str, ...]

    def to_json(self) -> dict:
        return {"version": self.version,
                "at_utc": self.at_utc.isoformat().replace("+00:00", "Z"),
                "problems": list(self.problems) or [self.message]}


@dataclass(frozen=True)
class ReloadResult:
    """What ``poll`` did: ``status`` is "unchanged", "reloaded" or "rejected"."""

    status: str
    changed: tuple[str, ...] = ()
    structural: bool = False
    message: str = ""

    @property
    def reloaded(self) -> bool:
        return self.status == "reloaded"


def _without_bands(room):
    return dataclasses.replace(room, band=None)


def changed_sections(old: SiteParams, new: SiteParams) -> tuple[tuple[str, ...], bool]:
    """Top-level SiteParams fields that differ (``"bands"`` for comfort-band-only room changes,
    ``"dhw.band"`` likewise) and whether any change is structural."""
    changed, structural = [], False
    for f in dataclasses.fields(SiteParams):
        a, b = getattr(old, f.name), getattr(new, f.name)
        if a == b:
            continue
        if f.name == "rooms" and len(a) == len(b) and all(
                _without_bands(x) == _without_bands(y) for x, y in zip(a, b, strict=True)):
            changed.append("bands")
            continue
        if f.name == "dhw" and dataclasses.replace(a, band=None) == dataclasses.replace(b,
                                                                                       band=None):
            changed.append("dhw.band")
            continue
        changed.append(f.name)
        structural = structural or f.name in STRUCTURAL
    return tuple(changed), structural


class ConfigReloader:
    """Keeps the last good ``SiteParams`` of ``path``; ``loader`` reads and validates a file.

    The first load happens in the constructor and raises ``ConfigError`` if the file is invalid
    (the daemon cannot start without one good config).
    """

    def __init__(self, path: str | Path,
                 loader: Callable[[str | Path], SiteParams] | None = None):
        self.path = Path(path)
        self._loader = loader or self._checked
        self.warnings: tuple[str, ...] = ()
        self._stamp = self._fingerprint()
        self._site = self._loader(self.path)
        self._hash = self._stamp[2] if self._stamp else None
        self._rejected_hash: str | None = None
        self.last_error: str | None = None
        self.rejected: Rejection | None = None  # the edit rejected last (None once fixed)

    def _checked(self, path: str | Path) -> SiteParams:
        """The default loader: ``check-config``'s checks; warnings logged, not fatal."""
        checked = check_site_config(path)
        self.warnings = checked.warnings
        for w in checked.warnings:
            _log.warning("config_warning", path=str(path), warning=w)
        return checked.site

    @property
    def version(self) -> str | None:
        """The first 12 hex digits of the SHA-256 of the version in force."""
        return None if self._hash is None else self._hash[:12]

    def summary(self) -> str:
        """One line for the service manager: empty, or the rejected edit and its first problem."""
        rej = self.rejected
        if rej is None:
            return ""
        more = f" (+{len(rej.problems) - 1} more)" if len(rej.problems) > 1 else ""
        first = rej.problems[0] if rej.problems else rej.message
        return (f"site config edit REJECTED, running the last good version {self.version}: "
                f"{first}{more}")

    def current(self) -> SiteParams:
        """The last good configuration."""
        return self._site

    def _fingerprint(self) -> tuple[int, int, str] | None:
        try:
            st = self.path.stat()
            digest = hashlib.sha256(self.path.read_bytes()).hexdigest()
        except OSError:
            return None
        return st.st_mtime_ns, st.st_size, digest

    def poll(self) -> ReloadResult:
        """Re-read the file if it changed since the last poll."""
        stamp = self._fingerprint()
        if stamp == self._stamp:
            return ReloadResult("unchanged", message=self.last_error or "")
        self._stamp = stamp
        digest = stamp[2] if stamp else "missing"
        if digest == self._hash:
            self.last_error = self.rejected = None
            return ReloadResult("unchanged")  # touched (or reverted) but same content
        if digest == self._rejected_hash:
            return ReloadResult("rejected", message=self.last_error or "")
        try:
            site = self._loader(self.path)
        except ConfigError as err:
            self._rejected_hash, self.last_error = digest, str(err)
            self.rejected = Rejection(
                digest[:12], datetime.now(UTC), str(err),
                tuple(f"{w}: {m}" if m else w for w, m in err.problems))
            _log.error("config_rejected", path=str(self.path), problems=[
                f"{w}: {m}" for w, m in err.problems], keeping="last good configuration")
            return ReloadResult("rejected", message=str(err))
        changed, structural = changed_sections(self._site, site)
        self._site, self._hash = site, digest
        self._rejected_hash = self.last_error = self.rejected = None
        _log.info("config_reloaded", path=str(self.path), changed=list(changed),
                  structural=structural)
        return ReloadResult("reloaded", changed, structural)
