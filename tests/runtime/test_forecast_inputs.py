"""``runtime.forecast_sources.ForecastInputs`` over scripted sources (no network): the refresh
schedule, the fetch budget, Retry-After, each fallback with its values, the states logged once,
seeding from the archive, and ``forecast_skill``."""

from __future__ import annotations

import time
from datetime import UTC, datetime, timedelta

import numpy as np
import pandas as pd
import pytest
import structlog
from structlog.testing import capture_logs

from adapters.forecast import SqlForecastArchive
from adapters.historian_sql import make_engine
from prosumer_daemon.errors import InputError
from prosumer_daemon.forecasting.builder import History
from prosumer_daemon.forecasting.carbon import CarbonForecaster
from prosumer_daemon.ports import ForecastFetchError, ForecastSeries
from prosumer_daemon.runtime.forecast_sources import (
    AnnotatedAudit,
    ForecastInputs,
    SourcePolicy,
    forecast_skill,
    plan_level,
)
from tests.support.fakes import FakeAudit

T0 = datetime(2026, 3, 2, 12, 0, tzinfo=UTC)
Q = timedelta(minutes=15)
N = 96


def diurnal(t: datetime, mean: float, amp: float) -> float:
    """A daily cosine, highest at 14:00 UTC."""
    h = t.hour + t.minute / 60
    return mean + amp * np.cos(2 * np.pi * (h - 14) / 24)


class Scripted:
    """A ForecastSource whose answers the test sets: ``fail`` (an exception), ``sleep_s``,
    ``hours`` of forecast from the start, values from ``fn``."""

    def __init__(self, name, quantities, fn, hours=48.0, history=None):
        self.name, self.quantities, self.fn, self.hours = name, quantities, fn, hours
        self.fail: Exception | None = None
        self.sleep_s = 0.0
        self.calls: list[datetime] = []
        if history is not None:
            self.history = history

    def fetch(self, start_utc, horizon_h, now_utc, deadline_s):
        self.calls.append(now_utc)
        if self.sleep_s:
            time.sleep(self.sleep_s)
        if self.fail is not None:
            raise self.fail
        times = tuple(start_utc + k * Q for k in range(int(self.hours * 4)))
        return ForecastSeries(self.name, now_utc, times,
                              {q: tuple(self.fn(q, t) for t in times) for q in self.quantities})


def weather_fn(q, t):
    return diurnal(t, 5.0, 4.0) if q == "t_amb_c" else max(0.0, diurnal(t, 50.0, 200.0))


def history_of(days=8, t0=T0, fn=weather_fn) -> History:
    idx = pd.date_range(t0 - timedelta(days=days), t0, freq=Q)
    h = History(idx)
    for t in idx[:-1]:
        h.put(t.to_pydatetime(), t_amb_c=fn("t_amb_c", t) + 1.0,
              ghi_w_per_m2=fn("ghi_w_per_m2", t))
    return h


def make(weather=None, carbon=None, *, w_policy=None, c_policy=None, budget=2.0, archive=None):
    weather = weather or Scripted("wx", ("t_amb_c", "ghi_w_per_m2"), weather_fn)
    carbon = carbon or Scripted("ci", ("ci_g_per_kwh",), lambda q, t: diurnal(t, 120, 30))
    w_policy = w_policy or SourcePolicy(timedelta(hours=1), timedelta(hours=6), 5.0)
    c_policy = c_policy or SourcePolicy(timedelta(minutes=15), timedelta(hours=3), 5.0)
    inputs = ForecastInputs({"weather": (weather, w_policy), "carbon": (carbon, c_policy)},
                            archive=archive, fetch_budget_s=budget,
                            logger=structlog.get_logger("test"))
    return inputs, weather, carbon


def test_refresh_schedule_and_cache():
    inputs, w, c = make()
    hist = history_of()
    for k in range(6):
        table = inputs.table(T0 + k * Q, N, hist)
    assert w.calls == [T0, T0 + 4 * Q]  # hourly
    assert c.calls == [T0 + k * Q for k in range(6)]  # every cycle
    t = T0 + 5 * Q
    expected = [diurnal(t + k * Q, 120, 30) for k in range(N)]
    np.testing.assert_allclose(table["ci_g_per_kwh"], expected)
    # the weather of cycle 6 is the forecast issued at cycle 5 (T0 + 1 h), not re-fetched
    np.testing.assert_allclose(table["t_amb_c"], [weather_fn("t_amb_c", t + k * Q)
                                                  for k in range(N)])
    assert inputs.status()["weather"]["issued_utc"] == "2026-03-02T13:00:00Z"
    assert inputs.degraded_inputs() == {}


