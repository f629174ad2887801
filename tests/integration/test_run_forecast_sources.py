"""``run`` with weather and carbon from services (issue 14, must show): the production service
(``serve`` on real scheduler slots, as ``test_run_service``) with Open-Meteo and Electricity Maps
served locally in their documented formats (``tests.support.forecast_servers``), no forecast
table. Forecasts are refreshed on their schedules, cached between refreshes and archived; with
the weather server stopped the cycle still plans at level ``mpc`` on the last forecast and says
so once; with both stopped for longer than their maximum age the plan level, the audit record
and ``status.json`` say which inputs are degraded.

And the fault matrix on the production ``Cycle`` (the in-memory fakes of
``tests.support.cycle``, the real sources over HTTP): outage, slow answer, malformed body,
wrong units, partial horizon, expired token, 429 — the cycle plans at level ``mpc`` every time
and its forecast phase never waits on the network longer than the budget."""

from __future__ import annotations

import json
import sqlite3
import time
from datetime import UTC, datetime, timedelta

import pandas as pd
import pytest
import structlog
import yaml

from adapters.forecast import ElectricityMapsCarbon, OpenMeteoWeather
from prosumer_daemon.domain.timegrid import QUARTER_HOUR as SLOT
from prosumer_daemon.forecasting.builder import ForecastBuilder, ForecastSettings
from prosumer_daemon.runtime.forecast_source import HistorianForecasts
from prosumer_daemon.runtime.forecast_sources import ForecastInputs, SourcePolicy
from prosumer_daemon.runtime.scheduler import current_slot
from tests.integration.test_run_service import Service, run, shifted_inputs
from tests.support import cycle as cyc
from tests.support.forecast_servers import LAT, LON, ElectricityMapsServer, OpenMeteoServer

TOKEN = "em-Test-token-5c1f0e9a"
site = cyc.site


@pytest.fixture(autouse=True)
def _reset_logging():
    yield
    structlog.reset_defaults()  # serve() configured JSON logging onto this test's stderr


def _events(err: str, name: str) -> list[dict]:
    """The JSON log lines of event ``name`` (two threads' lines may share a line of stderr:
    every object on a line is read)."""
    out, dec = [], json.JSONDecoder()
    for line in err.splitlines():
        i = line.find("{")
        while i >= 0 and f'"{name}"' in line[i:]:
            try:
                doc, end = dec.raw_decode(line, i)
            except ValueError:
                break
            if doc.get("event") == name:
                out.append(doc)
            i = line.find("{", end)
    return out


