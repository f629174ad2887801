"""SqlHistorian and write_measurements on SQLite and PostgreSQL: latest values, per-signal
rejections with reasons, history ranges, UTC round-trips, database faults degrade per signal."""

from __future__ import annotations

import logging
import math
from datetime import UTC, datetime, timedelta, timezone

import pytest
import sqlalchemy as sa

from adapters.historian_sql import SqlHistorian, StorageError, parse_mapping, write_measurements
from tests.support import sql as sql_fixtures
from tests.support.sql import NOW, STEP, mapping_dict, steps

# fixtures shared with the other SQL adapter tests (no shared conftest: see tests.support.sql)
db_engine = sql_fixtures.db_engine
mapping = sql_fixtures.mapping
time_type = sql_fixtures.time_type

ALL = ["t_room_c.272", "t_room_c.273", "t_dhw_c", "ev_connected", "p_pv_kw", "t_amb_c",
       "ghi_w_per_m2"]


def _feed(engine, mapping, n=16):
    rows = []
    for i, t in enumerate(steps(n)):
        rows.append((t, {"t_room_c.272": 20.0 + 0.1 * i, "t_room_c.273": 20.0 + 0.1 * i,
                         "t_dhw_c": 55.0 - 0.2 * i, "p_pv_kw": -3.0, "t_amb_c": 10.0,
                         "ghi_w_per_m2": 300.0 + i}))
    write_measurements(engine, mapping, rows, create=True)


def test_latest_reads_every_signal_in_canonical_units(db_engine, mapping):
    _feed(db_engine, mapping)
    write_measurements(db_engine, mapping, [(NOW - STEP, {"ev_connected": True})])
    got = SqlHistorian(db_engine, mapping).latest(ALL, NOW)
    assert list(got) == ALL
    assert all(s.ok for s in got.values()), {k: s.problem for k, s in got.items()}
    assert got["t_room_c.272"].value == pytest.approx(21.5)
    assert got["t_room_c.272"].t_utc == NOW
    assert got["t_room_c.272"].t_utc.tzinfo is not None
    assert got["p_pv_kw"].value == pytest.approx(-3.0)  # stored as +3000 W
    assert got["t_amb_c"].value == pytest.approx(10.0)  # stored in K
    assert got["ev_connected"].value == 1.0 and got["ev_connected"].t_utc == NOW - STEP


def test_raw_storage_is_in_source_units(db_engine, mapping):
    _feed(db_engine, mapping, n=1)
    with db_engine.connect() as conn:
        raw = conn.execute(sa.text("SELECT value FROM measurements WHERE tag = 'PV.P'")).scalar()
        t_amb = conn.execute(sa.text("SELECT t_amb FROM weather")).scalar()
    assert raw == pytest.approx(3000.0) and t_amb == pytest.approx(283.15)


def test_each_fault_is_rejected_on_its_own_signal_with_a_reason(db_engine, mapping):
    _feed(db_engine, mapping)
    write_measurements(db_engine, mapping, [
        (NOW + timedelta(minutes=1), {"t_dhw_c": float("nan"), "p_pv_kw": -25.0,
                                      "ev_connected": 1}),
        (NOW - timedelta(hours=1), {"ev_connected": 1}),
    ])
    # R273: the last four samples equal → flat-lined (samples: 4)
    write_measurements(db_engine, mapping,
                       [(NOW + timedelta(minutes=k), {"t_room_c.273": 22.0}) for k in (1, 2, 3, 4)])
    hist = SqlHistorian(db_engine, mapping)
    got = hist.latest(ALL + ["nonexistent_kw"], NOW + timedelta(minutes=40))
    p = {k: s.problem for k, s in got.items()}
    assert p["t_room_c.272"].startswith("stale:") and "40min old" in p["t_room_c.272"]
    got = hist.latest(ALL + ["nonexistent_kw"], NOW + timedelta(minutes=5))
    p = {k: s.problem for k, s in got.items()}
    assert p["t_room_c.272"] == "" and got["t_room_c.272"].ok
    nan = "value is NULL" if db_engine.dialect.name == "sqlite" else "value is NaN"
    assert p["t_dhw_c"].startswith(nan)  # SQLite stores NaN as NULL
    assert got["t_dhw_c"].value is None and not got["t_dhw_c"].ok
    assert p["p_pv_kw"] == "out of range: -25 outside [-20, 0]"
    assert got["p_pv_kw"].value == pytest.approx(-25.0)
    assert p["t_room_c.273"].startswith("flat-lined: 22 for the last 4 samples")
    assert p["ev_connected"] == ""
    assert p["nonexistent_kw"] == "not in the historian mapping"
    assert got["t_amb_c"].ok and got["ghi_w_per_m2"].ok


def test_stale_and_missing_signals(db_engine, mapping):
    _feed(db_engine, mapping, n=4)
    hist = SqlHistorian(db_engine, mapping)
    got = hist.latest(["t_dhw_c", "ev_connected", "ghi_w_per_m2"], NOW + timedelta(minutes=31))
    assert got["t_dhw_c"].problem.startswith("stale: newest sample 2021-11-15T12:00:00+00:00")
    assert got["t_dhw_c"].value is not None and got["t_dhw_c"].t_utc == NOW
    assert got["ev_connected"].problem.startswith("no sample since")
    assert got["ghi_w_per_m2"].ok  # max_age 1h
    far = hist.latest(["t_dhw_c"], NOW + timedelta(days=3))
    assert far["t_dhw_c"].problem.startswith("no sample since")


def test_as_of_read_ignores_later_samples(db_engine, mapping):
    _feed(db_engine, mapping)
    got = SqlHistorian(db_engine, mapping).latest(["t_dhw_c"], NOW - 4 * STEP)
    assert got["t_dhw_c"].t_utc == NOW - 4 * STEP
    assert got["t_dhw_c"].value == pytest.approx(55.0 - 0.2 * 11)


