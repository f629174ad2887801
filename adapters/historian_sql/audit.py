"""``SqlAuditStore``: the AuditStore port as one append-only SQL table of cycle records.

Touches one table (default ``prosumer_audit``; created if missing) through SQLAlchemy Core on any
engine (SQLite file by default, PostgreSQL, SQL Server). Columns: ``id`` (surrogate key),
``cycle_id`` (unique), ``t_utc`` (cycle time, naive UTC), ``recorded_utc``, ``payload`` (JSON
text: inputs summary, plan, envelope ref, setpoints written and read back, SolveReport, fallback
level, timings — whatever the cycle hands over) and ``payload_sha256``.

* **Idempotent on cycle_id**: appending a cycle_id that is already stored inserts nothing; a retry
  with the same payload is silent, a different payload is logged and the first record is kept.
* **Survives restarts**: a new store on the same database sees the old rows.
* **Retention**: with ``retention_days``, rows whose ``t_utc`` is older than that before the
  appended record's time are deleted on append; ``prune(now_utc)`` does it on demand.
* **Storage errors** (disk full, read-only, unreachable) raise ``StorageError`` with ``kind``.

Payload encoding: datetimes as ISO 8601, dataclasses as dicts, enums by value, tuples and sets as
lists, objects with ``tolist()`` (numpy) as lists, NaN/inf as null (strict JSON).
Public API: ``SqlAuditStore``, ``audit_table``, ``to_json``.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import logging
import math
from datetime import UTC, date, datetime, timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError, SQLAlchemyError

from adapters.historian_sql.connection import storage_error
from adapters.historian_sql.schema import UtcDateTime
from prosumer_daemon.ports import AuditRecord

log = logging.getLogger(__name__)


def _plain(obj: Any) -> Any:
    """``obj`` as plain JSON types (see the module docstring)."""
    if obj is None or isinstance(obj, bool | int | str):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, enum.Enum):
        return _plain(obj.value)
    if isinstance(obj, datetime | date):
        return obj.isoformat()
    if isinstance(obj, timedelta):
        return obj.total_seconds()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [_plain(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _plain(obj.tolist())
    if hasattr(obj, "item"):
        return _plain(obj.item())
    raise TypeError(f"cannot store {type(obj).__name__} in an audit payload")


def to_json(payload: Any) -> str:
    """Canonical strict JSON (sorted keys) of a payload."""
    return json.dumps(_plain(payload), sort_keys=True, separators=(",", ":"), allow_nan=False)


def audit_table(metadata: sa.MetaData, name: str, schema: str | None) -> sa.Table:
    return sa.Table(
        name, metadata,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("cycle_id", sa.String(128), nullable=False, unique=True),
        sa.Column("t_utc", UtcDateTime(), nullable=False, index=True),
        sa.Column("recorded_utc", UtcDateTime(), nullable=False),
        sa.Column("payload", sa.Text, nullable=False),
        sa.Column("payload_sha256", sa.String(64), nullable=False),
        schema=schema,
    )


class SqlAuditStore:
    """Append-only cycle records in one SQL table (the AuditStore port)."""

    def __init__(self, engine: sa.Engine, table: str = "prosumer_audit", *,
                 schema: str | None = None, retention_days: float | None = None,
                 create: bool = True):
        self.engine = engine
        self.retention_days = retention_days
        self.table = audit_table(sa.MetaData(), table, schema)
        if create:
            try:
                self.table.metadata.create_all(engine)
            except SQLAlchemyError as err:
                raise storage_error(err, "audit store set-up", engine) from err

    def __repr__(self) -> str:
        url = self.engine.url.render_as_string(hide_password=True)
        return f"SqlAuditStore({url}, table={self.table.name})"

    # -- AuditStore port ---------------------------------------------------------------------

    def append(self, record: AuditRecord) -> bool:
        """Store ``record`` unless its cycle_id is stored already; True if a row was inserted."""
        if record.t_utc.tzinfo is None:
            raise ValueError("AuditRecord.t_utc must be timezone-aware UTC")
        text = to_json(record.payload)
        digest = hashlib.sha256(text.encode()).hexdigest()
        row = {"cycle_id": record.cycle_id, "t_utc": record.t_utc, "payload": text,
               "payload_sha256": digest, "recorded_utc": datetime.now(UTC)}
        inserted = True
        try:
            with self.engine.begin() as conn:
                conn.execute(sa.insert(self.table), row)
        except IntegrityError:
            inserted = False
            self._on_duplicate(record.cycle_id, digest)
        except SQLAlchemyError as err:
            raise storage_error(err, f"audit append({record.cycle_id})", self.engine) from err
        if self.retention_days is not None:
            self.prune(record.t_utc)
        return inserted

    def last(self, n: int = 1) -> list[AuditRecord]:
        """The ``n`` newest records by cycle time, oldest of them first."""
        if n <= 0:
            return []
        return list(reversed(self._records(self.last_query(n), "audit last")))

    # -- more --------------------------------------------------------------------------------

    def page(self, offset: int = 0, limit: int = 100) -> list[AuditRecord]:
        """Records oldest first, skipping ``offset`` (for exports and reports)."""
        return self._records(self.page_query(offset, limit), "audit page")

    def last_query(self, n: int) -> sa.Select:
        """Newest ``n`` first (``TOP n`` on SQL Server, ``LIMIT`` elsewhere)."""
        c = self.table.c
        return (sa.select(c.cycle_id, c.t_utc, c.payload)
                .order_by(c.t_utc.desc(), c.id.desc()).limit(n))

    def page_query(self, offset: int, limit: int) -> sa.Select:
        """Oldest first (``OFFSET … FETCH`` on SQL Server 2012+, ``LIMIT … OFFSET`` elsewhere)."""
        c = self.table.c
        return (sa.select(c.cycle_id, c.t_utc, c.payload)
                .order_by(c.t_utc.asc(), c.id.asc()).offset(offset).limit(limit))

    def count(self) -> int:
        """Number of stored records."""
        try:
            with self.engine.connect() as conn:
                return int(conn.scalar(sa.select(sa.func.count()).select_from(self.table)))
        except SQLAlchemyError as err:
            raise storage_error(err, "audit count", self.engine) from err

    def prune(self, now_utc: datetime) -> int:
        """Delete records with ``t_utc`` older than ``retention_days`` before ``now_utc``."""
        if self.retention_days is None:
            return 0
        cutoff = now_utc - timedelta(days=self.retention_days)
        try:
            with self.engine.begin() as conn:
                result = conn.execute(sa.delete(self.table).where(self.table.c.t_utc < cutoff))
        except SQLAlchemyError as err:
            raise storage_error(err, "audit prune", self.engine) from err
        return result.rowcount or 0

    # -- internals ---------------------------------------------------------------------------

    def _records(self, q: sa.Select, operation: str) -> list[AuditRecord]:
        try:
            with self.engine.connect() as conn:
                rows = conn.execute(q).all()
        except SQLAlchemyError as err:
            raise storage_error(err, operation, self.engine) from err
        return [AuditRecord(cid, t, json.loads(p)) for cid, t, p in rows]

    def _on_duplicate(self, cycle_id: str, digest: str) -> None:
        c = self.table.c
        try:
            with self.engine.connect() as conn:
                stored = conn.scalar(sa.select(c.payload_sha256).where(c.cycle_id == cycle_id))
        except SQLAlchemyError as err:
            raise storage_error(err, f"audit append({cycle_id})", self.engine) from err
        if stored is None:  # not a duplicate after all: some other integrity violation
            raise storage_error(IntegrityError("append", None, Exception("integrity error")),
                                f"audit append({cycle_id})", self.engine)
        if stored != digest:
            log.warning("audit: cycle %s already recorded with a different payload; "
                        "keeping the first record", cycle_id)