def test_weather_outage_cache_then_shift_then_climatology_logged_once():
    w = Scripted("wx", ("t_amb_c", "ghi_w_per_m2"), weather_fn, hours=30.0)
    inputs, w, c = make(w, w_policy=SourcePolicy(timedelta(hours=1), timedelta(hours=10), 5.0))
    hist = history_of(t0=T0 + timedelta(hours=11))
    inputs.table(T0, N, hist)
    w.fail = ForecastFetchError("open-meteo: unreachable (ConnectError)", "unreachable")
    with capture_logs() as logs:
        # 8 h later the 30-h forecast covers 22 h of the horizon: the rest shifted by a day
        tab = inputs.table(T0 + timedelta(hours=8), N, hist)
        for k in range(1, 4):
            inputs.table(T0 + timedelta(hours=8) + k * Q, N, hist)
        st = inputs.status()["weather"]
        assert st["state"] == "stale" and "shifted by 1 d" in st["using"], st
        t8 = T0 + timedelta(hours=8)
        got = tab["t_amb_c"].to_numpy()
        assert got[0] == pytest.approx(weather_fn("t_amb_c", t8))
        beyond = t8 + 90 * Q  # past the forecast's end (T0 + 30 h): its value a day before
        assert got[90] == pytest.approx(weather_fn("t_amb_c", beyond - timedelta(days=1)))
        # past the maximum age (10 h): climatology from the historian (measured = forecast + 1)
        late = T0 + timedelta(hours=11)
        tab = inputs.table(late, N, hist)
        inputs.table(late + Q, N, history_of(t0=late + Q))
    clim = [weather_fn("t_amb_c", late + k * Q) + 1.0 for k in range(N)]
    np.testing.assert_allclose(tab["t_amb_c"], clim, atol=1e-9)
    assert list(tab.columns) == ["t_amb_c", "ghi_w_per_m2", "ci_g_per_kwh"]
    events = [(e["event"], e["source"]) for e in logs if e["event"].startswith("source_")]
    assert events == [("source_lost", "forecast:weather"), ("source_degraded", "forecast:weather")]
    assert set(inputs.degraded_inputs()) == {"weather"}
    assert plan_level("mpc", inputs.degraded_inputs()) == "mpc (degraded inputs: weather)"
    w.fail = None
    with capture_logs() as logs:
        inputs.table(late + 2 * Q, N, history_of(t0=late + 2 * Q))
    assert [e["event"] for e in logs if e["event"].startswith("source_")] == ["source_recovered"]
    assert inputs.degraded_inputs() == {}


def test_carbon_falls_back_on_its_recorded_history():
    """Three days of recorded intensity with a daily pattern: the fallback is the profile plus
    the last anomaly decaying, exactly what CarbonForecaster's history mode computes."""
    def pattern(t):
        return diurnal(t, 120.0, 30.0)

    def history(now_utc, deadline_s):
        times = tuple(now_utc - timedelta(days=3) + k * Q for k in range(3 * 96))
        return ForecastSeries("ci", now_utc, times, {"ci_g_per_kwh": tuple(
            pattern(t) + (15.0 if t >= now_utc - timedelta(hours=1) else 0.0) for t in times)},
            kind="observed")

    c = Scripted("ci", ("ci_g_per_kwh",), lambda q, t: pattern(t), history=history)
    inputs, w, c = make(carbon=c, c_policy=SourcePolicy(
        timedelta(minutes=15), timedelta(hours=1), 5.0, history_every=timedelta(hours=1)))
    hist = history_of(t0=T0 + timedelta(hours=2))
    inputs.table(T0, N, hist)
    c.fail = ForecastFetchError("electricity-maps: HTTP 401, the token was refused",
                                "unauthorized")
    t = T0 + timedelta(hours=2)  # forecast 2 h old > 1 h
    tab = inputs.table(t, N, hist)
    obs = {tt: v for tt, v in inputs.inputs["carbon"].observed.items() if tt < t}
    series = pd.Series(obs).reindex(pd.date_range(min(obs), t - Q, freq=Q))
    expected = CarbonForecaster(mode="history", profile_days=3).forecast(t, series, N)
    np.testing.assert_allclose(tab["ci_g_per_kwh"], expected)
    assert tab["ci_g_per_kwh"].iloc[0] > pattern(t) + 5  # the anomaly carries over at first
    d = inputs.degraded_inputs()
    assert set(d) == {"carbon"} and d["carbon"].startswith("history profile of 3 d")


def test_carbon_with_nothing_to_fall_back_on_is_an_error():
    c = Scripted("ci", ("ci_g_per_kwh",), lambda q, t: 100.0)
    c.fail = ForecastFetchError("electricity-maps: unreachable", "unreachable")
    inputs, *_ = make(carbon=c)
    with pytest.raises(InputError, match="no forecast from ci within 3 h and no recorded "
                                         "history .*unreachable"):
        inputs.table(T0, N, history_of())