@pytest.mark.slow
def test_run_with_forecast_services(tmp_path, monkeypatch, capfd):
    """Five real slots: weather every 15 min (max age 30 min), carbon every 30 min (max age
    15 min). Cycle 1 fetches both; 2 refreshes the weather, the carbon from the cache; the
    weather server stops; 3 and 4 plan on the last weather forecast (3 refreshes the carbon);
    the carbon server stops; 5: both past their maximum age."""
    svc = Service(tmp_path, monkeypatch)
    ref = shifted_inputs(svc.now)
    (tmp_path / "em-token").write_text(TOKEN + "\n")
    om, em = OpenMeteoServer(ref).start(), ElectricityMapsServer(ref, TOKEN).start()
    em.now = svc.base  # the service's clock follows the cycles' slots (accelerated time)
    seen: dict[int, dict] = {}

    def on_status(n):
        em.now = svc.base + n * SLOT
        seen[n] = {"om": list(om.requests), "em": list(em.requests)}
        if n == 2:
            om.stop()   # weather down from cycle 3
        elif n == 3:
            em.stop()   # carbon down from cycle 4

    async def body(stack):
        await svc.start(stack)
        doc = yaml.safe_load(svc.config.read_text())
        doc.pop("forecast_table")  # the services alone
        doc["forecasts"] = {
            "weather": {"source": "open-meteo", "latitude": LAT, "longitude": LON,
                        "base_url": om.url, "refresh_min": 15, "max_age_h": 0.5,
                        "timeout_s": 1, "retries": 1,
                        "pv_arrays": [{"name": "roof", "tilt_deg": 30, "azimuth_deg": 0}]},
            "carbon": {"source": "electricity-maps", "zone": "CH", "token_file": "em-token",
                       "base_url": em.url, "refresh_min": 30, "max_age_h": 0.25,
                       "timeout_s": 1, "retries": 1},
            "fetch_budget_s": 3, "archive": "forecasts.sqlite"}
        svc.config.write_text(yaml.safe_dump(doc))
        return await svc.serve(5, on_status)

    try:
        assert run(body) == 5
    finally:
        om.stop()
        em.stop()
    err = capfd.readouterr().err
    assert TOKEN not in err

    # refreshed on their schedules, cached in between
    fc, hist = "/v3/carbon-intensity/forecast", "/v3/carbon-intensity/history"
    assert seen[1] == {"om": ["/v1/forecast"], "em": [fc, hist]}
    assert seen[2] == {"om": ["/v1/forecast"] * 2, "em": [fc, hist]}  # carbon from the cache
    assert seen[3]["em"] == [fc, hist, fc]  # 30 min: carbon refreshed

    payloads = svc.audit()
    assert [p["fallback_level"] for p in payloads] == ["mpc"] * 5, [p["reason"] for p in payloads]
    fi = [p["forecast_inputs"] for p in payloads]
    # cycle 1 plans on the services' values: the carbon of the first hour is Electricity Maps'
    ci_hour = float(ref["ci_g_per_kwh"].loc[svc.base.replace(minute=0):].iloc[:4].mean())
    assert payloads[0]["inputs"]["forecasts"]["ci_g_per_kwh_first"] == pytest.approx(ci_hour,
                                                                                      abs=0.01)
    for k in (0, 1):
        assert {v["state"] for v in fi[k]["sources"].values()} == {"ok"}, fi[k]
        assert fi[k]["degraded"] == {}
    # weather stopped (cycles 3, 4): the last forecast (cycle 2's), still mpc, not degraded
    for k in (2, 3):
        w = fi[k]["sources"]["weather"]
        assert w["state"] == "stale" and w["using"].startswith("forecast issued "), w
        assert w["issued_utc"] == f"{svc.base + SLOT:%Y-%m-%dT%H:%M:%S}Z"
        assert w["problem"].startswith("unreachable"), w
        assert fi[k]["degraded"] == {}
    assert fi[3]["sources"]["carbon"]["state"] == "ok"  # not due: nobody noticed the outage
    # cycle 5: the weather forecast is 45 min old > 30, the carbon 30 > 15
    assert set(fi[4]["degraded"]) == {"weather", "carbon"}
    assert fi[4]["degraded"]["weather"].startswith("climatology of the last 7 d")
    assert fi[4]["degraded"]["carbon"].startswith("history profile of 1 d + persistence")

    st = json.loads((tmp_path / "status.json").read_text())
    assert st["fallback_level"] == "mpc"
    assert st["plan_level"] == "mpc (degraded inputs: carbon, weather)"
    assert set(st["degraded_inputs"]) == {"carbon", "weather"}
    assert st["forecast_sources"]["weather"]["state"] == "degraded"
    assert st["forecast_sources"]["carbon"]["state"] == "degraded"
    status = [d for d in svc.datagrams if d.startswith("STATUS=")]
    assert status[-1].endswith(": mpc (degraded inputs: carbon, weather)")
    assert status[-2].endswith(": mpc")

    # logged once per state change, not every cycle
    lost = [e["source"] for e in _events(err, "source_lost")]
    degraded = [e["source"] for e in _events(err, "source_degraded")]
    assert lost.count("forecast:weather") == 1 and lost.count("forecast:carbon") == 1, lost
    assert degraded.count("forecast:weather") == 1 and degraded.count("forecast:carbon") == 1
    assert not [e for e in _events(err, "source_recovered")
                if e["source"].startswith("forecast")]

    # archived: (source, quantity, issue time, valid time)
    with sqlite3.connect(tmp_path / "forecasts.sqlite") as db:
        rows = db.execute("select source, kind, count(distinct issued_utc), count(*) from "
                          "prosumer_forecasts group by source, kind").fetchall()
    by = {(s, k): (issues, n) for s, k, issues, n in rows}
    assert by[("open-meteo", "forecast")][0] == 2  # cycles 1 and 2
    assert by[("open-meteo", "forecast")][1] >= 2 * 5 * (48 - 2) * 4  # 5 quantities, ~48 h
    assert by[("electricity-maps", "forecast")][0] == 2  # cycles 1 and 3
    assert by[("electricity-maps", "observed")][1] == 96  # the last 24 h on 15 min


# --- the fault matrix on the production Cycle ----------------------------------------------


def _cycle_with_sources(site, ref, om, em, tmp_path, budget_s=1.0, fallback=None):
    from tests.support.fakes import FakeHistorian

    class Historian(FakeHistorian):
        def history(self, signal, start_utc, end_utc):
            if signal not in ref.columns:
                return []
            part = ref[signal].loc[start_utc: end_utc - SLOT].dropna()
            return [(t.to_pydatetime(), float(v)) for t, v in part.items()]

    cycle, hist, *_ = cyc.make(site)
    h = Historian(site)
    cycle.historian = h
    (tmp_path / "tok").write_text(TOKEN)
    weather = OpenMeteoWeather(LAT, LON, base_url=om.url, timeout_s=0.5, retries=1,
                               backoff_s=0.1)
    carbon = ElectricityMapsCarbon("CH", tmp_path / "tok", base_url=em.url, timeout_s=0.5,
                                   retries=1, backoff_s=0.1)
    inputs = ForecastInputs({
        "weather": (weather, SourcePolicy(timedelta(minutes=15), timedelta(hours=6), 3.0)),
        "carbon": (carbon, SourcePolicy(timedelta(minutes=15), timedelta(hours=3), 3.0,
                                        history_every=timedelta(hours=1),
                                        fallback_value=fallback))},
        fetch_budget_s=budget_s)
    builder = ForecastBuilder(site, ForecastSettings().for_table(), 0, pd.DataFrame(), [])
    cycle.forecast_source = HistorianForecasts(builder, h, inputs=inputs)
    return cycle, inputs


