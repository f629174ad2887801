"""The command line: plan JSON contract, check-config, bench figures."""

import json
from datetime import UTC, datetime
from pathlib import Path

import pytest
from typer.testing import CliRunner

from prosumer_daemon.cli import app

runner = CliRunner()
EXAMPLE = "config/site.example.yaml"
STEP_KEYS = {"start", "dt_h", "t_room_c", "phi_sh_kw", "p_sh_kw", "t_dhw_c", "p_dhw_kw",
             "soc_bat_pct", "p_bat_ch_kw", "p_bat_ds_kw", "soc_ev_pct", "p_ev_ch_kw", "p_ev_ds_kw",
             "ev_connected", "p_pv_kw", "p_fix_kw", "p_gtb_kw", "p_btg_kw", "ci_g_per_kwh",
             "bounds"}


def test_plan_writes_the_documented_json(tmp_path):
    out = tmp_path / "plan.json"
    res = runner.invoke(app, ["plan", "--config", EXAMPLE, "--at", "2021-11-15T12:00:00Z",
                              "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert "emissions" in res.output and "first step" in res.output
    doc = json.loads(out.read_text())
    assert {"status", "solver", "wall_s", "solver_s", "emissions_kg", "penalties_g",
            "mip_gap"} <= set(doc["report"])
    steps = doc["steps"]
    assert len(steps) == 33 and sum(s["dt_h"] for s in steps) == pytest.approx(24.0)
    assert steps[0]["start"] == "2021-11-15T12:00:00Z"
    for s in steps:
        assert set(s) >= STEP_KEYS
        assert set(s["t_room_c"]) == {"272", "273", "274"}
        net = (s["p_sh_kw"] + s["p_dhw_kw"] + s["p_bat_ch_kw"] + s["p_bat_ds_kw"]
               + s["p_ev_ch_kw"] + s["p_ev_ds_kw"] + s["p_pv_kw"] + s["p_fix_kw"])
        assert s["p_gtb_kw"] + s["p_btg_kw"] == pytest.approx(net, abs=1e-5)
    # emissions in the report = Σ ci · import · Δτ
    e = sum(s["ci_g_per_kwh"] * s["p_gtb_kw"] * s["dt_h"] for s in steps) / 1000
    assert doc["report"]["emissions_kg"] == pytest.approx(e, rel=1e-6)
    # states at step starts; the final object holds the end of the horizon
    assert steps[0]["t_room_c"]["272"] == pytest.approx(21.5)  # 13:00 local: band 21–25, +0.5
    assert doc["final"]["time"] == "2021-11-16T12:00:00Z"
    assert {"t_room_c", "t_dhw_c", "soc_bat_pct", "soc_ev_pct"} <= set(doc["final"])


def test_plan_rejects_bad_times():
    res = runner.invoke(app, ["plan", "--config", EXAMPLE, "--at", "2021-11-15T12:00:00"])
    assert res.exit_code != 0 and "offset" in res.output
    res = runner.invoke(app, ["plan", "--config", EXAMPLE, "--at", "2021-11-15T12:07:00Z"])
    assert res.exit_code == 2 and "quarter hour" in res.output
    res = runner.invoke(app, ["plan", "--config", EXAMPLE, "--at", "2030-01-01T00:00:00Z"])
    assert res.exit_code == 2 and "error" in res.output


def test_check_config_ok_and_failing(tmp_path):
    res = runner.invoke(app, ["check-config", EXAMPLE])
    assert res.exit_code == 0 and "OK" in res.output
    bad = tmp_path / "bad.yaml"
    text = Path(EXAMPLE).read_text()
    bad.write_text(text.replace("p_ch_max_kw: 5", "p_ch_max_kw: -5", 1))
    res = runner.invoke(app, ["check-config", str(bad)])
    assert res.exit_code == 1
    assert "battery.p_ch_max_kw" in res.output and "-5" in res.output


def test_benchmark_case_figures():
    from prosumer_daemon.bench import run_case
    from prosumer_daemon.config import load_site_config

    c = run_case(load_site_config(EXAMPLE), "3 rooms", 3, "inequidistant", "default",
                 datetime(2021, 11, 15, tzinfo=UTC), runs=2)
    assert {"name", "rooms", "grid", "steps", "binaries", "median_s", "min_s", "max_s",
            "update_s", "solver_s", "build_s", "runs"} <= set(c)
    assert c["steps"] == 33 and c["runs"] == 2 and c["min_s"] <= c["median_s"] <= c["max_s"]
    assert c["solver_s"] <= c["median_s"]
