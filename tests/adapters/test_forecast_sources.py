"""The forecast adapters against local servers in each service's documented format
(``tests.support.forecast_servers``, built from the shipped 2021 data): Open-Meteo (15-min and
hourly blocks, resampled exactly, GTI per array), Electricity Maps (forecast, history, token),
the table source, the HTTP client's timeouts / retries / Retry-After, every validation error,
and the forecast archive on SQLite and PostgreSQL."""

from __future__ import annotations

import math
import time
from datetime import UTC, datetime, timedelta

import numpy as np
import pandas as pd
import pytest

from adapters.forecast import (
    ElectricityMapsCarbon,
    OpenMeteoWeather,
    PvArray,
    SqlForecastArchive,
    TableSource,
)
from adapters.forecast.http import retry_after_s
from prosumer_daemon.ports import ForecastFetchError, ForecastSeries, ForecastSource
from prosumer_daemon.simulation.reference_data import DATA_END_UTC, load_inputs
from tests.support.forecast_servers import LAT, LON, ElectricityMapsServer, OpenMeteoServer
from tests.support.sql import db_engine  # noqa: F401 — the fixture

Q = timedelta(minutes=15)
TOKEN = "em-Adapter-token-77aa01"


@pytest.fixture(scope="module")
def ref() -> pd.DataFrame:
    """The shipped inputs moved by whole weeks to cover the next days."""
    now = datetime.now(UTC)
    weeks = math.ceil((now + timedelta(days=3) - DATA_END_UTC) / timedelta(days=7))
    data = load_inputs()
    data.index = data.index + weeks * timedelta(days=7)
    return data


@pytest.fixture(scope="module")
def t0() -> datetime:
    now = datetime.now(UTC)
    return now.replace(minute=now.minute - now.minute % 15, second=0, microsecond=0)


@pytest.fixture
def om(ref):
    with OpenMeteoServer(ref) as srv:
        yield srv


@pytest.fixture
def em(ref, t0):
    with ElectricityMapsServer(ref, TOKEN) as srv:
        srv.now = t0
        yield srv


@pytest.fixture
def token(tmp_path):
    p = tmp_path / "em-token"
    p.write_text(TOKEN + "\n")
    return p


def weather(om, **kw) -> OpenMeteoWeather:
    kw.setdefault("retries", 0)
    return OpenMeteoWeather(LAT, LON, base_url=om.url, timeout_s=kw.pop("timeout_s", 2.0), **kw)


# --- Open-Meteo ---------------------------------------------------------------------------


def test_open_meteo_15_min_values_are_the_reference_exactly(om, ref, t0):
    src = weather(om, arrays=[PvArray("roof", 30, 0), PvArray("east", 20, -90)])
    assert isinstance(src, ForecastSource)
    s = src.fetch(t0, 24, t0, 5.0)
    assert len(s.valid_utc) == 96 and s.valid_utc[0] == t0 and s.issued_utc == t0
    assert set(s.values) == {"t_amb_c", "ghi_w_per_m2", "dni_w_per_m2", "dhi_w_per_m2",
                             "gti_w_per_m2.roof", "gti_w_per_m2.east"}
    idx = pd.date_range(t0, periods=97, freq=Q)
    temp = ref["t_amb_c"].reindex(idx).to_numpy()
    # an instant at each quarter hour → the quarter's mean by the line between them
    np.testing.assert_allclose(s.values["t_amb_c"], (temp[:-1] + temp[1:]) / 2, atol=1e-9)
    # "preceding 15 min mean" labelled at the end → held on its own quarter
    np.testing.assert_allclose(s.values["ghi_w_per_m2"],
                               ref["ghi_w_per_m2"].reindex(idx[:-1]).round(1), atol=1e-9)
    assert s.units == {"t_amb_c": "°C", "ghi_w_per_m2": "W/m²", "dni_w_per_m2": "W/m²",
                       "dhi_w_per_m2": "W/m²", "gti_w_per_m2.roof": "W/m²",
                       "gti_w_per_m2.east": "W/m²"}
    # one request per plane: tilt/azimuth are per request; UTC and Celsius asked for
    assert len(om.queries) == 2
    q0, q1 = om.queries
    assert (q0["tilt"], q0["azimuth"], q1["tilt"], q1["azimuth"]) == ("30", "0", "20", "-90")
    assert q1["minutely_15"] == "global_tilted_irradiance"
    assert q0["timezone"] == "UTC" and q0["temperature_unit"] == "celsius"
    assert q0["start_minutely_15"] == f"{t0:%Y-%m-%dT%H:%M}"


