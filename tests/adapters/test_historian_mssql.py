"""SQL Server: no server runs here, so the queries are compiled with the ``mssql`` dialect and
checked (TOP, OFFSET … FETCH, DATETIMEOFFSET, UTC binding); the driver is smoke-loaded if
present."""

from __future__ import annotations

import importlib.util
from datetime import UTC, datetime, timedelta, timezone

import pytest
import sqlalchemy as sa
from sqlalchemy.dialects import mssql
from sqlalchemy.schema import CreateTable

from adapters.historian_sql.audit import SqlAuditStore
from adapters.historian_sql.connection import make_engine
from adapters.historian_sql.historian import history_query, latest_query
from adapters.historian_sql.mapping import parse_mapping
from adapters.historian_sql.schema import build_tables
from tests.support.sql import NOW, mapping_dict


def _dialect(version=(16, 0)):
    d = mssql.dialect()
    d.server_version_info = version
    d._setup_version_attributes()  # what initialize() does after connecting
    return d


def _sql(stmt, dialect=None) -> str:
    return " ".join(str(stmt.compile(dialect=dialect or _dialect())).split())


def _mapping(time_type="timestamptz"):
    return parse_mapping(mapping_dict(time_type))


def test_time_columns_are_datetimeoffset_or_datetime2():
    _, tables = build_tables(_mapping("timestamptz"))
    ddl = _sql(CreateTable(tables["meas"]))
    assert "ts DATETIMEOFFSET NOT NULL" in ddl and "value FLOAT NULL" in ddl
    _, tables = build_tables(_mapping("timestamp"))
    assert "ts DATETIME NOT NULL" in _sql(CreateTable(tables["weather"]))
    _, tables = build_tables(_mapping("iso_text"))
    assert "ts VARCHAR(32) NOT NULL" in _sql(CreateTable(tables["meas"]))


def test_wide_latest_uses_top():
    m = _mapping()
    _, tables = build_tables(m)
    sql = _sql(latest_query(m, "weather", tables["weather"], ["t_amb_c", "ghi_w_per_m2"], NOW))
    assert sql.startswith("SELECT TOP __[POSTCOMPILE_param_1] weather.ts, weather.ghi,")
    assert "ORDER BY weather.ts DESC" in sql and "LIMIT" not in sql


def test_long_latest_is_one_windowed_query():
    m = _mapping()
    _, tables = build_tables(m)
    sql = _sql(latest_query(m, "meas", tables["meas"], ["t_room_c.272", "t_dhw_c"], NOW))
    assert "row_number() OVER (PARTITION BY measurements.tag ORDER BY measurements.ts DESC)" in sql
    assert "measurements.tag IN (__[POSTCOMPILE_tag_1])" in sql
    assert sql.count("SELECT") == 2


def test_history_uses_top_and_audit_paging_uses_offset_fetch():
    m = _mapping()
    _, tables = build_tables(m)
    sql = _sql(history_query(m, tables["meas"], "t_dhw_c", NOW - timedelta(hours=1), NOW, 100))
    assert sql.startswith("SELECT TOP __[POSTCOMPILE_param_1]")
    assert "ORDER BY measurements.ts ASC" in sql
    store = SqlAuditStore(make_engine("sqlite://"))
    top = _sql(store.last_query(5))
    assert top.startswith("SELECT TOP __[POSTCOMPILE_param_1] prosumer_audit.cycle_id")
    q = store.page_query(20, 10)
    paged = _sql(q)
    assert paged.endswith("ORDER BY prosumer_audit.t_utc ASC, prosumer_audit.id ASC "
                          "OFFSET :param_1 ROWS FETCH FIRST :param_2 ROWS ONLY")
    assert "TOP" not in paged
    # SQL Server before 2012 has no OFFSET … FETCH: SQLAlchemy falls back to ROW_NUMBER()
    assert "mssql_rn" in _sql(q, _dialect((10, 50)))


def test_utc_binding_for_datetimeoffset_and_datetime():
    m = _mapping("timestamptz")
    _, tables = build_tables(m)
    ts_type = tables["meas"].c.ts.type
    d = _dialect()
    local = datetime(2021, 11, 15, 13, 0, tzinfo=timezone(timedelta(hours=1)))
    bound = ts_type.process_bind_param(local, d)
    assert bound == datetime(2021, 11, 15, 12, 0, tzinfo=UTC)  # DATETIMEOFFSET keeps +00:00
    naive_type = build_tables(_mapping("timestamp"))[1]["meas"].c.ts.type
    assert naive_type.process_bind_param(local, d) == datetime(2021, 11, 15, 12, 0)  # naive UTC
    back = ts_type.process_result_value(datetime(2021, 11, 15, 14, 0, tzinfo=timezone(
        timedelta(hours=2))), d)
    assert back == datetime(2021, 11, 15, 12, 0, tzinfo=UTC) and back.tzinfo == UTC


def _driver():
    for module in ("pyodbc", "mssql_python"):
        if importlib.util.find_spec(module) is not None:
            return module
    return None


@pytest.mark.skipif(_driver() is None, reason=(
    "no SQL Server driver importable: pyodbc (needs unixODBC + FreeTDS tdsodbc) and "
    "mssql-python are the optional extra [mssql]; the compiled-SQL checks above still run"))
def test_driver_loads_and_sqlalchemy_builds_an_engine():
    module = _driver()
    dialect = {"pyodbc": "mssql+pyodbc", "mssql_python": "mssql+mssqlpython"}[module]
    __import__(module)
    engine = sa.create_engine(f"{dialect}://prosumer@127.0.0.1:1/historian"
                              "?driver=FreeTDS&TrustServerCertificate=yes")
    assert engine.dialect.name == "mssql"
    engine.dispose()
