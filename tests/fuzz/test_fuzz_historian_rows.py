"""Fuzzing historian rows (issue 6, bad input): whatever a foreign writer left in the SQLite
historian — NaN, ±inf, huge numbers, NULL, text or blobs in value columns, odd timestamps — the
daemon's ``SqlHistorian.latest`` returns one ``Sample`` per requested signal and never raises;
an unusable value is a ``Sample`` with ``problem`` set (and ``ok`` false), never a NaN/inf value.
"""

from __future__ import annotations

import math
import tempfile
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
import sqlalchemy as sa
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adapters.historian_sql import (
    SqlHistorian,
    StorageError,
    make_engine,
    parse_mapping,
    write_measurements,
)
from adapters.historian_sql.schema import create_tables

NOW = datetime(2021, 11, 15, 12, 0, tzinfo=UTC)
FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _mapping(time_type: str):
    return parse_mapping({
        "tables": {
            "meas": {"name": "measurements", "layout": "long", "time_type": time_type},
            "weather": {"name": "weather", "layout": "wide", "time_type": time_type},
        },
        "signals": {
            "t_room_c.272": {"table": "meas", "tag": "R272.T", "max_age": "30min", "min": 5,
                             "max": 40, "flatline": {"duration": "3h"}},
            "t_dhw_c": {"table": "meas", "tag": "DHW.T", "max_age": "30min", "min": 5,
                        "max": 95, "flatline": {"samples": 3}},
            "ev_connected": {"table": "meas", "tag": "EV.plug", "boolean": True,
                             "max_age": "30min"},
            "p_pv_kw": {"table": "meas", "tag": "PV.P", "unit": "W", "scale": -1,
                        "max_age": "30min", "min": -20, "max": 0},
            "t_amb_c": {"table": "weather", "column": "t_amb", "unit": "K", "max_age": "1h",
                        "min": -40, "max": 50, "flatline": {"samples": 2}},
            "ghi_w_per_m2": {"table": "weather", "column": "ghi", "max_age": "1h", "min": 0,
                             "max": 1400},
        },
    })


MAPPINGS = {k: _mapping(k) for k in ("timestamp", "iso_text")}
SIGNALS = list(MAPPINGS["timestamp"].signals)
TAGS = ["R272.T", "DHW.T", "EV.plug", "PV.P", "OTHER"]
_DIR = Path(tempfile.mkdtemp(prefix="fuzz-historian-"))
_N = iter(range(10**9))

VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.none(), st.integers(-(2**63), 2**63 - 1),
    st.sampled_from([1e308, -1e308, 5e-324, 0.0, -0.0, 1.0, 22.0, 22.0, 300.0]),
    st.sampled_from(["abc", "", "nan", "inf", "-Infinity", "1e999", "22.5", " 1 ", "NULL"]),
    st.text(max_size=8), st.binary(max_size=8),
)
CANONICAL = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.none(),
                      st.sampled_from([1e308, -1e308, 22.0, 0.0, 1.0]))
OFFSETS = st.integers(-6 * 3600, 600).map(lambda s: timedelta(seconds=s))


def _ts_text(t: datetime, time_type: str) -> str:
    if time_type == "iso_text":
        return t.strftime("%Y-%m-%dT%H:%M:%S.%f+00:00")
    return t.strftime("%Y-%m-%d %H:%M:%S.%f")


TIMES = st.one_of(
    OFFSETS.map(lambda d: ("ok", NOW + d)),
    st.sampled_from([
        "garbage", "", "2021-13-45 99:99:99", "2021-11-15", "2021-11-15T11:59:00Z",
        "9999-12-31 23:59:59.999999", "0001-01-01 00:00:00", "2021-11-15 11:99:99",
        "2021-11-15T11:99:99+00:00", "2021-11-15 11:5"]).map(lambda s: ("raw", s)),
)


def _fresh_db(time_type: str):
    engine = make_engine(f"sqlite:///{_DIR / f'h{next(_N)}.db'}")
    create_tables(engine, MAPPINGS[time_type])
    return engine