def test_open_meteo_hourly_only_is_resampled_exactly(ref, t0):
    with OpenMeteoServer(ref, minutely=False) as srv:  # a model without 15-min data
        s = weather(srv).fetch(t0, 24, t0, 5.0)
    hours = pd.date_range(t0.replace(minute=0), periods=27, freq="h")
    temp = ref["t_amb_c"].reindex(hours)
    ghi = ref["ghi_w_per_m2"].resample("h").mean().reindex(hours)
    got = pd.Series(s.values["ghi_w_per_m2"], index=pd.DatetimeIndex(s.valid_utc))
    for t in got.index:  # the hour's mean held on each of its quarters
        assert got[t] == pytest.approx(round(ghi[t.floor("h")], 1), abs=1e-9)
    t = pd.Series(s.values["t_amb_c"], index=pd.DatetimeIndex(s.valid_utc))
    for ts in t.index[:8]:  # the line between the hourly instants, at the quarter's middle
        h = ts.floor("h")
        w = ((ts - h) / pd.Timedelta(minutes=60)) + 7.5 / 60
        assert t[ts] == pytest.approx(temp[h] + w * (temp[h + pd.Timedelta(hours=1)] - temp[h]))
    assert len(s.valid_utc) == 96


@pytest.mark.parametrize(("mode", "kind", "text"), [
    ("wrong_units", "units", "minutely_15_units.temperature_2m is '°F', expected '°C'"),
    ("kelvin", "units", "outside [-60, 60] °C (wrong unit?)"),
    ("malformed", "malformed", "the answer is not JSON"),
    ("nan", "malformed", "is nan, not a finite number"),
])
def test_open_meteo_refuses_bad_answers(om, t0, mode, kind, text):
    om.mode = mode
    with pytest.raises(ForecastFetchError) as exc:
        weather(om).fetch(t0, 24, t0, 5.0)
    assert exc.value.kind == kind and text in str(exc.value), str(exc.value)


def test_open_meteo_not_in_utc_is_refused(om, t0):
    src = weather(om)
    with pytest.raises(ForecastFetchError, match=r"not in UTC \(utc_offset_seconds=3600"):
        src.parse({"utc_offset_seconds": 3600, "timezone": "Europe/Berlin"}, ["temperature_2m"],
                  None)
    doc = {"utc_offset_seconds": 0, "minutely_15_units": {"time": "iso8601",
                                                          "temperature_2m": "°C"},
           "minutely_15": {"time": ["2026-01-01T00:00", "2026-01-01T00:30",
                                    "2026-01-01T00:15"], "temperature_2m": [1.0, 2.0, 3.0]}}
    with pytest.raises(ForecastFetchError, match=r"step 0:30:00"):
        OpenMeteoWeather(LAT, LON, resolution="minutely_15").parse(doc, ["temperature_2m"], None)
    doc["minutely_15"]["time"] = ["2026-01-01T00:00", "2026-01-01T00:15", "2026-01-01T00:15"]
    with pytest.raises(ForecastFetchError, match=r"time\[2\] .*not increasing"):
        OpenMeteoWeather(LAT, LON, resolution="minutely_15").parse(doc, ["temperature_2m"], None)
    doc["minutely_15"]["time"] = ["2026-01-01T00:00", "2026-01-01T00:15"]
    with pytest.raises(ForecastFetchError, match=r"temperature_2m has 3 values for 2 times"):
        OpenMeteoWeather(LAT, LON, resolution="minutely_15").parse(doc, ["temperature_2m"], None)


def test_open_meteo_partial_horizon(om, t0):
    om.mode, om.partial_h = "partial", 6.0
    s = weather(om).fetch(t0, 24, t0, 5.0)
    assert s.end_utc == t0 + timedelta(hours=5.75)  # the last pair of instants before the cut
    om.partial_h = 0.5
    with pytest.raises(ForecastFetchError, match=r"covers 0.25 h .* at least 1 h") as exc:
        weather(om).fetch(t0, 24, t0, 5.0)
    assert exc.value.kind == "horizon"


def test_http_retries_server_errors_then_gives_up(om, t0):
    om.mode = "error"
    src = weather(om, retries=2, backoff_s=0.05)
    with pytest.raises(ForecastFetchError, match=r"HTTP 500: internal error") as exc:
        src.fetch(t0, 24, t0, 5.0)
    assert exc.value.kind == "http" and len(om.requests) == 3  # 1 + 2 retries


