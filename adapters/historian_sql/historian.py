"""``SqlHistorian``: the Historian port over SQLAlchemy Core (SQLite, PostgreSQL, SQL Server).

Reads the mapped tables (see ``mapping``) and nothing else; never writes. ``latest`` is an *as-of*
read: the newest samples at or before ``now_utc + future_tolerance`` within the table's look-back,
one query per table (long tables: ``ROW_NUMBER() OVER (PARTITION BY tag …)``; wide tables:
``ORDER BY time DESC`` with a row cap, ``TOP n`` on SQL Server). Each signal is then checked on its
own (``checks.evaluate``); a database error marks that table's signals as unavailable instead of
raising, so a cycle degrades per signal and never crashes. Loss and recovery of a table are logged
once. ``history`` returns ``(UTC time, canonical value)`` pairs, oldest first, and raises
``StorageError`` when the database fails.

Public API: ``SqlHistorian``, ``latest_query``, ``history_query``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from datetime import UTC, datetime

import sqlalchemy as sa
from sqlalchemy.exc import SQLAlchemyError

from adapters.historian_sql.checks import as_float, evaluate
from adapters.historian_sql.connection import short_message, storage_error
from adapters.historian_sql.mapping import HistorianMapping
from adapters.historian_sql.schema import build_tables
from prosumer_daemon.errors import StorageError
from prosumer_daemon.ports import Sample

log = logging.getLogger(__name__)


def _aware(t: datetime, what: str) -> datetime:
    if t.tzinfo is None or t.utcoffset() is None:
        raise ValueError(f"{what} must be timezone-aware UTC, got naive {t.isoformat()}")
    return t.astimezone(UTC)


def latest_query(
    mapping: HistorianMapping,
    table_key: str,
    table: sa.Table,
    signals: Sequence[str],
    now_utc: datetime,
) -> sa.Select:
    """The one query ``latest`` runs for ``table_key`` and the requested ``signals``."""
    tcfg = mapping.tables[table_key]
    upper = now_utc + mapping.future_tolerance
    lower = now_utc - mapping.lookback(table_key)
    t = table.c[tcfg.time_column]
    cfgs = [mapping.signals[s] for s in signals]
    depth = max([c.flatline.samples or 1 for c in cfgs if c.flatline] + [1])
    durations = [c.flatline.duration for c in cfgs if c.flatline and c.flatline.duration]
    if tcfg.layout == "wide":
        cols = sorted({c.column for c in cfgs})
        return (sa.select(t, *[table.c[c] for c in cols])
                .where(t > lower, t <= upper).order_by(t.desc()).limit(tcfg.max_rows))
    tag = table.c[tcfg.tag_column]
    rn = sa.func.row_number().over(partition_by=tag, order_by=t.desc()).label("rn")
    inner = (sa.select(tag.label("tag"), t.label("ts"), table.c[tcfg.value_column].label("value"),
                       rn)
             .where(tag.in_(sorted({c.tag for c in cfgs}, key=str)), t > lower, t <= upper)
             .subquery("recent"))
    # duration-based flat-line checks need every row back to now - lookback (capped)
    keep = inner.c.rn <= (max(depth, tcfg.max_rows) if durations else depth)
    return sa.select(inner.c.tag, inner.c.ts, inner.c.value).where(keep).order_by(
        inner.c.tag, inner.c.ts.desc())


def history_query(mapping: HistorianMapping, table: sa.Table, signal: str,
                  start_utc: datetime, end_utc: datetime, max_rows: int) -> sa.Select:
    """Rows of ``signal`` with ``start_utc <= time < end_utc``, oldest first, at most max_rows."""
    sig = mapping.signals[signal]
    tcfg = mapping.tables[sig.table]
    t = table.c[tcfg.time_column]
    if tcfg.layout == "wide":
        v = table.c[sig.column]
        q = sa.select(t, v).where(t >= start_utc, t < end_utc, v.is_not(None))
    else:
        q = sa.select(t, table.c[tcfg.value_column]).where(
            table.c[tcfg.tag_column] == sig.tag, t >= start_utc, t < end_utc)
    return q.order_by(t.asc()).limit(max_rows)


class SqlHistorian:
    """The Historian port over one SQLAlchemy engine and a mapping (read-only)."""

    def __init__(self, engine: sa.Engine, mapping: HistorianMapping,
                 max_history_rows: int = 200_000):
        self.engine = engine
        self.mapping = mapping
        self.max_history_rows = max_history_rows
        _, self.tables = build_tables(mapping)
        self._down: dict[str, str] = {}  # table key → last error, while unavailable

    def __repr__(self) -> str:
        url = self.engine.url.render_as_string(hide_password=True)
        return f"SqlHistorian({url}, {len(self.mapping.signals)} signals)"

    # -- Historian port ----------------------------------------------------------------------

    def latest(self, signals: Sequence[str], now_utc: datetime) -> dict[str, Sample]:
        """The newest checked sample of each signal; never raises for data or database faults."""
        now_utc = _aware(now_utc, "now_utc")
        out: dict[str, Sample] = {}
        by_table: dict[str, list[str]] = {}
        for name in dict.fromkeys(signals):
            cfg = self.mapping.signals.get(name)
            if cfg is None:
                out[name] = Sample(name, None, None, "not in the historian mapping")
            else:
                by_table.setdefault(cfg.table, []).append(name)
        for key, names in by_table.items():
            out.update(self._latest_table(key, names, now_utc))
        return {name: out[name] for name in dict.fromkeys(signals)}

    def history(self, signal: str, start_utc: datetime, end_utc: datetime
                ) -> list[tuple[datetime, float]]:
        """``(UTC time, canonical value)`` for ``start_utc <= t < end_utc``, oldest first.

        NULL, NaN and infinite values are left out (no range or flat-line filtering here).
        """
        start_utc, end_utc = _aware(start_utc, "start_utc"), _aware(end_utc, "end_utc")
        sig = self.mapping.signals.get(signal)
        if sig is None:
            raise KeyError(f"{signal!r} is not in the historian mapping")
        q = history_query(self.mapping, self.tables[sig.table], signal, start_utc, end_utc,
                          self.max_history_rows)
        try:
            with self.engine.connect() as conn:
                rows = conn.execute(q).all()
        except SQLAlchemyError as err:
            raise storage_error(err, f"historian history({signal})", self.engine) from err
        except (ValueError, TypeError, OverflowError) as err:  # e.g. an unparsable timestamp
            raise StorageError(f"historian history({signal}): unreadable rows: "
                               f"{type(err).__name__}: {str(err)[:200]}", kind="error",
                               operation=f"historian history({signal})") from err
        a, b = sig.factor_offset(signal)
        values = [(t, as_float(v)) for t, v in rows]
        return [(t, a * v + b) for t, v in values if v is not None and math.isfinite(v)]

    # -- internals ---------------------------------------------------------------------------

    def _latest_table(self, key: str, names: list[str], now_utc: datetime) -> dict[str, Sample]:
        tcfg = self.mapping.tables[key]
        q = latest_query(self.mapping, key, self.tables[key], names, now_utc)
        try:
            with self.engine.connect() as conn:
                rows = conn.execute(q).all()
        except SQLAlchemyError as err:
            message = short_message(err, self.engine)
            if key not in self._down:
                log.warning("historian table %s unavailable: %s", tcfg.name, message)
            self._down[key] = message
            return {n: Sample(n, None, None, f"historian unavailable (table {tcfg.name}): "
                              f"{message}") for n in names}
        except (ValueError, TypeError, OverflowError) as err:  # e.g. an unparsable timestamp
            message = f"{type(err).__name__}: {str(err)[:200]}"
            if key not in self._down:
                log.warning("historian table %s has unreadable rows: %s", tcfg.name, message)
            self._down[key] = message
            return {n: Sample(n, None, None, f"unreadable rows in table {tcfg.name}: "
                              f"{message}") for n in names}
        if self._down.pop(key, None) is not None:
            log.info("historian table %s available again", tcfg.name)
        searched_from = now_utc - self.mapping.lookback(key)
        per_signal = self._split(key, names, rows)
        return {n: evaluate(n, self.mapping.signals[n], per_signal[n], now_utc, searched_from)
                for n in names}

    def _split(self, key: str, names: list[str], rows) -> dict[str, list]:
        """Rows per signal, newest first (wide tables: NULL cells are skipped)."""
        tcfg = self.mapping.tables[key]
        per: dict[str, list] = {n: [] for n in names}
        if tcfg.layout == "wide":
            idx = {c: i for i, c in enumerate(rows[0]._fields)} if rows else {}
            for n in names:
                col = idx.get(self.mapping.signals[n].column)
                per[n] = [(r[0], r[col]) for r in rows if r[col] is not None]
            return per
        by_tag: dict[str, list] = {}
        for tag, ts, value in rows:
            by_tag.setdefault(str(tag), []).append((ts, value))
        for n in names:
            per[n] = by_tag.get(str(self.mapping.signals[n].tag), [])
        return per
