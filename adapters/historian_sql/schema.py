"""Table objects for the mapped historian tables, and the UTC time column types.

No IO except ``create_tables`` (DDL for SQLite demos, the twin and tests; a production historian's
tables already exist and are only read). Time storage, per table (``time_type`` in the mapping):

* ``timestamp`` (default) — ``TIMESTAMP``/``DATETIME`` without zone holding **naive UTC**.
  SQLite has no time type: SQLAlchemy stores ``YYYY-MM-DD HH:MM:SS.ffffff`` text, which sorts.
* ``timestamptz`` — ``TIMESTAMP WITH TIME ZONE`` on PostgreSQL, ``DATETIMEOFFSET`` on SQL Server;
  on SQLite (no zones) it degrades to naive UTC text as above.
* ``iso_text`` — text ``YYYY-MM-DDTHH:MM:SS.ffffff+00:00`` (fixed width, so it sorts and compares
  as text); reading accepts any ISO 8601 form with an offset or ``Z``; naive text means UTC.

Values bound into queries must be timezone-aware; they are converted to UTC here. Values read
back are always timezone-aware UTC. Public API: ``UtcDateTime``, ``IsoUtcText``, ``time_type``,
``build_tables``, ``create_tables``.
"""

from __future__ import annotations

from datetime import UTC, datetime

import sqlalchemy as sa
from sqlalchemy.types import TypeDecorator


def _to_utc(value: datetime) -> datetime:
    if not isinstance(value, datetime):
        raise TypeError(f"expected a datetime, got {type(value).__name__}")
    if value.tzinfo is None or value.utcoffset() is None:
        raise ValueError(f"naive datetime {value.isoformat()}: pass a timezone-aware UTC time")
    return value.astimezone(UTC)


class UtcDateTime(TypeDecorator):
    """A datetime column holding UTC; naive (``timezone=False``) or zoned (``timezone=True``)."""

    impl = sa.DateTime
    cache_ok = True

    def __init__(self, timezone: bool = False):
        super().__init__(timezone=timezone)
        self.zoned = timezone

    def load_dialect_impl(self, dialect):
        return dialect.type_descriptor(sa.DateTime(timezone=self.zoned))

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        utc = _to_utc(value)
        if not self.zoned or dialect.name == "sqlite":
            return utc.replace(tzinfo=None)
        return utc

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        if isinstance(value, str):  # a foreign writer's text in a SQLite DATETIME column
            value = datetime.fromisoformat(value)
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


class IsoUtcText(TypeDecorator):
    """ISO 8601 UTC text of fixed width: ``2021-11-15T12:00:00.000000+00:00``."""

    impl = sa.String(32)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        return _to_utc(value).strftime("%Y-%m-%dT%H:%M:%S.%f+00:00")

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        parsed = datetime.fromisoformat(str(value).strip())
        return parsed.replace(tzinfo=UTC) if parsed.tzinfo is None else parsed.astimezone(UTC)


def time_type(kind: str) -> sa.types.TypeEngine:
    """The column type for a mapping ``time_type``."""
    if kind == "timestamp":
        return UtcDateTime(timezone=False)
    if kind == "timestamptz":
        return UtcDateTime(timezone=True)
    if kind == "iso_text":
        return IsoUtcText()
    raise ValueError(f"unknown time_type {kind!r}")


def build_tables(mapping) -> tuple[sa.MetaData, dict[str, sa.Table]]:
    """One ``sa.Table`` per mapped table (key: the mapping's table key), columns from the mapping.

    Long tables: time, tag, value. Wide tables: time and one float column per mapped signal.
    """
    metadata = sa.MetaData()
    tables: dict[str, sa.Table] = {}
    for key, tcfg in mapping.tables.items():
        cols = [sa.Column(tcfg.time_column, time_type(tcfg.time_type), nullable=False)]
        if tcfg.layout == "long":
            tag_type = sa.Integer() if tcfg.tag_type == "integer" else sa.String(128)
            cols += [
                sa.Column(tcfg.tag_column, tag_type, nullable=False),
                sa.Column(tcfg.value_column, sa.Float(), nullable=True),
            ]
            index = sa.Index(f"ix_{tcfg.name}_tag_time", tcfg.tag_column, tcfg.time_column)
        else:
            names = sorted({s.column for s in mapping.signals.values() if s.table == key})
            cols += [sa.Column(name, sa.Float(), nullable=True) for name in names]
            index = sa.Index(f"ix_{tcfg.name}_time", tcfg.time_column)
        tables[key] = sa.Table(tcfg.name, metadata, *cols, index, schema=tcfg.db_schema)
    return metadata, tables


def create_tables(engine: sa.Engine, mapping) -> dict[str, sa.Table]:
    """Create the mapped tables and their indexes if missing (demo, twin, tests)."""
    metadata, tables = build_tables(mapping)
    metadata.create_all(engine)
    return tables