def test_http_rate_limit_is_not_waited_out_past_the_budget(om, t0):
    om.mode, om.retry_after_s = "rate_limited", 3600
    src = weather(om, retries=2)
    t = time.perf_counter()
    with pytest.raises(ForecastFetchError, match=r"HTTP 429, rate limited \(Retry-After 3600") \
            as exc:
        src.fetch(t0, 24, t0, 5.0)
    assert time.perf_counter() - t < 1.0
    assert exc.value.kind == "rate_limited" and exc.value.retry_after_s == 3600
    assert len(om.requests) == 1
    om.retry_after_s = 0  # a short Retry-After fits the budget: retried, still limited
    with pytest.raises(ForecastFetchError):
        src.fetch(t0, 24, t0, 5.0)
    assert len(om.requests) == 1 + 3


def test_http_slow_answer_and_outage_stay_within_the_budget(om, t0):
    om.mode, om.delay_s = "slow", 3.0
    src = weather(om, timeout_s=0.3, retries=1, backoff_s=0.05)
    t = time.perf_counter()
    with pytest.raises(ForecastFetchError, match="no answer within 0.3 s") as exc:
        src.fetch(t0, 24, t0, 5.0)
    assert exc.value.kind == "timeout" and time.perf_counter() - t < 1.5
    t = time.perf_counter()
    with pytest.raises(ForecastFetchError) as exc:  # the total budget is smaller still
        weather(om, timeout_s=2.0, retries=3).fetch(t0, 24, t0, 0.4)
    assert exc.value.kind == "timeout" and time.perf_counter() - t < 1.0
    om.stop()
    with pytest.raises(ForecastFetchError, match="unreachable") as exc:
        src.fetch(t0, 24, t0, 5.0)
    assert exc.value.kind == "unreachable"


def test_retry_after_header_forms():
    now = datetime(2026, 1, 1, 12, 0, tzinfo=UTC)
    assert retry_after_s("120") == 120.0
    assert retry_after_s("Thu, 01 Jan 2026 12:05:00 GMT", now) == 300.0
    assert retry_after_s("soon") is None and retry_after_s(None) is None


# --- Electricity Maps ---------------------------------------------------------------------


def test_electricity_maps_forecast_and_history(em, token, ref, t0):
    src = ElectricityMapsCarbon("CH", token, base_url=em.url)
    s = src.fetch(t0, 24, t0, 5.0)
    assert em.headers["auth-token"] == TOKEN  # the token in the header, never in the URL
    assert "auth-token" not in str(em.queries) and TOKEN not in str(em.queries)
    assert em.queries[0] == {"zone": "CH", "emissionFactorType": "lifecycle"}
    assert s.issued_utc == t0  # updatedAt
    assert s.valid_utc[0] == t0 and len(s.valid_utc) == 96
    hourly = ref["ci_g_per_kwh"].resample("h").mean()
    for t, v in zip(s.valid_utc, s.values["ci_g_per_kwh"], strict=True):
        assert v == pytest.approx(round(hourly[pd.Timestamp(t).floor("h")], 2), abs=1e-9)
    h = src.history(t0, 5.0)
    assert h.kind == "observed" and len(h.valid_utc) == 96
    assert h.valid_utc[-1] == t0.replace(minute=0) - Q
    assert h.values["ci_g_per_kwh"][-1] == pytest.approx(
        round(hourly[pd.Timestamp(t0.replace(minute=0)) - pd.Timedelta(hours=1)], 2))


@pytest.mark.parametrize(("mode", "kind", "text"), [
    ("expired", "unauthorized", "HTTP 401, the token was refused"),
    ("wrong_units", "units", "unit 'lbCO2eq/MWh', expected 'gCO2eq/kWh'"),
    ("malformed", "malformed", "not JSON"),
    ("nan", "malformed", "carbonIntensity is nan"),
    ("rate_limited", "rate_limited", "HTTP 429"),
])
def test_electricity_maps_refuses_bad_answers(em, token, t0, mode, kind, text):
    em.mode = mode
    with pytest.raises(ForecastFetchError) as exc:
        ElectricityMapsCarbon("CH", token, base_url=em.url, retries=0).fetch(t0, 24, t0, 5.0)
    assert exc.value.kind == kind and text in str(exc.value), str(exc.value)
    assert TOKEN not in str(exc.value)


