"""A scenario with its own input tables (issue 13 item 1): synthetic CSVs of another year, other
steps and another time zone run end to end; bad tables are refused naming file, time and value."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from prosumer_daemon.app import simulate
from prosumer_daemon.errors import DataError
from prosumer_daemon.simulation.scenario_data import read_series

REPO = Path(__file__).resolve().parents[2]
TZ = "America/New_York"


def _write_tables(d, start_local: str, days: int):
    t0 = pd.Timestamp(start_local, tz=TZ)
    # weather: 5-min steps, naive local times (the scenario's data.timezone)
    w = pd.date_range(t0, periods=days * 288, freq="5min")
    hour = (w.hour + w.minute / 60).to_numpy()
    pd.DataFrame({"time": w.tz_localize(None).strftime("%Y-%m-%dT%H:%M:%S"),
                  "t_amb_c": 2 + 4 * np.sin((hour - 9) / 24 * 2 * np.pi),
                  "ghi_w_per_m2": np.clip(500 * np.sin((hour - 7) / 10 * np.pi), 0, None)}
                 ).to_csv(d / "weather.csv", index=False)
    # carbon: hourly, ISO times with an offset
    c = pd.date_range(t0, periods=days * 24, freq="h")
    pd.DataFrame({"time": [t.isoformat() for t in c],
                  "ci_g_per_kwh": 300 + 100 * np.cos(c.hour.to_numpy() / 24 * 2 * np.pi)}
                 ).to_csv(d / "carbon.csv", index=False)
    # load: 15-min, UTC with Z
    q = pd.date_range(t0.tz_convert("UTC"), periods=days * 96, freq="15min")
    pd.DataFrame({"time": q.strftime("%Y-%m-%dT%H:%M:%SZ"), "p_fix_kw": 0.35 + 0.1 * (
        q.hour.to_numpy() % 6 == 0)}).to_csv(d / "load.csv", index=False)
    # hot water: 30-min totals
    h = pd.date_range(t0, periods=days * 48, freq="30min")
    pd.DataFrame({"time": [t.isoformat() for t in h],
                  "dhw_draw_l": np.where(np.isin(h.hour, [7, 19]), 20.0, 0.0)}
                 ).to_csv(d / "hot_water.csv", index=False)
    ev = [(t0 + timedelta(days=k, hours=18), t0 + timedelta(days=k + 1, hours=7), 8.0)
          for k in range(days - 1)]
    pd.DataFrame({"arrival": [a.isoformat() for a, _, _ in ev],
                  "departure": [b.isoformat() for _, b, _ in ev],
                  "trip_kwh": [k for *_, k in ev]}).to_csv(d / "ev.csv", index=False)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    d = tmp_path_factory.mktemp("own")
    _write_tables(d, "2023-02-01", 9)
    (d / "own.yaml").write_text(yaml.safe_dump({
        "name": "own-2023", "timezone": TZ, "start": "2023-02-06", "days": 1,
        "history_start": "2023-02-03", "site": str(REPO / "config/site.example.yaml"),
        "twin": str(REPO / "config/twin.example.yaml"), "seed": 3,
        "data": {"weather": "weather.csv", "carbon": "carbon.csv", "load": "load.csv",
                 "hot_water": "hot_water.csv", "ev_sessions": "ev.csv", "timezone": TZ}}))
    return d


@pytest.mark.slow
def test_a_scenario_from_other_data_runs_end_to_end(scenario, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # works from any folder: the tables are next to the scenario
    doc = simulate(str(scenario / "own.yaml"), ("mpc", "baseline"), tmp_path / "out")
    assert doc["scenario"]["start_utc"].startswith("2023-02-06T05:00")  # local midnight, EST
    for name in ("mpc", "baseline"):
        k = doc["controllers"][name]["kpis"]
        assert k["cycles"] == 96 and k["emission_kg"] > 0
    ts = pd.read_csv(tmp_path / "out" / "mpc" / "timeseries.csv")
    # the carbon the run saw is the table's, hour by hour (the 15-min values repeat it)
    first = datetime(2023, 2, 6, 5, tzinfo=UTC)
    assert ts["ci_g_per_kwh"].iloc[0] == pytest.approx(300 + 100 * np.cos(0))
    assert pd.Timestamp(ts["start_utc"].iloc[0]) == pd.Timestamp(first)


def test_finer_steps_average_and_draws_add_up(scenario):
    w = read_series(scenario / "weather.csv", "weather", TZ)
    raw = pd.read_csv(scenario / "weather.csv")
    assert w["t_amb_c"].iloc[0] == pytest.approx(raw["t_amb_c"].iloc[:3].mean())
    hw = read_series(scenario / "hot_water.csv", "hot_water", TZ)
    assert hw["dhw_draw_l"].sum() == pytest.approx(pd.read_csv(scenario / "hot_water.csv")[
        "dhw_draw_l"].sum())  # a 30-min total split over its two quarter hours


@pytest.mark.parametrize("edit, message", [
    (lambda df: df.drop(index=5), "gap or step change after"),
    (lambda df: df.assign(ghi_w_per_m2=df["ghi_w_per_m2"].where(df.index != 7, 9999.0)),
     r"ghi_w_per_m2 at .* \(row 9\): 9999.0 is not a number in \[0, 1500\]"),
    (lambda df: df.drop(columns=["t_amb_c"]), r"missing column\(s\) \['t_amb_c'\]"),
])
def test_bad_tables_are_refused_with_file_time_and_value(scenario, tmp_path, edit, message):
    df = edit(pd.read_csv(scenario / "weather.csv"))
    bad = tmp_path / "weather.csv"
    df.to_csv(bad, index=False)
    with pytest.raises(DataError, match=message) as err:
        read_series(bad, "weather", TZ)
    assert str(bad) in str(err.value)