FAULTS = ["outage", "slow", "malformed", "wrong_units", "kelvin", "partial", "expired",
          "rate_limited", "nan", "error"]


@pytest.fixture(scope="module")
def ref_now():
    now = datetime.now(UTC)
    return shifted_inputs(now), current_slot(now)


@pytest.mark.parametrize("fault", FAULTS)
def test_cycle_plans_through_every_fault(fault, site, tmp_path, ref_now):
    ref, t0 = ref_now
    with OpenMeteoServer(ref) as om, ElectricityMapsServer(ref, TOKEN) as em:
        em.now = t0
        cycle, inputs = _cycle_with_sources(site, ref, om, em, tmp_path, budget_s=0.5)
        first = cyc.run(cycle, t0)
        assert first.level == "mpc", first.reason
        assert {v["state"] for v in inputs.status().values()} == {"ok"}
        for srv in (om, em):
            srv.mode, srv.delay_s, srv.partial_h = fault, 3.0, 6.0
        if fault == "outage":
            om.stop()
            em.stop()
        em.now = t0 + SLOT
        t = time.perf_counter()
        res = cyc.run(cycle, t0 + SLOT)
        wall = time.perf_counter() - t
        assert res.level == "mpc", res.reason
        # the budget, plus the build as the first (fault-free) cycle took it on this machine, with
        # slack: far below the 3-s delay of a slow server
        build_s = first.timings_s["forecast"]
        assert res.timings_s["forecast"] < 0.5 + 1.5 * build_s + 0.5, (res.timings_s, build_s)
        st = inputs.status()
        if fault == "partial":  # a shorter forecast is still a forecast
            # 6 h of values from the first time asked: the quarter hours up to 5.75 h from t0
            assert st["weather"]["state"] == "ok" and st["weather"]["horizon_h"] == 5.75, st
            assert "climatology for the last 18.25 h" in st["weather"]["using"]
            t1 = t0 + SLOT  # Electricity Maps: 6 hourly values from the hour of t1
            rest_h = 24 - (t1.replace(minute=0) + timedelta(hours=6) - t1) / timedelta(hours=1)
            assert f"history profile of 1 d + persistence for the last {rest_h:g} h" in \
                st["carbon"]["using"]
            assert res.forecasts.n == 96 and res.forecasts.ci_g_per_kwh.min() > 0
        else:
            hit = {"kelvin": {"weather"}, "expired": {"carbon"}}.get(fault, {"weather", "carbon"})
            for k in ("weather", "carbon"):
                assert st[k]["state"] == ("stale" if k in hit else "ok"), (k, st[k])
                assert st[k]["using"].startswith("forecast issued"), st[k]
        kinds = {"outage": "unreachable", "slow": "slow", "malformed": "malformed",
                 "wrong_units": "units", "kelvin": "units", "expired": "unauthorized",
                 "rate_limited": "rate_limited", "nan": "malformed", "error": "http"}
        if fault in kinds:
            assert st["weather" if fault != "expired" else "carbon"]["problem"].startswith(
                kinds[fault]), st
        if fault == "rate_limited":  # Retry-After 3600 s: not asked again before then
            retry = t0 + SLOT + timedelta(hours=1)
            assert st["carbon"]["next_try_utc"] == f"{retry:%Y-%m-%dT%H:%M:%S}Z"
            n = len(em.requests)
            cyc.run(cycle, t0 + 2 * SLOT)
            assert len(em.requests) == n
        assert wall < 10


def test_cold_start_with_expired_token_plans_on_the_fallback_constant(site, tmp_path, ref_now):
    """No forecast ever and no history (401 on both endpoints): the configured constant keeps
    the MPC running; carbon is reported degraded."""
    ref, t0 = ref_now
    with OpenMeteoServer(ref) as om, ElectricityMapsServer(ref, "another-token") as em:
        cycle, inputs = _cycle_with_sources(site, ref, om, em, tmp_path, fallback=120.0)
        res = cyc.run(cycle, t0)
    assert res.level == "mpc", res.reason
    assert inputs.degraded_inputs() == {
        "carbon": "constant 120 g/kWh (fallback_ci_g_per_kwh) (no forecast yet)"}
    assert res.forecasts.ci_g_per_kwh[0] == 120.0
    assert inputs.status()["carbon"]["problem"].startswith("unauthorized")