def test_boolean_and_infinite_values(db_engine, mapping):
    write_measurements(db_engine, mapping, [(NOW, {"ev_connected": 0.5})], create=True)
    got = SqlHistorian(db_engine, mapping).latest(["ev_connected"], NOW)
    assert got["ev_connected"].problem == "not a boolean: 0.5 (expected 0 or 1)"
    write_measurements(db_engine, mapping, [(NOW + STEP, {"t_dhw_c": math.inf})])
    got = SqlHistorian(db_engine, mapping).latest(["t_dhw_c"], NOW + STEP)
    assert got["t_dhw_c"].problem == "value is not finite (inf)"


def test_flatline_by_duration(db_engine, mapping):
    times = steps(13)  # 3 h of identical values
    write_measurements(db_engine, mapping, [(t, {"t_room_c.272": 21.0}) for t in times],
                       create=True)
    hist = SqlHistorian(db_engine, mapping)
    got = hist.latest(["t_room_c.272"], NOW)
    assert got["t_room_c.272"].problem.startswith("flat-lined: 21 unchanged for 3h00min")
    # a change 2 h 45 min ago: constant for less than 3 h → accepted
    write_measurements(db_engine, mapping, [(times[0] + timedelta(minutes=5),
                                             {"t_room_c.272": 20.5})])
    assert hist.latest(["t_room_c.272"], NOW)["t_room_c.272"].ok


def test_wide_table_skips_null_cells(db_engine, mapping):
    write_measurements(db_engine, mapping, [
        (NOW - STEP, {"t_amb_c": 8.0, "ghi_w_per_m2": 100.0}),
        (NOW, {"ghi_w_per_m2": 120.0}),
    ], create=True)
    got = SqlHistorian(db_engine, mapping).latest(["t_amb_c", "ghi_w_per_m2"], NOW)
    assert got["t_amb_c"].value == pytest.approx(8.0) and got["t_amb_c"].t_utc == NOW - STEP
    assert got["ghi_w_per_m2"].value == 120.0 and got["ghi_w_per_m2"].t_utc == NOW


def test_latest_is_one_query_per_table(db_engine, mapping):
    _feed(db_engine, mapping)
    statements = []
    sa.event.listen(db_engine, "before_cursor_execute",
                    lambda conn, cur, stmt, *a: statements.append(stmt))
    SqlHistorian(db_engine, mapping).latest(ALL, NOW)
    selects = [s for s in statements if s.lstrip().upper().startswith("SELECT")
               and ("measurements" in s or "weather" in s)]
    assert len(selects) == 2, statements


def test_history_range_is_half_open_and_utc(db_engine, mapping, time_type):
    m = parse_mapping(mapping_dict(time_type))
    times = steps(8)
    write_measurements(db_engine, m, [(t, {"t_dhw_c": 50.0 + i, "ghi_w_per_m2": float(i)})
                                      for i, t in enumerate(times)], create=True)
    hist = SqlHistorian(db_engine, m)
    got = hist.history("t_dhw_c", times[2], times[5])
    assert got == [(times[2], 52.0), (times[3], 53.0), (times[4], 54.0)]
    assert all(t.utcoffset() == timedelta(0) for t, _ in got)
    wide = hist.history("ghi_w_per_m2", times[0], NOW + STEP)
    assert [v for _, v in wide] == [float(i) for i in range(8)]
    assert hist.history("t_dhw_c", NOW + STEP, NOW + 2 * STEP) == []
    with pytest.raises(KeyError):
        hist.history("nope", times[0], NOW)


def test_utc_round_trip_from_other_offsets(db_engine, time_type):
    m = parse_mapping(mapping_dict(time_type))
    zurich_winter = timezone(timedelta(hours=1))
    local = datetime(2021, 11, 15, 13, 0, 0, 123456, tzinfo=zurich_winter)  # = 12:00 UTC
    write_measurements(db_engine, m, [(local, {"t_dhw_c": 50.0})], create=True)
    hist = SqlHistorian(db_engine, m)
    got = hist.latest(["t_dhw_c"], NOW + STEP)["t_dhw_c"]
    assert got.t_utc == datetime(2021, 11, 15, 12, 0, 0, 123456, tzinfo=UTC)
    assert got.t_utc.tzinfo == UTC
    [(t, _)] = hist.history("t_dhw_c", NOW, NOW + STEP)
    assert t == NOW.replace(microsecond=123456) and t.tzinfo == UTC


def test_naive_times_are_refused(db_engine, mapping):
    hist = SqlHistorian(db_engine, mapping)
    with pytest.raises(ValueError, match="timezone-aware"):
        hist.latest(["t_dhw_c"], datetime(2021, 11, 15, 12))
    with pytest.raises(ValueError, match="timezone-aware"):
        write_measurements(db_engine, mapping, [(datetime(2021, 11, 15), {"t_dhw_c": 1.0})])


def test_database_fault_degrades_per_table_and_recovers(db_engine, mapping, caplog):
    caplog.set_level(logging.INFO, logger="adapters.historian_sql")
    hist = SqlHistorian(db_engine, mapping)  # tables do not exist yet
    got = hist.latest(ALL, NOW)
    assert all(s.problem.startswith("historian unavailable (table ") for s in got.values())
    hist.latest(ALL, NOW)
    assert sum("unavailable" in r.message for r in caplog.records) == 2  # once per table
    with pytest.raises(StorageError):
        hist.history("t_dhw_c", NOW - STEP, NOW)
    _feed(db_engine, mapping)
    assert hist.latest(["t_dhw_c"], NOW)["t_dhw_c"].ok
    assert any("available again" in r.message for r in caplog.records)
