"""``prosumer-daemon forecast`` (fetch once from every source: table, JSON, PNG; exit 1 when a
source failed) and ``prosumer-daemon forecast-skill`` (MAE/RMSE per lead time from the archive
against the historian's weather and the recorded carbon intensity)."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from adapters.forecast import SqlForecastArchive
from adapters.historian_sql import make_engine
from prosumer_daemon.cli import app
from prosumer_daemon.ports import ForecastSeries
from prosumer_daemon.runtime.scheduler import current_slot
from tests.integration.test_run_service import fill_historian, shifted_inputs
from tests.support.forecast_servers import LAT, LON, ElectricityMapsServer, OpenMeteoServer

REPO = Path(__file__).resolve().parents[2]
TOKEN = "em-Cli-token-3e3e3e3e"
Q = timedelta(minutes=15)


def daemon_yaml(tmp_path: Path, om_url: str, em_url: str) -> Path:
    (tmp_path / "token").write_text(TOKEN)
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text(yaml.safe_dump({
        "site": str(REPO / "config/site.example.yaml"),
        "historian": str(REPO / "config/historian.example.yaml"),
        "points": [str(REPO / "config/points/plc-opcua.example.yaml")],
        "forecasts": {
            "weather": {"source": "open-meteo", "latitude": LAT, "longitude": LON,
                        "base_url": om_url, "retries": 0,
                        "pv_arrays": [{"name": "roof", "tilt_deg": 30, "azimuth_deg": 0}]},
            "carbon": {"source": "electricity-maps", "zone": "CH", "token_file": "token",
                       "base_url": em_url, "retries": 0},
            "archive": "forecasts.sqlite"}}))
    return cfg


def test_forecast_prints_a_table_per_source_and_writes_json_png(tmp_path):
    now = datetime.now(UTC)
    ref = shifted_inputs(now)
    with OpenMeteoServer(ref) as om, ElectricityMapsServer(ref, TOKEN) as em:
        em.now = current_slot(now)
        cfg = daemon_yaml(tmp_path, om.url, em.url)
        out, png = tmp_path / "fc.json", tmp_path / "fc.png"
        res = CliRunner().invoke(app, ["forecast", "--config", str(cfg), "--json", str(out),
                                       "--png", str(png)])
        assert res.exit_code == 0, res.output
        em.mode = "expired"
        bad = CliRunner().invoke(app, ["forecast", "--config", str(cfg)])
    text = res.output
    assert "weather: open-meteo (forecast) — ok" in text
    assert "carbon: electricity-maps (forecast) — ok" in text
    assert "carbon: electricity-maps (observed) — ok" in text
    assert "gti_w_per_m2.roof" in text and ", 48 h:" in text
    assert TOKEN not in text and TOKEN not in bad.output
    doc = json.loads(out.read_text())
    by = {(s["input"], s["kind"]): s for s in doc["sources"]}
    assert by[("weather", "forecast")]["horizon_h"] == 48
    assert by[("carbon", "observed")]["horizon_h"] == 24
    assert by[("weather", "forecast")]["units"]["t_amb_c"] == "°C"
    assert png.stat().st_size > 10_000
    assert bad.exit_code == 1
    assert "carbon: electricity-maps (forecast) — unauthorized: electricity-maps: HTTP 401" \
        in bad.output


def test_forecast_skill_per_lead_time(tmp_path, monkeypatch):
    now = datetime.now(UTC)
    ref = shifted_inputs(now)
    base = current_slot(now) - timedelta(hours=12)
    url = f"sqlite:///{tmp_path / 'historian.sqlite'}"
    fill_historian(url, ref, base)  # measured t_amb_c = the reference, up to base + 1 h
    monkeypatch.setenv("PROSUMER_HISTORIAN_URL", url)
    for var in ("PROSUMER_HISTORIAN_PASSWORD", "PROSUMER_HISTORIAN_CREDENTIALS"):
        monkeypatch.delenv(var, raising=False)
    cfg = daemon_yaml(tmp_path, "http://127.0.0.1:9", "http://127.0.0.1:9")
    arch = SqlForecastArchive(make_engine(f"sqlite:///{tmp_path / 'forecasts.sqlite'}"))
    issued = base - timedelta(hours=6)
    times = tuple(issued + k * Q for k in range(24))  # 6 h of forecast, leads 0–5.75 h
    temp = [float(ref["t_amb_c"][t]) for t in times]
    arch.store(ForecastSeries("open-meteo", issued, times, {
        "t_amb_c": tuple(v + 1.0 + (0.5 if k >= 12 else 0.0) for k, v in enumerate(temp))}))
    ci = [float(ref["ci_g_per_kwh"][t]) for t in times]
    arch.store(ForecastSeries("electricity-maps", issued, times, {"ci_g_per_kwh": tuple(ci)}))
    arch.store(ForecastSeries("electricity-maps", base, times, {
        "ci_g_per_kwh": tuple(v + 2.0 for v in ci)}, kind="observed"))
    out = tmp_path / "skill.json"
    res = CliRunner().invoke(app, ["forecast-skill", "--config", str(cfg), "--since",
                                   f"{issued:%Y-%m-%dT%H:%M:%SZ}", "--lead-step-h", "3",
                                   "--json", str(out)])
    assert res.exit_code == 0, res.output
    scores = json.loads(out.read_text())["scores"]
    by = {(s["source"], s["quantity"], s["lead_h"]): s for s in scores}
    assert set(by) == {("open-meteo", "t_amb_c", 0.0), ("open-meteo", "t_amb_c", 3.0),
                       ("electricity-maps", "ci_g_per_kwh", 0.0),
                       ("electricity-maps", "ci_g_per_kwh", 3.0)}
    assert by[("open-meteo", "t_amb_c", 0.0)]["mae"] == pytest.approx(1.0)
    assert by[("open-meteo", "t_amb_c", 3.0)]["rmse"] == pytest.approx(1.5)
    assert by[("open-meteo", "t_amb_c", 3.0)]["n"] == 12
    assert by[("electricity-maps", "ci_g_per_kwh", 0.0)]["bias"] == pytest.approx(-2.0)
    assert "open-meteo" in res.output and "RMSE" in res.output
    # no archive configured: a clear error
    doc = yaml.safe_load(cfg.read_text())
    doc["forecasts"].pop("archive")
    cfg.write_text(yaml.safe_dump(doc))
    res = CliRunner().invoke(app, ["forecast-skill", "--config", str(cfg), "--since",
                                   "2026-01-01T00:00:00Z"])
    assert res.exit_code == 2 and "forecasts.archive is not set" in res.output
