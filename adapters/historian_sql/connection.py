"""Connections: the database URL and password from the environment, engines, error translation.

Touches the process environment and (when ``PROSUMER_HISTORIAN_CREDENTIALS`` names one) a
credentials file; nothing else. Secrets never come from YAML:

* ``$PROSUMER_HISTORIAN_URL`` (the variable name is configurable) — a SQLAlchemy URL such as
  ``postgresql+psycopg://prosumer@db:5432/historian`` or ``sqlite:////var/lib/prosumer/hist.db``.
  Falls back to ``connection.url`` of the mapping, which may not contain a password.
* the password: ``$PROSUMER_HISTORIAN_PASSWORD``, or a file named by
  ``$PROSUMER_HISTORIAN_CREDENTIALS`` (its first line; e.g. a systemd ``LoadCredential=`` path).
  Setting both, or also putting a password in the URL, is a ``ConfigError``.

Every message this package produces passes through ``redact``; engines are created with
``hide_parameters=True`` so bound values do not appear in SQLAlchemy's error text either.

Public API: ``resolve_url``, ``make_engine``, ``engine_from_env``, ``engine_for``, ``redact``,
``storage_error``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import URL, Engine
from sqlalchemy.exc import ArgumentError, DBAPIError, SQLAlchemyError

from adapters.historian_sql.errors import StorageError
from prosumer_daemon.errors import ConfigError

# scheme://user:password@host — the password part is group 2
_URL_PASSWORD = re.compile(r"([a-zA-Z][a-zA-Z0-9+.\-]*://[^/\s:@]*:)([^/\s@]+)(@)")


def has_password(text: str) -> bool:
    """True if ``text`` contains a URL of the form ``scheme://user:password@…``."""
    return bool(_URL_PASSWORD.search(text))


def redact(text: str, secrets: Iterable[str | None] = ()) -> str:
    """``text`` with URL passwords and each of ``secrets`` replaced by ``***``."""
    out = _URL_PASSWORD.sub(r"\1***\3", str(text))
    for secret in secrets:
        if secret:
            out = out.replace(secret, "***")
    return out


def _password_from_env(
    environ: Mapping[str, str], password_env: str, credentials_env: str
) -> str | None:
    password = environ.get(password_env) or None
    cred_path = environ.get(credentials_env) or None
    if password and cred_path:
        raise ConfigError(
            f"set either ${password_env} or ${credentials_env}, not both",
            [(password_env, "password given twice")],
        )
    if cred_path:
        try:
            lines = Path(cred_path).read_text(encoding="utf-8").splitlines()
        except OSError as err:  # the path is not secret; the content would be
            raise ConfigError(
                f"${credentials_env}: cannot read {cred_path}: {err.strerror}",
                [(credentials_env, f"cannot read {cred_path}")],
            ) from None
        password = lines[0] if lines else ""
        if not password:
            raise ConfigError(
                f"${credentials_env}: {cred_path} is empty", [(credentials_env, "empty file")]
            )
    return password


def resolve_url(
    yaml_url: str | None = None,
    environ: Mapping[str, str] | None = None,
    *,
    url_env: str = "PROSUMER_HISTORIAN_URL",
    password_env: str = "PROSUMER_HISTORIAN_PASSWORD",
    credentials_env: str = "PROSUMER_HISTORIAN_CREDENTIALS",
) -> URL:
    """The database URL with its password, from the environment (or ``yaml_url`` without one)."""
    environ = os.environ if environ is None else environ
    raw = environ.get(url_env) or yaml_url
    if not raw:
        raise ConfigError(
            f"no database URL: set ${url_env} (e.g. sqlite:////var/lib/prosumer/historian.db)",
            [(url_env, "not set")],
        )
    try:
        url = sa.make_url(raw)
    except ArgumentError:
        raise ConfigError(
            f"${url_env} is not a SQLAlchemy URL: {redact(raw)!r}", [(url_env, "not a URL")]
        ) from None
    password = _password_from_env(environ, password_env, credentials_env)
    if password is not None:
        if url.password:
            raise ConfigError(
                f"the URL in ${url_env} already has a password; remove it or ${password_env}",
                [(url_env, "password given twice")],
            )
        url = url.set(password=password)
    return url