def _check(samples: dict, now: datetime) -> None:
    assert list(samples) == SIGNALS + ["not_mapped_kw"]
    for name, s in samples.items():
        assert s.signal == name
        if s.ok:
            assert s.value is not None and math.isfinite(s.value), s
            assert s.t_utc is not None and s.t_utc.tzinfo is not None
        else:
            assert s.problem, s
        if s.value is not None:
            assert isinstance(s.value, float)


@FUZZ
@given(time_type=st.sampled_from(sorted(MAPPINGS)),
       long_rows=st.lists(st.tuples(TIMES, st.sampled_from(TAGS), VALUES), max_size=25),
       wide_rows=st.lists(st.tuples(TIMES, VALUES, VALUES), max_size=10),
       now_offset=OFFSETS)
def test_raw_rows_of_any_kind_give_samples_not_exceptions(time_type, long_rows, wide_rows,
                                                         now_offset):
    engine = _fresh_db(time_type)
    with engine.begin() as conn:  # a foreign writer: plain SQL, SQLite's dynamic typing
        for (kind, t), tag, value in long_rows:
            ts = _ts_text(t, time_type) if kind == "ok" else t
            conn.execute(sa.text("INSERT INTO measurements (ts, tag, value) VALUES (:t, :g, :v)"),
                         {"t": ts, "g": tag, "v": value})
        for (kind, t), t_amb, ghi in wide_rows:
            ts = _ts_text(t, time_type) if kind == "ok" else t
            conn.execute(sa.text("INSERT INTO weather (ts, t_amb, ghi) VALUES (:t, :a, :g)"),
                         {"t": ts, "a": t_amb, "g": ghi})
    now = NOW + now_offset
    hist = SqlHistorian(engine, MAPPINGS[time_type])
    _check(hist.latest([*SIGNALS, "not_mapped_kw"], now), now)
    for name in ("t_room_c.272", "ghi_w_per_m2"):  # history: finite values or a StorageError
        try:
            got = hist.history(name, now - timedelta(hours=8), now + timedelta(hours=1))
        except StorageError as err:
            assert "unreadable" in str(err)
        else:
            assert all(math.isfinite(v) and t.tzinfo is not None for t, v in got)
    engine.dispose()


@pytest.mark.parametrize("time_type", sorted(MAPPINGS))
def test_text_values_and_unparsable_timestamps_are_problems(time_type):
    """The two faults the fuzzing found (both raised ValueError out of ``latest`` before)."""
    engine = _fresh_db(time_type)
    bad_ts = "2021-11-15T11:99:99+00:00" if time_type == "iso_text" else "2021-11-15 11:99:99"
    with engine.begin() as conn:
        conn.execute(sa.text("INSERT INTO weather (ts, t_amb, ghi) VALUES (:t, 280.0, 'abc')"),
                     {"t": _ts_text(NOW, time_type)})
        conn.execute(sa.text("INSERT INTO measurements (ts, tag, value) VALUES (:t, 'R272.T', 21)"),
                     {"t": bad_ts})
    got = SqlHistorian(engine, MAPPINGS[time_type]).latest(["ghi_w_per_m2", "t_amb_c",
                                                            "t_room_c.272"], NOW)
    assert got["ghi_w_per_m2"].problem.startswith("value is not a number: 'abc'")
    assert got["t_amb_c"].ok
    assert got["t_room_c.272"].problem.startswith("unreadable rows in table measurements")
    engine.dispose()


@FUZZ
@given(rows=st.lists(st.tuples(OFFSETS, st.dictionaries(st.sampled_from(SIGNALS), CANONICAL,
                                                         min_size=1)), max_size=20),
       now_offset=OFFSETS)
def test_written_measurements_with_nan_inf_huge_none_give_samples(rows, now_offset):
    engine = _fresh_db("timestamp")
    mapping = MAPPINGS["timestamp"]
    write_measurements(engine, mapping, [(NOW + d, values) for d, values in rows])
    now = NOW + now_offset
    _check(SqlHistorian(engine, mapping).latest([*SIGNALS, "not_mapped_kw"], now), now)
    engine.dispose()
