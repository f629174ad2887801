"""The forecast archive: every issued forecast (and observed history) in one SQL table, keyed by
(source, quantity, issue time, valid time) — SQLAlchemy Core on SQLite or PostgreSQL.

Table ``prosumer_forecasts`` (created when missing)::

    source       text      e.g. "open-meteo", "electricity-maps", "table"
    quantity     text      t_amb_c, ghi_w_per_m2, ci_g_per_kwh, gti_w_per_m2.<array>, …
    kind         text      "forecast" or "observed"
    issued_utc   datetime  naive UTC (SQLite drops zones: stored as UTC, read back as UTC)
    valid_utc    datetime  naive UTC, the start of the 15-min interval
    value        float
    primary key (source, quantity, kind, issued_utc, valid_utc)

``store`` is idempotent (a forecast stored twice keeps one copy: rows already there are left
alone); ``rows`` reads back by valid-time window. Touches: the database.
"""

from __future__ import annotations

from datetime import UTC, datetime

import sqlalchemy as sa

from prosumer_daemon.errors import StorageError
from prosumer_daemon.ports import ForecastSeries

DEFAULT_TABLE = "prosumer_forecasts"


def _naive(t: datetime) -> datetime:
    return t.astimezone(UTC).replace(tzinfo=None)


def _aware(t: datetime) -> datetime:
    return t.replace(tzinfo=UTC) if t.tzinfo is None else t.astimezone(UTC)


class SqlForecastArchive:
    """``ForecastArchive`` on a SQLAlchemy engine (module docstring)."""

    def __init__(self, engine: sa.Engine, table: str = DEFAULT_TABLE, create: bool = True):
        self.engine = engine
        md = sa.MetaData()
        self.table = sa.Table(
            table, md,
            sa.Column("source", sa.String(64), primary_key=True),
            sa.Column("quantity", sa.String(96), primary_key=True),
            sa.Column("kind", sa.String(16), primary_key=True),
            sa.Column("issued_utc", sa.DateTime(), primary_key=True),
            sa.Column("valid_utc", sa.DateTime(), primary_key=True),
            sa.Column("value", sa.Float(), nullable=False),
        )
        sa.Index(f"ix_{table}_valid", self.table.c.valid_utc)
        if create:
            try:
                md.create_all(engine)
            except sa.exc.SQLAlchemyError as err:
                raise StorageError(f"forecast archive: cannot create {table}: "
                                   f"{type(err).__name__}") from err

    def store(self, series: ForecastSeries) -> int:
        """Insert the series' rows not stored yet; returns how many were new."""
        t = self.table
        issued = _naive(series.issued_utc)
        rows = [{"source": series.source, "quantity": q, "kind": series.kind,
                 "issued_utc": issued, "valid_utc": _naive(v), "value": float(x)}
                for q, vals in series.values.items()
                for v, x in zip(series.valid_utc, vals, strict=True)]
        if not rows:
            return 0
        try:
            with self.engine.begin() as conn:
                have = {(r.quantity, r.valid_utc) for r in conn.execute(
                    sa.select(t.c.quantity, t.c.valid_utc).where(
                        t.c.source == series.source, t.c.kind == series.kind,
                        t.c.issued_utc == issued))}
                new = [r for r in rows if (r["quantity"], r["valid_utc"]) not in have]
                if new:
                    conn.execute(t.insert(), new)
        except sa.exc.SQLAlchemyError as err:
            raise StorageError(f"forecast archive: store failed: {type(err).__name__}") \
                from err
        return len(new)

    def rows(self, since_utc: datetime, until_utc: datetime, source: str | None = None,
             kind: str = "forecast") -> list[tuple[str, str, datetime, datetime, float]]:
        t = self.table
        q = sa.select(t.c.source, t.c.quantity, t.c.issued_utc, t.c.valid_utc, t.c.value).where(
            t.c.kind == kind, t.c.valid_utc >= _naive(since_utc),
            t.c.valid_utc < _naive(until_utc))
        if source is not None:
            q = q.where(t.c.source == source)
        q = q.order_by(t.c.source, t.c.quantity, t.c.issued_utc, t.c.valid_utc)
        try:
            with self.engine.connect() as conn:
                return [(r.source, r.quantity, _aware(r.issued_utc), _aware(r.valid_utc),
                         float(r.value)) for r in conn.execute(q)]
        except sa.exc.SQLAlchemyError as err:
            raise StorageError(f"forecast archive: read failed: {type(err).__name__}") from err
