"""SqlAuditStore on SQLite and PostgreSQL: append, idempotency on cycle_id, restart, retention,
storage faults (read-only for real, disk full injected at the adapter) as typed errors."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from enum import Enum

import pytest
import sqlalchemy as sa

from adapters.historian_sql import SqlAuditStore, StorageError, make_engine
from adapters.historian_sql.audit import to_json
from prosumer_daemon.ports import AuditRecord
from tests.support import sql as sql_fixtures
from tests.support.sql import NOW, STEP

# fixtures shared with the other SQL adapter tests (no shared conftest: see tests.support.sql)
db_engine = sql_fixtures.db_engine


class Level(Enum):
    MPC = "mpc"


@dataclass(frozen=True)
class Report:
    status: str
    wall_s: float
    gap: float


def record(i: int, **extra) -> AuditRecord:
    payload = {"inputs": {"t_room_c.272": 21.0 + i}, "plan": [1.0, 2.0],
               "setpoints": {"written": {"sh_kw": 2.0}, "read_back": {"sh_kw": 2.0}},
               "solve": Report("optimal", 0.12, float("nan")), "fallback": Level.MPC,
               "timings_s": {"read": 0.01}, "envelope_ref": f"env-{i}", **extra}
    return AuditRecord(f"cycle-{i:04d}", NOW + i * STEP, payload)


def test_append_and_last(db_engine):
    store = SqlAuditStore(db_engine)
    assert store.last(3) == []
    for i in range(5):
        assert store.append(record(i)) is True
    last = store.last(2)
    assert [r.cycle_id for r in last] == ["cycle-0003", "cycle-0004"]
    assert last[-1].t_utc == NOW + 4 * STEP and last[-1].t_utc.tzinfo == UTC
    p = last[-1].payload
    assert p["solve"] == {"status": "optimal", "wall_s": 0.12, "gap": None}  # NaN → null
    assert p["fallback"] == "mpc" and p["inputs"] == {"t_room_c.272": 25.0}
    assert [r.cycle_id for r in store.page(1, 2)] == ["cycle-0001", "cycle-0002"]
    assert store.count() == 5


def test_a_retry_of_the_same_cycle_does_not_duplicate(db_engine, caplog):
    store = SqlAuditStore(db_engine)
    assert store.append(record(1)) is True
    assert store.append(record(1)) is False
    assert store.append(AuditRecord("cycle-0001", NOW, {"different": True})) is False
    assert store.count() == 1
    assert store.last(1)[0].payload["envelope_ref"] == "env-1"  # the first record is kept
    assert any("different payload" in r.message for r in caplog.records
               if r.levelno == logging.WARNING)


def test_survives_a_restart(db_engine):
    SqlAuditStore(db_engine).append(record(7))
    db_engine.dispose()
    again = SqlAuditStore(db_engine)
    assert [r.cycle_id for r in again.last(5)] == ["cycle-0007"]
    assert again.append(record(7)) is False


def test_restart_on_a_new_engine(tmp_path):
    url = f"sqlite:///{tmp_path / 'audit.db'}"
    SqlAuditStore(make_engine(url)).append(record(1))
    assert SqlAuditStore(make_engine(url)).last(1)[0].cycle_id == "cycle-0001"


def test_retention_deletes_old_rows_on_append(db_engine):
    store = SqlAuditStore(db_engine, retention_days=2)
    old = AuditRecord("old", NOW - timedelta(days=3), {})
    edge = AuditRecord("edge", NOW - timedelta(days=2), {})
    store.append(old)
    store.append(edge)
    assert store.count() == 2  # pruning is relative to the appended record's time
    store.append(AuditRecord("now", NOW, {}))
    assert [r.cycle_id for r in store.last(10)] == ["edge", "now"]
    assert store.prune(NOW + timedelta(days=5)) == 2
    assert SqlAuditStore(db_engine).prune(NOW) == 0  # no retention set: nothing deleted


def test_payload_must_be_json_serialisable():
    assert to_json({"b": 1, "a": datetime(2021, 1, 1, tzinfo=UTC)}) == \
        '{"a":"2021-01-01T00:00:00+00:00","b":1}'
    with pytest.raises(TypeError, match="cannot store object"):
        to_json({"x": object()})


def _inject(engine, message: str):
    """Make every INSERT/DELETE fail in the driver with ``message`` (as a full disk does)."""
    dbapi = engine.dialect.loaded_dbapi

    def fail(conn, cursor, statement, *args):
        if statement.lstrip().upper().startswith(("INSERT", "DELETE")):
            raise dbapi.OperationalError(message)

    sa.event.listen(engine, "before_cursor_execute", fail)


def test_disk_full_is_a_typed_error(db_engine):
    store = SqlAuditStore(db_engine)
    store.append(record(1))
    msg = ("database or disk is full" if db_engine.dialect.name == "sqlite"
           else "could not extend file: No space left on device")
    _inject(db_engine, msg)
    with pytest.raises(StorageError) as info:
        store.append(record(2))
    assert info.value.kind == "disk_full" and "audit append(cycle-0002)" in str(info.value)
    assert isinstance(info.value.__cause__, sa.exc.OperationalError)
    assert [r.cycle_id for r in store.last(5)] == ["cycle-0001"]  # reads still work


def test_read_only_database_is_a_typed_error(db_engine, tmp_path):
    SqlAuditStore(db_engine).append(record(1))
    if db_engine.dialect.name == "sqlite":
        ro = make_engine(f"sqlite:///file:{db_engine.url.database}?mode=ro&uri=true")
    else:
        ro = make_engine(db_engine.url)

        @sa.event.listens_for(ro, "connect")
        def _read_only(dbapi_conn, _record):
            with dbapi_conn.cursor() as cur:
                cur.execute("SET default_transaction_read_only = on")
            dbapi_conn.commit()

    store = SqlAuditStore(ro)  # the table exists: set-up needs no write
    assert store.last(1)[0].cycle_id == "cycle-0001"
    with pytest.raises(StorageError) as info:
        store.append(record(2))
    assert info.value.kind == "read_only"
    ro.dispose()


def test_unreachable_database_is_a_typed_error(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'missing-dir' / 'audit.db'}")
    with pytest.raises(StorageError) as info:
        SqlAuditStore(engine)
    assert info.value.kind == "unavailable"
