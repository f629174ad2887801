"""Each building's files: valid for the project's own loaders, derived from the base by its
parameters only, reproducible (same hash) and saved."""

import io

import pandas as pd
import pytest
import yaml

from prosumer_daemon.config import load_site_config
from prosumer_daemon.fleet.materialise import check_building, materialise
from prosumer_daemon.fleet.spec import load_fleet
from prosumer_daemon.simulation.reference_data import load_inputs
from prosumer_daemon.simulation.scenario_config import load_scenario
from prosumer_daemon.simulation.twin import load_twin_config
from prosumer_daemon.yamlconfig import ColonStringLoader
from tests.fleet.conftest import SITE, TWIN

BODY = ("buildings:\n"
        "  - {id: base}\n"
        "  - {id: flat, rooms: 1, battery_kwh: 0, ev: false, tank_l: 150, pv_kwp: 3,\n"
        "     pv_azimuth_deg: 90, load_scale: 0.5, load_shift_h: 2, hot_water_scale: 2}\n"
        "  - {id: big, rooms: 7, insulation_scale: 1.5, size_scale: 1.2, battery_kwh: 8,\n"
        "     ev_shift_h: 3, ev_trip_scale: 0.5, heat_pump_kw_th: 11}\n")


def _doc(text):
    return yaml.load(text, Loader=ColonStringLoader)  # noqa: S506


@pytest.fixture
def written(make_spec, tmp_path):
    plan = load_fleet(make_spec(BODY))
    _, buildings = materialise(plan)
    out = tmp_path / "run"
    for bf in buildings:
        bf.write(out)
        check_building(out, bf)
    return plan, {bf.building: bf for bf in buildings}, out


def test_every_building_loads_and_keeps_the_base_physics(written):
    plan, bfs, out = written
    base_site, base_twin = _doc(SITE.read_text()), _doc(TWIN.read_text())
    site = _doc(bfs["base"].files["buildings/base/site.yaml"])
    # the default building reproduces the base site's room and tank models
    for mine, theirs in zip(site["rooms"], base_site["rooms"], strict=True):
        for key in ("a", "b_k_per_kw", "e_amb", "e_irr_k_per_w_m2"):
            assert mine["model"][key] == pytest.approx(theirs["model"][key], rel=1e-4)
    for key in ("a", "b_k_per_kw", "e_k_per_l", "c_k"):
        assert site["dhw"]["model"][key] == pytest.approx(base_site["dhw"]["model"][key],
                                                          rel=2e-3)
    twin = _doc(bfs["base"].files["buildings/base/twin.yaml"])
    assert twin["dhw"] == base_twin["dhw"]
    assert twin["space_heating"] == base_twin["space_heating"]
    assert twin["battery"] == base_twin["battery"] and twin["pv"] == base_twin["pv"]
    assert [e["room"] for e in twin["windows"]["events"]] == ["r02"] * 5  # room 273's openings
    for b in ("base", "flat", "big"):
        scn = load_scenario(str(out / f"buildings/{b}/scenario.yaml"))
        assert scn.days == 1 and scn.start_utc == plan.start_utc and not scn.identify
        assert scn.data is not None and scn.data.weather.parent.name == "inputs"


def test_parameters_reach_site_twin_and_tables(written):
    _, bfs, out = written
    flat_site = load_site_config(out / "buildings/flat/site.yaml")
    flat_twin = load_twin_config(out / "buildings/flat/twin.yaml")
    assert flat_site.room_names == ("r01",) and [r.name for r in flat_twin.rooms] == ["r01"]
    assert flat_site.battery.capacity_kwh == pytest.approx(0.01)
    assert flat_twin.battery.p_ch_max_kw == 0 and flat_twin.battery.p_ds_max_kw == 0
    assert flat_site.flex.grid_target_mode is False
    assert flat_twin.dhw.volume_l == 150 and flat_twin.pv.p_dc0_kw == 3
    assert flat_twin.pv.azimuth_deg == 90
    assert flat_site.pv.beta1_kw_per_w_m2 == pytest.approx(-0.0085 * 0.3)
    assert "buildings/flat/ev_sessions.csv" not in bfs["flat"].files
    assert load_scenario(str(out / "buildings/flat/scenario.yaml")).data.ev_sessions is None
    # the load is the shipped profile × 0.5, two hours later
    load = pd.read_csv(io.StringIO(bfs["flat"].files["buildings/flat/load.csv"]))
    t = pd.to_datetime(load["time"], utc=True)
    ref = load_inputs(t.iloc[0] - pd.Timedelta(hours=2), t.iloc[-1])["p_fix_kw"]
    assert load["p_fix_kw"].to_numpy() == pytest.approx(
        0.5 * ref.to_numpy()[: len(load)], rel=1e-5, abs=1e-6)
    big_site = load_site_config(out / "buildings/big/site.yaml")
    big_twin = load_twin_config(out / "buildings/big/twin.yaml")
    assert len(big_site.rooms) == 7 and len(big_twin.adjacency) == 6
    assert big_twin.space_heating.phi_max_kw == 11
    assert big_site.space_heating.p_max_kw == pytest.approx(11 / 4.0)
    assert big_site.battery.capacity_kwh == 8 and big_site.flex.grid_target_mode is True
    # room r04 copies base room 272 (index 0): losses × 1.2 × 1.5, capacities × 1.2
    base_twin = load_twin_config(TWIN)
    r4, b0 = big_twin.rooms[3], base_twin.rooms[0]
    assert r4.ua_air_amb_kw_per_k == pytest.approx(b0.ua_air_amb_kw_per_k * 1.8, rel=1e-5)
    assert r4.c_slab_kwh_per_k == pytest.approx(b0.c_slab_kwh_per_k * 1.2, rel=1e-5)
    ev = pd.read_csv(io.StringIO(bfs["big"].files["buildings/big/ev_sessions.csv"]))
    base_ev = pd.read_csv(io.StringIO(bfs["base"].files["buildings/base/ev_sessions.csv"]))
    shift = pd.to_datetime(ev["arrival"]) - pd.to_datetime(base_ev["arrival"])
    assert (shift == pd.Timedelta(hours=3)).all()
    assert ev["trip_kwh"].to_numpy() == pytest.approx(0.5 * base_ev["trip_kwh"].to_numpy(),
                                                      abs=1e-3)


def test_hash_is_reproducible_and_follows_the_configuration(make_spec, tmp_path):
    first = {b.building: b.config_hash for b in materialise(load_fleet(make_spec(BODY)))[1]}
    again = {b.building: b.config_hash for b in materialise(load_fleet(make_spec(BODY)))[1]}
    assert first == again and len(set(first.values())) == 3
    changed = BODY.replace("tank_l: 150", "tank_l: 160")
    other = {b.building: b.config_hash
             for b in materialise(load_fleet(make_spec(changed, "b.yaml")))[1]}
    assert other["flat"] != first["flat"]
    assert other["base"] == first["base"] and other["big"] == first["big"]
    two_days = {b.building: b.config_hash
                for b in materialise(load_fleet(make_spec(BODY), days=2))[1]}
    assert all(two_days[b] != first[b] for b in first)
