"""SQL historian and audit store adapters (SQLAlchemy Core 2.x; SQLite, PostgreSQL, SQL Server).

* ``mapping``    — the YAML mapping of logical signals to tables/columns/tags and their checks
* ``connection`` — URL and password from the environment, engines, error translation, redaction
* ``schema``     — Table objects and UTC time column types
* ``checks``     — per-signal checks: missing, NaN, stale, range, flat-line (pure)
* ``historian``  — ``SqlHistorian`` (the Historian port, read-only)
* ``writer``     — ``write_measurements`` to feed a historian (demo, twin, tests)
* ``audit``      — ``SqlAuditStore`` (the AuditStore port)
* ``errors``     — ``StorageError``
"""

from adapters.historian_sql.audit import SqlAuditStore
from adapters.historian_sql.connection import (
    engine_for,
    engine_from_env,
    make_engine,
    resolve_url,
)
from adapters.historian_sql.errors import StorageError
from adapters.historian_sql.historian import SqlHistorian
from adapters.historian_sql.mapping import HistorianMapping, load_mapping, parse_mapping
from adapters.historian_sql.writer import write_measurements

__all__ = [
    "HistorianMapping",
    "SqlAuditStore",
    "SqlHistorian",
    "StorageError",
    "engine_for",
    "engine_from_env",
    "load_mapping",
    "make_engine",
    "parse_mapping",
    "resolve_url",
    "write_measurements",
]