def test_a_slow_source_costs_the_budget_only_and_is_taken_next_cycle():
    inputs, w, c = make(budget=0.3)
    hist = history_of(t0=T0 + Q)
    inputs.table(T0, N, hist)
    c.sleep_s = 1.0
    t = time.perf_counter()
    inputs.table(T0 + Q, N, hist)
    assert time.perf_counter() - t < 0.6
    st = inputs.status()["carbon"]
    assert st["state"] == "stale" and st["problem"].startswith("slow"), st
    assert st["issued_utc"] == "2026-03-02T12:00:00Z"
    time.sleep(1.0)
    c.sleep_s = 0.0
    inputs.table(T0 + 2 * Q, N, history_of(t0=T0 + 2 * Q))
    st = inputs.status()["carbon"]
    assert st["state"] == "ok" and st["issued_utc"] == "2026-03-02T12:15:00Z"  # the late one


def test_retry_after_is_honoured():
    inputs, w, c = make()
    hist = history_of(t0=T0 + timedelta(hours=2))
    inputs.table(T0, N, hist)
    c.fail = ForecastFetchError("HTTP 429", "rate_limited", retry_after_s=3600)
    for k in range(1, 7):
        inputs.table(T0 + k * Q, N, hist)
    assert c.calls == [T0, T0 + Q, T0 + 5 * Q]  # nothing asked within the hour after the 429


def test_the_archive_keeps_every_forecast_and_seeds_a_restart(tmp_path):
    arch = SqlForecastArchive(make_engine(f"sqlite:///{tmp_path / 'fc.sqlite'}"))
    inputs, w, c = make(archive=arch)
    hist = history_of(t0=T0 + timedelta(hours=1))
    for k in range(3):
        inputs.table(T0 + k * Q, N, hist)
    rows = arch.rows(T0, T0 + timedelta(days=3), "ci")
    assert len({r[2] for r in rows}) == 3 and len(rows) == 3 * 48 * 4
    assert len({r[2] for r in arch.rows(T0, T0 + timedelta(days=3), "wx")}) == 1
    # a restart with both services down: the archived forecasts, not the fallbacks
    inputs2, w2, c2 = make(archive=arch)
    w2.fail = c2.fail = ForecastFetchError("down", "unreachable")
    tab = inputs2.table(T0 + 4 * Q, N, hist)
    st = inputs2.status()
    assert st["carbon"]["issued_utc"] == "2026-03-02T12:30:00Z"
    assert st["weather"]["issued_utc"] == "2026-03-02T12:00:00Z"
    assert inputs2.degraded_inputs() == {}
    t = T0 + 4 * Q
    np.testing.assert_allclose(tab["ci_g_per_kwh"], [diurnal(t + k * Q, 120, 30)
                                                     for k in range(N)])


def test_a_restart_with_one_table_for_both_inputs_gives_each_its_own_columns(tmp_path):
    """The shipped default: weather and carbon from the same table (one source name). Seeded
    from the archive after a restart, each input takes only its own quantities."""
    arch = SqlForecastArchive(make_engine(f"sqlite:///{tmp_path / 'fc.sqlite'}"))

    def both(q, t):
        return diurnal(t, 120, 30) if q == "ci_g_per_kwh" else weather_fn(q, t)

    def sources():
        return (Scripted("table", ("t_amb_c", "ghi_w_per_m2"), both),
                Scripted("table", ("ci_g_per_kwh",), both))

    hist = history_of(t0=T0 + timedelta(hours=1))
    inputs, _, _ = make(*sources(), archive=arch)
    inputs.table(T0, N, hist)
    w2, c2 = sources()
    inputs2, _, _ = make(w2, c2, archive=arch)
    w2.fail = c2.fail = ForecastFetchError("down", "unreachable")
    tab = inputs2.table(T0 + Q, N, hist)
    assert sorted(tab.columns) == ["ci_g_per_kwh", "ghi_w_per_m2", "t_amb_c"]


def test_audit_records_say_what_the_forecasts_were_made_of():
    inputs, w, c = make()
    audit = AnnotatedAudit(FakeAudit(), inputs)
    inputs.table(T0, N, history_of())
    from prosumer_daemon.ports import AuditRecord

    audit.append(AuditRecord("c1", T0, {"fallback_level": "mpc"}))
    rec = audit.records[-1].payload
    assert rec["fallback_level"] == "mpc"
    assert rec["forecast_inputs"]["degraded"] == {}
    assert rec["forecast_inputs"]["sources"]["weather"]["service"] == "wx"


def test_forecast_skill_per_lead_time():
    rows = [("wx", "t_amb_c", T0, T0 + k * Q, 10.0 + k) for k in range(8)]  # leads 0–1.75 h
    rows += [("wx", "t_amb_c", T0 + Q, T0 + Q, 11.5)]
    measured = {"t_amb_c": {T0 + k * Q: 10.0 + k + (1.0 if k >= 4 else 0.0) for k in range(8)}}
    out = forecast_skill(rows, measured)
    assert out == [
        {"source": "wx", "quantity": "t_amb_c", "lead_h": 0.0, "n": 5, "mae": 0.1,
         "rmse": pytest.approx(np.sqrt(0.25 / 5)), "bias": 0.1},
        {"source": "wx", "quantity": "t_amb_c", "lead_h": 1.0, "n": 4, "mae": 1.0, "rmse": 1.0,
         "bias": -1.0}]