def test_electricity_maps_zone_type_and_horizon_checks(em, token, t0):
    src = ElectricityMapsCarbon("CH", token, base_url=em.url)
    with pytest.raises(ForecastFetchError, match="answer is for zone 'DE'"):
        src._check_zone({"zone": "DE"})
    direct = ElectricityMapsCarbon("CH", token, base_url=em.url, emission_factor_type="direct")
    with pytest.raises(ForecastFetchError, match="emissionFactorType is 'lifecycle', asked for "
                                                 "'direct'"):
        direct._points({"history": [{"carbonIntensity": 1, "datetime": "2026-01-01T00:00Z",
                                     "emissionFactorType": "lifecycle"}]}, "history")
    with pytest.raises(ForecastFetchError, match="has no time zone"):
        src._points({"forecast": [{"carbonIntensity": 1, "datetime": "2026-01-01T00:00"}]},
                    "forecast")
    em.mode, em.partial_h = "partial", 0
    with pytest.raises(ForecastFetchError, match="array is empty"):
        src.fetch(t0, 24, t0, 5.0)
    (token).write_text("")
    with pytest.raises(ForecastFetchError, match="token file .* is empty") as exc:
        src.fetch(t0, 24, t0, 5.0)
    assert exc.value.kind == "unauthorized"


def test_a_server_echoing_the_token_is_scrubbed(token, t0):
    import httpx

    def echo(request):
        return httpx.Response(400, json={"message": f"bad token {request.headers['auth-token']}"})

    src = ElectricityMapsCarbon("CH", token, transport=httpx.MockTransport(echo))
    with pytest.raises(ForecastFetchError) as exc:
        src.fetch(t0, 24, t0, 5.0)
    assert TOKEN not in str(exc.value) and "***" in str(exc.value)


# --- the table source --------------------------------------------------------------------


def test_table_source_rereads_the_file_when_it_changes(tmp_path, ref, t0):
    path = tmp_path / "forecasts.csv"
    part = ref.loc[t0: t0 + timedelta(hours=30), ["t_amb_c", "ghi_w_per_m2", "ci_g_per_kwh"]]
    part.rename_axis("time_utc").to_csv(path)
    src = TableSource(path, ("t_amb_c", "ghi_w_per_m2"))
    s = src.fetch(t0, 24, t0, 1.0)
    assert len(s.valid_utc) == 96
    np.testing.assert_allclose(s.values["t_amb_c"], part["t_amb_c"].iloc[:96])
    (part.iloc[:20]).rename_axis("time_utc").to_csv(path)  # the job writes a shorter one
    import os
    os.utime(path, (time.time() + 5, time.time() + 5))
    assert len(src.fetch(t0, 24, t0, 1.0).valid_utc) == 20
    path.write_text("time_utc,t_amb_c\n")
    os.utime(path, (time.time() + 10, time.time() + 10))
    with pytest.raises(ForecastFetchError, match="missing column.*ghi_w_per_m2"):
        src.fetch(t0, 24, t0, 1.0)


# --- the archive ------------------------------------------------------------------------


def test_archive_is_keyed_and_idempotent(db_engine, t0):  # noqa: F811
    arch = SqlForecastArchive(db_engine)
    times = tuple(t0 + k * Q for k in range(8))
    s = ForecastSeries("open-meteo", t0, times, {"t_amb_c": tuple(float(k) for k in range(8)),
                                                 "ghi_w_per_m2": (0.0,) * 8})
    assert arch.store(s) == 16
    assert arch.store(s) == 0  # the same issue twice: one copy
    later = ForecastSeries("open-meteo", t0 + Q, times[1:], {"t_amb_c": (9.0,) * 7})
    assert arch.store(later) == 7
    obs = ForecastSeries("electricity-maps", t0, times[:2], {"ci_g_per_kwh": (100.0, 101.0)},
                         kind="observed")
    arch.store(obs)
    rows = arch.rows(t0 + Q, t0 + 2 * Q, "open-meteo")
    assert rows == [("open-meteo", "ghi_w_per_m2", t0, t0 + Q, 0.0),
                    ("open-meteo", "t_amb_c", t0, t0 + Q, 1.0),
                    ("open-meteo", "t_amb_c", t0 + Q, t0 + Q, 9.0)]
    assert all(r[2].tzinfo is not None for r in rows)
    assert arch.rows(t0, t0 + 8 * Q, kind="observed") == [
        ("electricity-maps", "ci_g_per_kwh", t0, t0, 100.0),
        ("electricity-maps", "ci_g_per_kwh", t0, t0 + Q, 101.0)]
