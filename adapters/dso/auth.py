"""Bearer tokens of the DSO HTTP API: who may call it, for which sites, until when.

Tokens come from a JSON file (e.g. a systemd credential, mode 0600) or an environment variable,
never from the site YAML (DESIGN §3). The format (file content or variable value)::

    {"tokens": [
      {"name": "dso-emulator", "token": "…", "sites": ["ch-umar"],
       "expires_at": "2027-01-01T00:00:00Z"},
      {"name": "dso-prod", "sha256": "<hex digest of the token>", "sites": ["*"]}
    ]}

``sites`` lists the site ids the token may act for (``"*"``: any); ``expires_at`` (optional, with
an offset) ends it. Storing only ``sha256`` keeps the secret out of the file. Only digests are
kept in memory; a presented token is compared with every known digest in constant time
(``hmac.compare_digest``, no early exit). Nothing here logs or returns a token.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from prosumer_daemon.errors import ConfigError

ENV_TOKENS = "PROSUMER_DSO_TOKENS"
ENV_TOKENS_FILE = "PROSUMER_DSO_TOKENS_FILE"


def digest(token: str) -> bytes:
    return hashlib.sha256(token.encode("utf-8")).digest()


@dataclass(frozen=True)
class Token:
    """One accepted token, by its SHA-256 digest (the secret itself is not kept)."""

    name: str
    digest: bytes
    sites: frozenset[str]
    expires_utc: datetime | None = None

    def __repr__(self) -> str:  # never show the digest either
        return f"Token(name={self.name!r}, sites={sorted(self.sites)})"

    def allows(self, site_id: str) -> bool:
        return "*" in self.sites or site_id in self.sites

    def expired(self, now_utc: datetime) -> bool:
        return self.expires_utc is not None and now_utc >= self.expires_utc


class TokenStore:
    """The set of accepted tokens; :meth:`check` authenticates a presented one."""

    def __init__(self, tokens: Iterable[Token]):
        self.tokens = tuple(tokens)

    def check(self, presented: str | None, now_utc: datetime) -> tuple[Token | None, str]:
        """(token, "") if valid; else (None, why) with why "missing", "invalid" or "expired"."""
        if not presented:
            return None, "missing"
        d = digest(presented)
        found = None
        for t in self.tokens:  # compare with all: timing does not tell which or how many
            if hmac.compare_digest(d, t.digest):
                found = t
        if found is None:
            return None, "invalid"
        if found.expired(now_utc):
            return None, "expired"
        return found, ""

    @classmethod
    def from_records(cls, records: Iterable[Mapping]) -> TokenStore:
        out = []
        for k, rec in enumerate(records):
            where = f"tokens[{k}]"
            if not isinstance(rec, Mapping):
                raise ConfigError(f"{where}: expected an object")
            unknown = set(rec) - {"name", "token", "sha256", "sites", "expires_at"}
            if unknown:
                raise ConfigError(f"{where}: unknown keys {sorted(unknown)}")
            if ("token" in rec) == ("sha256" in rec):
                raise ConfigError(f"{where}: give exactly one of 'token' or 'sha256'")
            try:
                d = (digest(str(rec["token"])) if "token" in rec
                     else bytes.fromhex(str(rec["sha256"])))
            except ValueError as err:
                raise ConfigError(f"{where}.sha256: not a hex digest") from err
            if len(d) != 32 or ("token" in rec and len(str(rec["token"])) < 16):
                raise ConfigError(f"{where}: token too short (≥ 16 characters) or bad digest")
            sites = rec.get("sites")
            if not isinstance(sites, list) or not sites or not all(
                    isinstance(s, str) and s for s in sites):
                raise ConfigError(f"{where}.sites: a non-empty list of site ids (or '*')")
            exp = rec.get("expires_at")
            try:
                exp_utc = None if exp is None else datetime.fromisoformat(str(exp))
            except ValueError as err:
                raise ConfigError(f"{where}.expires_at: not an ISO 8601 time") from err
            if exp_utc is not None and exp_utc.tzinfo is None:
                raise ConfigError(f"{where}.expires_at: needs an offset (e.g. Z)")
            out.append(Token(str(rec.get("name", f"token-{k}")), d, frozenset(sites), exp_utc))
        return cls(out)

    @classmethod
    def from_json(cls, text: str, origin: str = "tokens") -> TokenStore:
        try:
            data = json.loads(text)
        except ValueError as err:  # the message of a JSONDecodeError holds no token text
            raise ConfigError(f"{origin}: not valid JSON (line {getattr(err, 'lineno', '?')})"
                              ) from None
        if not isinstance(data, dict) or not isinstance(data.get("tokens"), list):
            raise ConfigError(f"{origin}: expected {{\"tokens\": [...]}}")
        return cls.from_records(data["tokens"])


def load_tokens(path: Path | str | None = None,
                env: Mapping[str, str] | None = None) -> TokenStore:
    """Tokens from ``path``, else ``$PROSUMER_DSO_TOKENS_FILE``, else ``$PROSUMER_DSO_TOKENS``."""
    env = os.environ if env is None else env
    path = path or env.get(ENV_TOKENS_FILE)
    if path:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as err:
            raise ConfigError(f"cannot read the token file {path}: {err.strerror}") from err
        return TokenStore.from_json(text, str(path))
    if env.get(ENV_TOKENS):
        return TokenStore.from_json(env[ENV_TOKENS], f"${ENV_TOKENS}")
    raise ConfigError(f"no DSO API tokens: set {ENV_TOKENS_FILE} or {ENV_TOKENS}")


class FileTokens:
    """The token file, re-read when it changes (rotation without a restart: add the new token,
    let the DSO switch, remove the old one). A file that cannot be read or parsed keeps the last
    good tokens and is reported once (``problem``); at start-up it must be good."""

    def __init__(self, path: Path | str):
        import logging

        self.path = Path(path)
        self._log = logging.getLogger(__name__)
        self._stamp = self._stat()
        self.store = TokenStore.from_json(self._read(), str(self.path))
        self.problem = ""

    def _stat(self) -> tuple[int, int] | None:
        try:
            st = self.path.stat()
        except OSError:
            return None
        return st.st_mtime_ns, st.st_size

    def _read(self) -> str:
        try:
            return self.path.read_text(encoding="utf-8")
        except OSError as err:
            raise ConfigError(f"{self.path}: cannot read the DSO token file: {err.strerror}"
                              ) from err

    def check(self, presented: str | None, now_utc: datetime) -> tuple[Token | None, str]:
        stamp = self._stat()
        if stamp != self._stamp:
            self._stamp = stamp
            try:
                self.store = TokenStore.from_json(self._read(), str(self.path))
                if self.problem:
                    self._log.info("dso token file %s is good again", self.path)
                self.problem = ""
            except ConfigError as err:
                if not self.problem:
                    self._log.warning("dso token file %s rejected, the last good tokens stay: "
                                      "%s", self.path, err)
                self.problem = str(err)
        return self.store.check(presented, now_utc)
