"""A short closed loop: twin history → identification → MPC and baseline for one day."""

from pathlib import Path

import pytest
import yaml

from prosumer_daemon.app import memory_field
from prosumer_daemon.config import load_site_config
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.simulation.experiment import run_experiment
from prosumer_daemon.simulation.scenario_config import load_scenario
from prosumer_daemon.simulation.twin import load_twin_config

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("scn")
    scn_file = d / "short.yaml"
    scn_file.write_text(yaml.safe_dump({
        "name": "short", "start": "2021-11-17", "days": 1, "history_start": "2021-11-14",
        "site": str(ROOT / "config/site.example.yaml"),
        "twin": str(ROOT / "config/twin.example.yaml"), "seed": 7}))
    scn = load_scenario(str(scn_file))
    site = load_site_config(scn.site_path)
    exp = run_experiment(scn, site, load_twin_config(scn.twin_path), ("mpc", "baseline"),
                         field=memory_field)
    return scn, site, exp


@pytest.mark.slow
def test_closed_loop_runs_and_keeps_physics(short_run):
    scn, site, exp = short_run
    for name, run in exp.runs.items():
        df = run.timeseries
        assert len(df) == 96, name
        k = run.kpis
        assert k["cycles"] == 96
        # the balance with the paper's signs on every step
        assert ((df["p_gtb_kw"] + df["p_btg_kw"] - df["p_net_kw"]).abs() < 1e-6).all()
        assert (df["p_gtb_kw"] >= -1e-9).all() and (df["p_btg_kw"] <= 1e-9).all()
        assert df["soc_bat_pct"].between(0, 100).all()
        assert k["emission_kg"] > 0 and k["import_kwh"] > 0
        # comfort kept within a modest margin in one day (band 22–23 °C at night)
        assert max(k["comfort_kh"].values()) < 3.0, (name, k["comfort_kh"])
    assert exp.runs["mpc"].kpis["fallbacks"].get("mpc", 0) >= 90
    assert exp.runs["baseline"].kpis["fallbacks"] == {"baseline": 96}


@pytest.mark.slow
def test_controller_models_are_identified_not_copied(short_run):
    scn, site, exp = short_run
    ident = exp.identification
    assert set(ident["rooms"]) == set(site.room_names)
    for name, r in ident["rooms"].items():
        assert r["rmse_24h_k"] is not None
        file_a = next(rm.a for rm in site.rooms if rm.name == name)
        if r["accepted"]:
            assert r["coefficients"]["a"] != file_a


def test_scenario_errors_are_clear(tmp_path):
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("no-such-week")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nstart: 2021-11-15\nhistory_start: 2021-11-20\nsite: a\ntwin: b\n")
    with pytest.raises(ConfigError):
        load_scenario(str(bad))
    bad.write_text("name: x\nstart: 2021-11-15\nhistory_start: 2021-11-01\nsite: a\ntwin: b\n"
                   "colour: red\n")
    with pytest.raises(ConfigError, match="colour"):
        load_scenario(str(bad))


def test_shipped_scenario_loads():
    scn = load_scenario("nov-2021")
    assert scn.start_utc.isoformat() == "2021-11-14T23:00:00+00:00"  # Monday 00:00 local
    assert scn.days == 7
    moved = load_scenario("nov-2021", start=__import__("datetime").date(2021, 12, 13))
    assert moved.start_utc.isoformat() == "2021-12-12T23:00:00+00:00"
