"""Feeding a historian: ``write_measurements`` for the demo, the digital twin and tests.

Writes the mapped tables (and, with ``create=True``, creates them first); touches nothing else.
Values are given in canonical units by logical signal name and converted back to the table's raw
units (inverse of ``scale``/``offset``/``unit``); booleans become 0/1; ``None`` is written as
NULL and NaN as NaN (which SQLite stores as NULL). Long tables get one row per (time, signal),
wide tables one row per time with the columns of the signals given. Rows are appended (no upsert).
One transaction per call; database errors raise ``StorageError``.

The table objects are built once per mapping (``tables_for``): a new ``Table`` per call would
give every insert a new compiled-cache key, and the engine's statement cache (500 entries)
would fill with them — memory that only stops growing once the cache is full.

Public API: ``write_measurements``, ``tables_for``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.exc import SQLAlchemyError

from adapters.historian_sql.connection import storage_error
from adapters.historian_sql.mapping import HistorianMapping
from adapters.historian_sql.schema import build_tables

Value = float | int | bool | None
_TABLES: dict[int, tuple[HistorianMapping, sa.MetaData, dict[str, sa.Table]]] = {}


def tables_for(mapping: HistorianMapping) -> tuple[sa.MetaData, dict[str, sa.Table]]:
    """``build_tables(mapping)``, built once per mapping object (at most 16 kept)."""
    hit = _TABLES.get(id(mapping))
    if hit is None or hit[0] is not mapping:
        if len(_TABLES) >= 16:
            _TABLES.pop(next(iter(_TABLES)))
        hit = _TABLES[id(mapping)] = (mapping, *build_tables(mapping))
    return hit[1], hit[2]


def _raw(value: Value, a: float, b: float) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isnan(value) else (value - b) / a


def write_measurements(
    engine: sa.Engine,
    mapping: HistorianMapping,
    rows: Iterable[tuple[datetime, Mapping[str, Value]]],
    *,
    create: bool = False,
) -> int:
    """Append ``(t_utc, {signal: canonical value})`` rows; returns the number of rows inserted."""
    metadata, tables = tables_for(mapping)
    long_rows: dict[str, list[dict]] = {}
    wide_rows: dict[str, list[dict]] = {}
    for t_utc, values in rows:
        if t_utc.tzinfo is None:
            raise ValueError(f"naive time {t_utc.isoformat()}: pass timezone-aware UTC")
        wide_at: dict[str, dict] = {}
        for name, value in values.items():
            sig = mapping.signals.get(name)
            if sig is None:
                raise KeyError(f"{name!r} is not in the historian mapping")
            tcfg = mapping.tables[sig.table]
            raw = _raw(value, *sig.factor_offset(name))
            if tcfg.layout == "long":
                long_rows.setdefault(sig.table, []).append(
                    {tcfg.time_column: t_utc, tcfg.tag_column: sig.tag, tcfg.value_column: raw})
            else:
                wide_at.setdefault(sig.table, {tcfg.time_column: t_utc})[sig.column] = raw
        for key, row in wide_at.items():
            wide_rows.setdefault(key, []).append(row)
    count = 0
    try:
        if create:
            metadata.create_all(engine)
        with engine.begin() as conn:
            for key, batch in long_rows.items():
                conn.execute(sa.insert(tables[key]), batch)
                count += len(batch)
            for key, batch in wide_rows.items():
                cols = {c for row in batch for c in row}
                full = [{c: row.get(c) for c in cols} for row in batch]
                conn.execute(sa.insert(tables[key]), full)
                count += len(full)
    except SQLAlchemyError as err:
        raise storage_error(err, "write_measurements", engine) from err
    return count
