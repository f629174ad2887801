"""Fixtures shared by the SQL historian and audit tests (import them into a test module:
``db_engine = sql_fixtures.db_engine`` after
``from tests.support import sql as sql_fixtures``).

``db_engine`` runs each test on SQLite (a temporary file, always) and on PostgreSQL at
``$PROSUMER_TEST_PG_URL`` (start one with ``tools/pg_ci.sh``). Without that variable the
PostgreSQL cases skip locally, but fail when ``CI=true``: in CI a missing server is an error.
Every table is dropped after each PostgreSQL test.
"""

from __future__ import annotations

import os
from datetime import UTC, datetime, timedelta

import pytest
import sqlalchemy as sa

from adapters.historian_sql.connection import make_engine
from adapters.historian_sql.mapping import parse_mapping

NOW = datetime(2021, 11, 15, 12, 0, tzinfo=UTC)
STEP = timedelta(minutes=15)
PG_ENV = "PROSUMER_TEST_PG_URL"


def pg_url() -> str | None:
    """The test server's URL, or skip (locally) / fail (CI=true) when there is none."""
    url = os.environ.get(PG_ENV)
    if url:
        return url
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true but ${PG_ENV} is not set: run tools/pg_ci.sh first "
                    "(a missing PostgreSQL is a failure in CI, not a skip)")
    pytest.skip(f"${PG_ENV} not set (run `eval \"$(bash tools/pg_ci.sh)\"`)")
    return None


def _drop_all(engine: sa.Engine) -> None:
    metadata = sa.MetaData()
    metadata.reflect(engine)
    metadata.drop_all(engine)


# one xdist group: every PostgreSQL case shares the test database (tables dropped per test)
@pytest.fixture(params=["sqlite", pytest.param("postgresql",
                                               marks=pytest.mark.xdist_group("postgresql"))])
def db_engine(request, tmp_path):
    """An empty database: SQLite file or the PostgreSQL test database."""
    if request.param == "sqlite":
        engine = make_engine(f"sqlite:///{tmp_path / 'historian.db'}")
        yield engine
        engine.dispose()
        return
    engine = make_engine(pg_url())
    try:
        with engine.connect() as conn:
            conn.execute(sa.text("SELECT 1"))
    except sa.exc.OperationalError as err:
        pytest.fail(f"PostgreSQL at ${PG_ENV} is not reachable: {type(err.orig).__name__}")
    _drop_all(engine)
    yield engine
    _drop_all(engine)
    engine.dispose()


def mapping_dict(time_type: str = "timestamp") -> dict:
    """A mapping with a long table (room temperatures, EV, PV) and a wide weather table."""
    return {
        "tables": {
            "meas": {"name": "measurements", "layout": "long", "time_type": time_type},
            "weather": {"name": "weather", "layout": "wide", "time_type": time_type},
        },
        "signals": {
            "t_room_c.272": {"table": "meas", "tag": "R272.T", "max_age": "30min",
                             "min": 5, "max": 40, "flatline": {"duration": "3h"}},
            "t_room_c.273": {"table": "meas", "tag": "R273.T", "max_age": "30min",
                             "min": 5, "max": 40, "flatline": {"samples": 4}},
            "t_dhw_c": {"table": "meas", "tag": "DHW.T", "max_age": "30min", "min": 5,
                        "max": 95},
            "ev_connected": {"table": "meas", "tag": "EV.plug", "boolean": True,
                             "max_age": "30min"},
            "p_pv_kw": {"table": "meas", "tag": "PV.P", "unit": "W", "scale": -1,
                        "max_age": "30min", "min": -20, "max": 0},
            "t_amb_c": {"table": "weather", "column": "t_amb", "unit": "K", "max_age": "1h",
                        "min": -40, "max": 50},
            "ghi_w_per_m2": {"table": "weather", "column": "ghi", "max_age": "1h",
                             "min": 0, "max": 1400},
        },
    }


@pytest.fixture(params=["timestamp", "timestamptz", "iso_text"])
def time_type(request):
    return request.param


@pytest.fixture
def mapping():
    return parse_mapping(mapping_dict())


def steps(n: int, end: datetime = NOW, step: timedelta = STEP) -> list[datetime]:
    """``n`` times ending at ``end`` (oldest first)."""
    return [end - (n - 1 - i) * step for i in range(n)]