def make_engine(url: URL | str, connect_timeout_s: float = 5.0) -> Engine:
    """A SQLAlchemy engine for ``url`` (sqlite, postgresql+psycopg, mssql+pyodbc, …).

    SQLite gets a busy timeout; PostgreSQL a connect timeout; every engine pre-pings pooled
    connections (a restarted server is reconnected) and hides bound parameters in errors.
    """
    url = sa.make_url(url)
    kwargs: dict = {"pool_pre_ping": True, "hide_parameters": True}
    backend = url.get_backend_name()
    if backend == "sqlite":
        kwargs["connect_args"] = {"timeout": connect_timeout_s}
    elif backend == "postgresql" and url.get_driver_name() in ("psycopg", "psycopg2"):
        kwargs["connect_args"] = {"connect_timeout": max(1, int(round(connect_timeout_s)))}
    elif backend == "mssql":
        kwargs["connect_args"] = {"timeout": max(1, int(round(connect_timeout_s)))}
    try:
        return sa.create_engine(url, **kwargs)
    except (ArgumentError, ImportError) as err:
        secret = url.password if isinstance(url.password, str) else None
        raise ConfigError(
            f"cannot create a database engine for {url.render_as_string(hide_password=True)}: "
            f"{redact(str(err), [secret])}",
            [("url", "driver not available")],
        ) from None


def engine_for(conn) -> Engine:
    """The engine of a mapping's ``connection`` or ``audit`` block (its url, the environment
    variables it names and its connect timeout)."""
    return engine_from_env(conn.url, url_env=conn.url_env, password_env=conn.password_env,
                           credentials_env=conn.credentials_env,
                           connect_timeout_s=conn.connect_timeout_s)


def engine_from_env(
    yaml_url: str | None = None,
    environ: Mapping[str, str] | None = None,
    *,
    url_env: str = "PROSUMER_HISTORIAN_URL",
    password_env: str = "PROSUMER_HISTORIAN_PASSWORD",
    credentials_env: str = "PROSUMER_HISTORIAN_CREDENTIALS",
    connect_timeout_s: float = 5.0,
) -> Engine:
    """``make_engine(resolve_url(...))``: what the composition root calls."""
    url = resolve_url(
        yaml_url, environ, url_env=url_env, password_env=password_env,
        credentials_env=credentials_env,
    )
    return make_engine(url, connect_timeout_s)


# --- error translation -----------------------------------------------------------------------

_DISK_FULL = ("disk is full", "disk full", "no space left", "could not extend file")
_READ_ONLY = ("readonly database", "read-only", "read only")
_UNAVAILABLE = (
    "unable to open database", "database is locked", "connection", "could not connect",
    "server closed", "timeout", "terminating",
)
# PostgreSQL SQLSTATEs: 53100 disk_full, 25006 read_only_sql_transaction, 08xxx connection
_PG_STATES = {"53100": "disk_full", "53000": "disk_full", "25006": "read_only"}


def classify(err: BaseException) -> str:
    """``disk_full``, ``read_only``, ``unavailable`` or ``error`` for a SQLAlchemy/DBAPI error."""
    orig = getattr(err, "orig", None)
    state = getattr(orig, "sqlstate", None) or getattr(orig, "pgcode", None)
    if isinstance(state, str):
        if state in _PG_STATES:
            return _PG_STATES[state]
        if state.startswith("08") or state.startswith("57P"):
            return "unavailable"
    text = str(orig if orig is not None else err).lower()
    for kind, needles in (
        ("disk_full", _DISK_FULL), ("read_only", _READ_ONLY), ("unavailable", _UNAVAILABLE)
    ):
        if any(n in text for n in needles):
            return kind
    if isinstance(err, DBAPIError) and err.connection_invalidated:
        return "unavailable"
    return "error"


def short_message(err: BaseException, engine: Engine | None = None) -> str:
    """One redacted line describing ``err`` (the DBAPI message without SQLAlchemy's SQL dump)."""
    orig = getattr(err, "orig", None)
    text = str(orig if orig is not None else err).strip().splitlines()
    line = text[0] if text else type(err).__name__
    secret = None
    if engine is not None and isinstance(engine.url.password, str):
        secret = engine.url.password
    return redact(f"{type(orig or err).__name__}: {line}", [secret])


def storage_error(err: SQLAlchemyError, operation: str, engine: Engine | None = None
                  ) -> StorageError:
    """Translate a SQLAlchemy error into a ``StorageError`` (raise it ``from err``)."""
    kind = classify(err)
    where = ""
    if engine is not None:
        where = f" on {engine.url.render_as_string(hide_password=True)}"
    return StorageError(f"{operation} failed{where} ({kind}): {short_message(err, engine)}",
                        kind=kind, operation=operation)
