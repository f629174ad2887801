"""Digital twin (plant simulator): conservation, physics sanity, PWM, storage, EV, PV, noise,
configuration errors, free-running behaviour, speed and independence from the controller."""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from prosumer_daemon.errors import ConfigError, InputError
from prosumer_daemon.simulation.reference_data import load_ev_sessions, load_inputs
from prosumer_daemon.simulation.twin import (
    DigitalTwin,
    InitialState,
    TwinCommand,
    load_twin_config,
)
from prosumer_daemon.simulation.twin import heatpump as hp
from prosumer_daemon.simulation.twin.params import CopParams, StorageTwinParams
from prosumer_daemon.simulation.twin.storage import Storage
from prosumer_daemon.simulation.twin.tank import StratifiedTank, fill_coldest, mix_inversions

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "config" / "twin.example.yaml"
TWIN_PKG = REPO / "prosumer_daemon" / "simulation" / "twin"
START = datetime(2021, 11, 15, tzinfo=UTC)  # a Monday, UTC midnight
ROOMS = ("272", "273", "274")


def utc(*args: int) -> datetime:
    return datetime(*args, tzinfo=UTC)


@pytest.fixture(scope="module")
def params():
    return load_twin_config(EXAMPLE)


@pytest.fixture(scope="module")
def exact(params):
    """The example plant with exact sensors and actuators and no disturbance events."""
    return params.without_errors().without_disturbances()


def synthetic(start: datetime, days: float, *, t_amb_c=5.0, ghi=0.0, p_fix_kw=0.3, draw_l=0.0):
    """Constant 15-min inputs (with one interval of look-back)."""
    idx = pd.date_range(start - timedelta(minutes=15), periods=int(days * 96) + 1, freq="15min",
                        tz=UTC, name="start_utc")
    return pd.DataFrame({"ci_g_per_kwh": 100.0, "t_amb_c": t_amb_c, "ghi_w_per_m2": ghi,
                         "p_fix_kw": p_fix_kw, "dhw_draw_l": draw_l}, index=idx)


def reference(start: datetime, days: float):
    end = start + timedelta(days=days)
    return (load_inputs(start - timedelta(hours=1), end),
            load_ev_sessions(start - timedelta(days=2), end))


# ------------------------------------------------------------------ energy conservation
def _capacities(p):
    c_air = {r.name: r.c_air_kwh_per_k for r in p.rooms}
    c_slab = {r.name: r.c_slab_kwh_per_k for r in p.rooms}
    c_layer = p.dhw.rho_cp_kj_per_l_k * p.dhw.volume_l / p.dhw.layers / 3600.0
    return c_air, c_slab, c_layer


def test_energy_is_conserved_in_rooms_and_tank(params):
    """heat in + gains − losses − exchange − drawn = Δstored, with Δstored from the states."""
    from prosumer_daemon.simulation.twin.params import WindowEvent

    inputs, sessions = reference(utc(2021, 11, 8), 1.0)  # a sunny day with draws
    event = WindowEvent("273", datetime(2021, 11, 8, 10, 0), datetime(2021, 11, 8, 12, 0), 0.12)
    p = replace(params, window_events=(event,))
    twin = DigitalTwin(p, utc(2021, 11, 8), inputs, sessions, seed=3)
    opened = 0.0
    c_air, c_slab, c_layer = _capacities(params)
    totals = np.zeros(4)
    for k in range(96):
        before = twin.state()
        cmd = TwinCommand(phi_sh_kw={"272": 0.6, "273": 1.7, "274": 0.2 * (k % 5)},
                          dhw_on=(k % 8) < 3)
        rec = twin.step(cmd)
        after = twin.state()
        for name in ROOMS:
            b = rec.rooms[name]
            stored = (c_air[name] * (after.t_air_c[name] - before.t_air_c[name])
                      + c_slab[name] * (after.t_slab_c[name] - before.t_slab_c[name]))
            flows = b.heat_in_kwh + b.gains_kwh - b.loss_kwh - b.exchange_out_kwh
            assert flows == pytest.approx(stored, rel=1e-6, abs=1e-9 * b.scale_kwh)
            assert b.heat_in_kwh == pytest.approx(rec.phi_sh_kw[name] * 0.25, rel=1e-12)
        net = rec.room_network
        assert abs(net.exchange_out_kwh) < 1e-12 * net.scale_kwh
        assert abs(net.residual_kwh) <= 1e-6 * net.scale_kwh
        tank = rec.tank
        stored = c_layer * (sum(after.t_dhw_layers_c) - sum(before.t_dhw_layers_c))
        flows = tank.heat_in_kwh - tank.loss_kwh - tank.drawn_kwh
        assert flows == pytest.approx(stored, rel=1e-6, abs=1e-9 * tank.scale_kwh)
        assert tank.heat_in_kwh == pytest.approx(rec.phi_dhw_kw * 0.25, rel=1e-12)
        if rec.dhw_draw_l > 0 and rec.dhw_tap_shortfall_kwh == 0:
            # the mixing valve delivers exactly the tap water's heat above mains temperature
            d = params.dhw
            assert tank.drawn_kwh == pytest.approx(
                d.rho_cp_kj_per_l_k * rec.dhw_draw_l * (d.t_tap_c - d.t_cold_c) / 3600, rel=1e-9)
        totals += [net.heat_in_kwh, net.gains_kwh, tank.drawn_kwh, tank.heat_in_kwh]
        opened += rec.window_open_frac["273"]
    assert np.all(totals > 1.0)  # every term was exercised
    assert opened >= 8.0  # two hours of open window


# ------------------------------------------------------------------ tank
def _tank(params, t_c: float) -> StratifiedTank:
    return StratifiedTank(params.dhw, np.full(params.dhw.layers, t_c))


def test_heating_from_the_condenser_layers_warms_the_top(params):
    tank = _tank(params, 30.0)
    for _ in range(30):
        tank.advance(1 / 60, 0.0, 3.0)
    t = tank.t_c
    assert t[-1] == pytest.approx(t.max())
    assert t[0] < 30.1 < 34.0 < t[-1]  # the layer below the condenser stays cold
    assert np.all(np.diff(t) >= 0)
    assert tank.t_avg_c > 30.0 + 0.9 * 1.5 / (300 * 4.12 / 3600)  # ≈ 1.5 kWh went in


def test_a_big_draw_cools_the_bottom_first(params):
    tank = _tank(params, 55.0)
    for _ in range(20):
        tank.advance(1 / 60, 6.0, 0.0)  # 120 L of 40 °C water
    t = tank.t_c
    assert t[0] == pytest.approx(t.min())
    assert t[0] < 40.0
    assert t[-1] > 54.5  # the top is still hot
    assert np.all(np.diff(t) >= 0)


def test_tank_balance_closes_with_a_stratified_top(params):
    """Draws out of a stratified tank: the heat drawn is booked at the top temperature of each
    move, so the balance closes exactly (also with a steep top gradient)."""
    tank = StratifiedTank(params.dhw, np.linspace(20.0, 62.0, params.dhw.layers))
    for _ in range(30):
        tank.advance(1 / 60, 9.0, 3.0)
    b = tank.balance()
    residual = b["heat_in_kwh"] - b["loss_kwh"] - b["drawn_kwh"] - b["stored_delta_kwh"]
    assert abs(residual) < 1e-9 * b["drawn_kwh"]
    assert b["drawn_kwh"] > 5.0 and b["v_mix_l"] == pytest.approx(270.0)


def test_the_coil_heats_the_coldest_condenser_layer(params):
    lo, hi = params.dhw.heat_pump.condenser_layers
    t0 = np.array([20.0, 30.0, 40.0, 50.0, 60.0] + [60.0] * (params.dhw.layers - 5))
    tank = StratifiedTank(params.dhw, t0)
    tank.advance(1 / 60, 0.0, 3.0)  # 50 Wh ≈ 1.5 K in one 30-L layer
    rise = tank.t_c - t0
    assert rise[lo] > 1.2 and np.all(np.abs(rise[lo + 1:]) < 0.05)


def test_the_condenser_heats_the_coldest_water_first():
    np.testing.assert_allclose(fill_coldest(np.array([10.0, 20.0, 30.0, 40.0]), 15.0),
                               [22.5, 22.5, 30.0, 40.0])
    np.testing.assert_allclose(fill_coldest(np.array([30.0, 10.0]), 100.0), [70.0, 70.0])
    rng = np.random.default_rng(1)
    for _ in range(50):
        t, e = rng.uniform(10, 60, 4), rng.uniform(0, 100)
        out = fill_coldest(t, e)
        assert out.sum() == pytest.approx(t.sum() + e, rel=1e-12)
        assert np.all(out >= t)


def test_mixing_removes_inversions_and_conserves_energy():
    np.testing.assert_allclose(mix_inversions(np.array([1.0, 3.0, 2.0])), [1.0, 2.5, 2.5])
    rng = np.random.default_rng(0)
    for _ in range(50):
        t = rng.uniform(10, 60, 10)
        m = mix_inversions(t)
        assert np.all(np.diff(m) >= 0)
        assert m.sum() == pytest.approx(t.sum(), rel=1e-14)


def test_no_inversions_remain_after_any_step(params):
    inputs, sessions = reference(START, 1.0)
    twin = DigitalTwin(params, START, inputs, sessions, seed=5,
                       initial=InitialState({n: 21.0 for n in ROOMS}, t_dhw_c=35.0))
    for k in range(96):
        rec = twin.step(TwinCommand(dhw_on=k % 3 == 0))
        assert np.all(np.diff(rec.t_dhw_layers_c) >= 0)
    assert rec.t_dhw_top_c == max(rec.t_dhw_layers_c)


def test_dhw_cutout_limits_the_tank(exact):
    twin = DigitalTwin(exact, START, synthetic(START, 1.0), seed=0)
    recs = [twin.step(TwinCommand(dhw_on=True)) for _ in range(40)]
    assert recs[-1].dhw_cutout
    assert max(max(r.t_dhw_layers_c) for r in recs) < exact.dhw.heat_pump.t_cutout_c + 1.0
    # colder tank → more heat per electric kWh
    running = [r.cop_dhw is not None for r in recs]
    first_off = running.index(False)
    cops = [r.cop_dhw for r in recs[:first_off]]
    assert len(cops) >= 3 and all(np.diff(cops) < 0)
    # locked out until the water around the coil has cooled by the hysteresis, then restarts
    restart = running.index(True, first_off)
    hp_ = exact.dhw.heat_pump
    lo, hi = hp_.condenser_layers
    restart_c = hp_.t_cutout_c - hp_.cutout_hysteresis_k

    def coil_c(r):
        return min(r.t_dhw_layers_c[lo:hi + 1])

    assert all(coil_c(r) > restart_c for r in recs[first_off:restart - 1])
    assert coil_c(recs[restart - 1]) < restart_c + 0.3  # unlocks early in the next step


# ------------------------------------------------------------------ PWM and heat pump
def test_pwm_quantisation_without_actuation_error(exact):
    p = exact
    phi_on = p.rooms[0].phi_on_kw
    n = p.pwm_period_min * 60 // p.dt_s
    min_on = hp.min_on_steps(p.space_heating.min_on_min, p.dt_s)
    bound = phi_on * max(0.5, min_on / 2) / n
    for phi in (0.0, 0.05, 0.2, 0.4, 0.7, 1.0, 1.33, 1.9, 2.0, 3.0):
        twin = DigitalTwin(p, START, synthetic(START, 0.5), seed=1)
        rec = twin.step(TwinCommand(phi_sh_kw={n_: phi for n_ in ROOMS}))
        for name in ROOMS:
            got = rec.phi_sh_kw[name]
            assert abs(got - min(phi, phi_on)) <= bound + 1e-12
            on = round(got / phi_on * n)  # an integer number of full on-minutes
            assert got == pytest.approx(on * phi_on / n, abs=1e-12)
            assert on == 0 or on >= min_on
    assert list(hp.pwm_on_steps(np.array([0.05, 0.3, 0.4, 1.0]), np.full(4, 2.0), 15, 5)) == [
        0, 0, 5, 8]


def test_actuation_error_is_seeded_and_multiplicative(params):
    p = params.without_disturbances()
    recs = []
    for seed in (1, 1, 2):
        twin = DigitalTwin(p, START, synthetic(START, 0.5), seed=seed)
        recs.append(twin.step(TwinCommand(phi_sh_kw={n: 1.0 for n in ROOMS}, dhw_on=True)))
    ideal = 8 * 2.0 / 15  # 8 on-minutes of 2 kW
    ratios = [r.phi_sh_kw[n] / ideal for r in recs for n in ROOMS]
    assert all(0.6 < x < 1.4 for x in ratios)
    assert any(abs(x - 1) > 1e-3 for x in ratios)
    assert recs[0].phi_sh_kw == recs[1].phi_sh_kw  # same seed, same error
    assert recs[0].phi_sh_kw != recs[2].phi_sh_kw


def test_heat_pump_capacity_limit_scales_the_valves(exact):
    p = replace(exact, space_heating=replace(exact.space_heating, phi_max_kw=3.0))
    twin = DigitalTwin(p, START, synthetic(START, 0.5), seed=0)
    rec = twin.step(TwinCommand(phi_sh_kw={n: 2.0 for n in ROOMS}))
    assert sum(rec.phi_sh_kw.values()) == pytest.approx(3.0, rel=1e-12)


def test_cop_falls_as_supply_temperature_rises():
    cop = CopParams(carnot_efficiency=0.45, condenser_approach_k=3.0, evaporator_approach_k=6.0,
                    cop_min=1.0, cop_max=20.0)
    supply = np.linspace(25.0, 65.0, 41)
    c = hp.cop_carnot_fraction(cop, supply, 5.0)
    assert np.all(np.diff(c) < 0)
    assert hp.cop_carnot_fraction(cop, 35.0, 5.0) == pytest.approx(
        0.45 * (38.0 + 273.15) / (38.0 - (-1.0)))
    assert hp.cop_carnot_fraction(cop, 35.0, -5.0) < hp.cop_carnot_fraction(cop, 35.0, 10.0)
    frost = replace(cop, defrost_penalty_frac=0.1)
    assert hp.cop_carnot_fraction(frost, 35.0, 0.0) == pytest.approx(
        0.9 * hp.cop_carnot_fraction(cop, 35.0, 0.0))


def test_electric_power_follows_the_cop_of_the_supply_temperature(exact):
    """A warmer slab needs a warmer supply: the same heat costs more electricity."""
    cmd = TwinCommand(phi_sh_kw={n: 2.0 for n in ROOMS})
    cops = []
    for t_slab in (22.0, 32.0):
        init = InitialState({n: 21.0 for n in ROOMS}, t_slab_c={n: t_slab for n in ROOMS})
        cops.append(DigitalTwin(exact, START, synthetic(START, 0.5), initial=init).step(cmd).cop_sh)
    assert cops[0] > cops[1] > 1.0


# ------------------------------------------------------------------ battery and EV
def test_battery_stays_within_0_and_100_percent_and_clips():
    p = StorageTwinParams(10.0, 5.0, 5.0, 0.95, 0.95, 0.1, taper_band_pct=5.0)
    bat = Storage(p, 50.0)
    rng = np.random.default_rng(0)
    for p_set in rng.uniform(-12, 12, 3000):
        got = bat.advance(float(p_set), 1 / 60)
        assert 0.0 <= bat.soc_pct <= 100.0
        assert -5.0 <= got <= 5.0
        assert got == 0.0 or np.sign(got) == np.sign(p_set)
        assert abs(got) <= abs(p_set) + 1e-12
    full = Storage(p, 100.0)
    assert full.advance(3.0, 1 / 60) == 0.0
    empty = Storage(p, 0.0)
    assert empty.advance(-3.0, 1 / 60) == 0.0
    mid = Storage(p, 50.0)
    assert mid.advance(8.0, 1 / 60) == 5.0  # power limit
    # the last minute before full delivers only what fits
    nearly = Storage(replace(p, taper_band_pct=0.0), 99.99)
    got = nearly.advance(5.0, 1 / 60)
    assert 0.0 < got < 0.1 and nearly.soc_pct == pytest.approx(100.0)


def test_battery_in_the_twin_clips_and_reports_delivered_power(exact):
    twin = DigitalTwin(exact, START, synthetic(START, 1.0), seed=0,
                       initial=replace(exact.initial, soc_bat_pct=80.0))
    recs = [twin.step(TwinCommand(p_bat_kw=9.0)) for _ in range(12)]
    assert recs[0].p_bat_kw == pytest.approx(exact.battery.p_ch_max_kw)
    assert recs[-1].p_bat_kw < 0.05 and recs[-1].soc_bat_pct <= 100.0
    e_in = sum(r.p_bat_kw for r in recs) * 0.25
    assert e_in == pytest.approx(3.4 / exact.battery.eta_ch, rel=0.01)  # 20 % of 17 kWh
    assert all(r.p_net_kw == pytest.approx(r.p_bat_kw + r.p_fix_kw) for r in recs)


def test_self_consumption_mode_covers_the_demand_and_never_charges_from_the_grid(exact):
    """The inverter's own mode: with a load and no PV the battery covers the load (net 0 while
    it can) and never charges however the setpoint says; with a PV surplus it takes only the
    surplus (no import for charging)."""
    night = DigitalTwin(exact, START, synthetic(START, 1.0, p_fix_kw=0.8), seed=0,
                        initial=replace(exact.initial, soc_bat_pct=60.0))
    recs = [night.step(TwinCommand(p_bat_kw=5.0, battery_self_consumption=True))
            for _ in range(4)]
    for r in recs:
        assert r.p_bat_kw == pytest.approx(-r.p_fix_kw, abs=1e-6)  # discharges to cover it
        assert r.p_gtb_kw == pytest.approx(0.0, abs=1e-6)
    noon = utc(2021, 11, 20, 11)
    day = DigitalTwin(exact, noon, synthetic(noon, 1.0, ghi=600.0, p_fix_kw=0.2), seed=0,
                      initial=replace(exact.initial, soc_bat_pct=30.0))
    for _ in range(4):
        r = day.step(TwinCommand(p_bat_kw=-5.0, battery_self_consumption=True))
        assert r.p_pv_kw < -0.5 and r.p_bat_kw > 0  # charges from the surplus…
        assert r.p_bat_kw <= -(r.p_pv_kw + r.p_fix_kw) + 1e-6  # …and only from it
        assert r.p_gtb_kw == pytest.approx(0.0, abs=1e-6)


@dataclass(frozen=True)
class _Session:
    arrival_utc: datetime
    departure_utc: datetime
    trip_kwh: float


def test_ev_is_unavailable_while_away_and_loses_the_trip_energy(exact):
    sessions = [_Session(START - timedelta(hours=6), START + timedelta(hours=6), 5.0),
                _Session(START + timedelta(hours=17, minutes=7), START + timedelta(days=1), 12.5)]
    twin = DigitalTwin(exact, START, synthetic(START, 1.0), sessions, seed=0)
    soc0 = twin.measure().truth.soc_ev_pct
    recs = [twin.step(TwinCommand(p_ev_kw=7.0 if k < 24 else 0.0)) for k in range(96)]
    connected = [r.ev_connected_frac for r in recs]
    assert connected[:24] == [1.0] * 24 and connected[24:68] == [0.0] * 44
    assert connected[68] == pytest.approx(8 / 15)  # arrives at 17:07
    assert all(r.p_ev_kw == 0.0 for r in recs[24:68])
    gained = sum(r.p_ev_kw for r in recs[:24]) * 0.25 * exact.ev.eta_ch / 50.0 * 100
    at_departure = recs[23].soc_ev_pct
    assert at_departure == pytest.approx(soc0 + gained, rel=1e-9)
    assert recs[24].ev_departures == ((START + timedelta(hours=6), at_departure),)
    assert recs[68].ev_trip_kwh == 12.5
    assert recs[68].soc_ev_pct == pytest.approx(at_departure - 12.5 / 50.0 * 100, rel=1e-9)
    # the first session was already plugged in at the start: its trip is not taken again
    assert sum(r.ev_trip_kwh for r in recs) == 12.5


def test_ev_sessions_from_the_reference_data(exact):
    inputs, sessions = reference(START, 2.0)
    twin = DigitalTwin(exact, START, inputs, sessions, seed=0)
    recs = [twin.step(TwinCommand(p_ev_kw=7.0)) for _ in range(192)]
    away = [r for r in recs if r.ev_connected_frac == 0.0]
    assert away and all(r.p_ev_kw == 0.0 for r in away)
    assert sum(r.ev_trip_kwh for r in recs) > 0


# ------------------------------------------------------------------ PV, loads, grid
def test_pv_zero_at_night_plausible_in_november_and_curtailable(exact):
    inputs, _ = reference(utc(2021, 11, 1), 30.0)
    twin = DigitalTwin(exact, utc(2021, 11, 1), inputs, seed=0)
    recs = [twin.step(TwinCommand(), duration_min=60) for _ in range(30 * 24)]
    pv = np.array([r.p_pv_kw for r in recs])
    hours = np.array([r.t_start_utc.hour for r in recs])
    assert np.all(pv <= 0.0)
    assert np.all(pv[(hours >= 17) | (hours < 6)] == 0.0)  # Aachen, November: night
    daily_kwh = -pv.sum() / 30
    assert 3.0 < daily_kwh < 20.0  # 10 kWp, ≈ 0.3–2 kWh/kWp/day in November
    # uncontrolled load: the data's energy, held within the step
    assert sum(r.p_fix_kw for r in recs) == pytest.approx(
        inputs["p_fix_kw"].loc[utc(2021, 11, 1):].sum() / 4, rel=1e-9)
    noon = utc(2021, 11, 8, 11)
    twin = DigitalTwin(exact, noon, load_inputs(noon, noon + timedelta(hours=1)), seed=0)
    rec = twin.step(TwinCommand(p_pv_limit_kw=1.0))
    assert rec.p_pv_available_kw < -2.0 and rec.p_pv_kw == pytest.approx(-1.0)


def test_import_and_export_within_a_step_are_not_netted(exact):
    noon = utc(2021, 11, 8, 11)
    inputs = load_inputs(noon, noon + timedelta(hours=1))
    twin = DigitalTwin(exact, noon, inputs, seed=0)
    limit = float(inputs["p_fix_kw"].iloc[0]) + 0.5  # 0.5 kW surplus while the pump is off
    rec = twin.step(TwinCommand(phi_sh_kw={n: 1.0 for n in ROOMS}, p_pv_limit_kw=limit))
    # heat pump on for 8 of 15 minutes (≈ 1.5 kW): import then, export afterwards
    assert rec.p_gtb_kw > 0.1 and rec.p_btg_kw < -0.1
    assert rec.p_gtb_kw + rec.p_btg_kw == pytest.approx(rec.p_net_kw, abs=1e-12)
    parts = rec.p_sh_kw + rec.p_dhw_kw + rec.p_bat_kw + rec.p_ev_kw + rec.p_pv_kw + rec.p_fix_kw
    assert rec.p_net_kw == pytest.approx(parts, abs=1e-12)


# ------------------------------------------------------------------ sensors
def test_sensor_noise_is_seeded_and_reproducible(params):
    inputs, sessions = reference(START, 0.5)

    def run(seed):
        twin = DigitalTwin(params, START, inputs, sessions, seed=seed)
        out = []
        for _ in range(8):
            m = twin.measure()
            assert twin.measure() == m  # reading twice at one time gives the same values
            out.append(m)
            twin.step(TwinCommand(phi_sh_kw={"272": 1.0}, dhw_on=True))
        return out

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert [m.t_room_c for m in a] != [m.t_room_c for m in c]
    errs = np.array([m.t_room_c[n] - m.truth.t_room_c[n] for m in a + c for n in ROOMS])
    assert 0 < np.abs(errs).max() < 6 * params.sensors.t_room_c
    assert all(0.0 <= m.soc_bat_pct <= 100.0 for m in a)
    exact = DigitalTwin(params.without_errors(), START, inputs, sessions, seed=7).measure()
    assert replace(exact, truth=None) == exact.truth


# ------------------------------------------------------------------ configuration
def test_example_config_loads(params):
    assert params.room_names == ROOMS
    assert params.dhw.layers >= 6 and params.dt_s <= 60
    assert params.pv.p_dc0_kw == pytest.approx(10.0)
    assert params.initial.t_room_c == {n: 22.0 for n in ROOMS}
    assert len(params.window_events) == 5 and params.airing is not None


def _write(tmp_path, old: str, new: str) -> Path:
    text = EXAMPLE.read_text(encoding="utf-8")
    assert old in text
    path = tmp_path / "twin.yaml"
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    return path


def _line_of(path: Path, needle: str, nth: int = 1) -> int:
    lines = [i + 1 for i, s in enumerate(path.read_text().splitlines()) if needle in s]
    return lines[nth - 1]


def test_yaml_errors_name_the_field_and_line(tmp_path):
    path = _write(tmp_path, "c_air_kwh_per_k: 0.6\n    c_slab_kwh_per_k: 2.4\n"
                  "    ua_air_slab_kw_per_k: 0.18\n    ua_air_amb_kw_per_k: 0.027",
                  "c_air_kwh_per_k: -0.6\n    c_slab_kwh_per_k: 2.4\n"
                  "    ua_air_slab_kw_per_k: 0.18\n    ua_air_amb_kw_per_k: 0.027")
    with pytest.raises(ConfigError) as err:
        load_twin_config(path)
    line = _line_of(path, "c_air_kwh_per_k: -0.6")
    assert err.value.problems == [
        (f"rooms[1].c_air_kwh_per_k (line {line})", "must be > 0 (got -0.6)")]


def test_yaml_unknown_key_suggests_the_right_one(tmp_path):
    path = _write(tmp_path, "  eta_ds: 0.94", "  eta_dis: 0.94")
    with pytest.raises(ConfigError) as err:
        load_twin_config(path)
    wheres = [w for w, _ in err.value.problems]
    assert any(w.startswith("battery.eta_dis (line") for w in wheres)
    assert any(w.startswith("battery.eta_ds") for w in wheres)  # now missing
    msg = dict(err.value.problems)
    assert "did you mean eta_ds?" in next(m for w, m in msg.items() if "eta_dis" in w)


def test_yaml_cross_checks_name_the_field(tmp_path):
    path = _write(tmp_path, '{rooms: ["273", "274"], ua_kw_per_k: 0.02}',
                  '{rooms: ["273", "275"], ua_kw_per_k: 0.02}')
    with pytest.raises(ConfigError) as err:
        load_twin_config(path)
    ((where, message),) = err.value.problems
    assert where.startswith("adjacency[1].rooms[1] (line")
    assert message.startswith("unknown room") and "275" in message
    path = _write(tmp_path, "condenser_layers: [1, 4]", "condenser_layers: [1, 10]")
    with pytest.raises(ConfigError, match=r"dhw\.heat_pump\.condenser_layers"):
        load_twin_config(path)
    path = _write(tmp_path, "layers: 10 ", "layers: 4 ")
    with pytest.raises(ConfigError, match=r"dhw\.layers .*from 6 to 200"):
        load_twin_config(path)
    path = _write(tmp_path, 'between: ["07:00", "22:00"]', 'between: ["07:00", "25:00"]')
    with pytest.raises(ConfigError, match=r"windows\.airing\.between\[1\]"):
        load_twin_config(path)


# ------------------------------------------------------------------ free-running behaviour
def test_one_day_without_heating_cools_toward_ambient(exact):
    inputs, _ = reference(START, 1.0)
    twin = DigitalTwin(exact, START, inputs, seed=0)
    recs = [twin.step(TwinCommand()) for _ in range(96)]
    t_amb = np.mean([r.t_amb_c for r in recs])
    for n in ROOMS:
        end = recs[-1].t_room_c[n]
        assert t_amb < end < 22.0 - 0.5  # colder, but far from ambient (τ of days)
        assert 22.0 - end < 6.0
    assert all(r.p_sh_kw == 0.0 for r in recs)


def test_one_day_of_constant_heating_warms(exact):
    inputs, _ = reference(START, 1.0)
    twin = DigitalTwin(exact, START, inputs, seed=0)
    recs = [twin.step(TwinCommand(phi_sh_kw={n: 1.5 for n in ROOMS})) for _ in range(96)]
    for n in ROOMS:
        assert recs[-1].t_room_c[n] > 22.0 + 1.0
        assert recs[-1].t_slab_c[n] > recs[-1].t_room_c[n]  # heat flows slab → air
        # the air lags the slab: the first hour warms the air only a little
        assert recs[3].t_room_c[n] - 22.0 < 0.5 * (recs[3].t_slab_c[n] - 22.0)
    assert 2.0 < np.mean([r.cop_sh for r in recs]) < 6.0


def test_an_open_window_cools_the_room(exact):
    inputs, _ = reference(START, 0.5)
    from prosumer_daemon.simulation.twin.params import WindowEvent

    event = WindowEvent("273", datetime(2021, 11, 15, 9, 0), datetime(2021, 11, 15, 11, 0), 0.15)
    open_ = replace(exact, window_events=(event,))
    ends = []
    for p in (exact, open_):
        twin = DigitalTwin(p, START, inputs, seed=0)
        recs = [twin.step(TwinCommand()) for _ in range(48)]
        ends.append(recs)
    # 09:00 local = 08:00 UTC: steps 32…39
    assert ends[1][35].window_open_frac["273"] == 1.0
    assert ends[1][39].t_room_c["273"] < ends[0][39].t_room_c["273"] - 1.5
    assert ends[1][39].t_room_c["272"] < ends[0][39].t_room_c["272"]  # via the wall
    assert ends[1][39].t_room_c["274"] < ends[0][39].t_room_c["274"]


def test_random_airing_is_seeded(params):
    p = replace(params.without_errors(), window_events=())
    fracs = []
    for seed in (1, 1, 2):
        twin = DigitalTwin(p, START, synthetic(START, 2.0), seed=seed)
        recs = [twin.step(TwinCommand(), duration_min=60) for _ in range(48)]
        fracs.append([r.window_open_frac for r in recs])
    assert fracs[0] == fracs[1] != fracs[2]
    assert any(f["272"] > 0 for f in fracs[0])


def test_inputs_are_checked(exact):
    with pytest.raises(InputError, match="interval start"):
        DigitalTwin(exact, START + timedelta(minutes=5), synthetic(START, 1.0))
    twin = DigitalTwin(exact, START, synthetic(START, 0.25))
    with pytest.raises(InputError, match="unknown rooms"):
        twin.step(TwinCommand(phi_sh_kw={"999": 1.0}))
    with pytest.raises(InputError, match="multiple of the PWM period"):
        twin.step(TwinCommand(), duration_min=10)
    for _ in range(24):
        twin.step(TwinCommand())
    with pytest.raises(InputError, match="inputs end"):
        twin.step(TwinCommand())
    early = load_inputs(utc(2021, 10, 30), utc(2021, 10, 31))  # no draw data yet
    with pytest.raises(InputError, match="missing value"):
        DigitalTwin(exact, utc(2021, 10, 30), early).step(TwinCommand())


# ------------------------------------------------------------------ seven days, independence
def test_seven_days_at_one_minute_run(params):
    """Seven days at the example's 1-min internal step (its wall time: benchmarks/bench_twin.py,
    never a timed test)."""
    inputs, sessions = reference(START, 7.0)
    twin = DigitalTwin(params, START, inputs, sessions, seed=1)
    for k in range(7 * 96):
        twin.step(TwinCommand(phi_sh_kw={n: 0.8 for n in ROOMS}, dhw_on=k % 6 == 0,
                              p_bat_kw=1.0 if k % 96 < 48 else -1.0, p_ev_kw=2.0))
        twin.measure()
    assert params.dt_s == 60


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_twin_is_independent_of_the_controller():
    forbidden = ("prosumer_daemon.models", "prosumer_daemon.domain", "prosumer_daemon.config",
                 "prosumer_daemon.optimization", "prosumer_daemon.control")
    files = sorted(TWIN_PKG.glob("*.py"))
    assert len(files) >= 8
    for f in files:
        bad = [m for m in _imports(f) if m.startswith(forbidden)]
        assert not bad, f"{f.name} imports {bad}"
    code = ("import sys, prosumer_daemon.simulation.twin as t; "
            "print(sorted(m for m in sys.modules if m.startswith(('prosumer_daemon.models', "
            "'prosumer_daemon.domain', 'prosumer_daemon.optimization'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_finer_time_step_gives_the_same_plant(exact):
    """Duty 0.4 is exact on both grids (6 of 15 and 18 of 45 sub-steps)."""
    inputs, sessions = reference(utc(2021, 11, 8), 1.0)
    ends = []
    for dt_s in (60, 20):
        twin = DigitalTwin(replace(exact, dt_s=dt_s), utc(2021, 11, 8), inputs, sessions, seed=0)
        recs = [twin.step(TwinCommand(phi_sh_kw={n: 0.8 for n in ROOMS}, dhw_on=k % 4 == 0,
                                      p_bat_kw=2.0, p_ev_kw=3.0)) for k in range(96)]
        ends.append(recs)
    for n in ROOMS:
        # the room network is integrated exactly: the step size does not matter
        assert ends[0][-1].t_room_c[n] == pytest.approx(ends[1][-1].t_room_c[n], abs=1e-6)
    assert ends[0][-1].t_dhw_avg_c == pytest.approx(ends[1][-1].t_dhw_avg_c, abs=0.3)
    e = [sum(r.p_net_kw for r in recs) * 0.25 for recs in ends]
    assert e[0] == pytest.approx(e[1], rel=0.01)


def test_occupancy_follows_local_time_across_dst():
    from zoneinfo import ZoneInfo

    from prosumer_daemon.simulation.twin.params import OccupancyParams
    from prosumer_daemon.simulation.twin.schedules import occupancy_fraction

    occ = OccupancyParams(weekday=tuple(h / 100 for h in range(24)),
                          weekend=tuple(0.5 + h / 100 for h in range(24)))
    # Sunday 2021-10-31: 00:00 and 01:00 UTC are both 02:00 local (CEST, then CET)
    idx = pd.DatetimeIndex([utc(2021, 10, 31, 0), utc(2021, 10, 31, 1), utc(2021, 11, 1, 7)])
    frac = occupancy_fraction(idx, occ, ZoneInfo("Europe/Zurich"), seed=0)
    np.testing.assert_allclose(frac, [0.52, 0.52, 0.08])  # Monday 08:00 CET: weekday hour 8


def test_pv_truth_and_copies_for_the_experiment(exact):
    import copy

    inputs, sessions = reference(utc(2021, 11, 8), 1.0)
    twin = DigitalTwin(exact, utc(2021, 11, 8), inputs, sessions, seed=4)
    pv = twin.pv_available_kw(utc(2021, 11, 8), 96)
    rec = twin.step(TwinCommand())
    assert rec.p_pv_kw == -pv[0]
    assert twin.pv_available_kw(utc(2021, 11, 7, 23), 4).shape == (4,)  # look-back intervals
    with pytest.raises(InputError):
        twin.pv_available_kw(utc(2021, 11, 8, 0, 5), 1)
    # a deep copy is an independent plant that evolves exactly like the original
    clone = copy.deepcopy(twin)
    cmd = TwinCommand(phi_sh_kw={"273": 1.2}, dhw_on=True, p_bat_kw=2.0, p_ev_kw=-1.0)
    a = [twin.step(cmd) for _ in range(8)]
    b = [clone.step(cmd) for _ in range(8)]
    assert a == b and twin.measure() == clone.measure()
    twin.step(TwinCommand(p_bat_kw=5.0))
    assert twin.state().soc_bat_pct != clone.state().soc_bat_pct


def test_grid_target_mode_holds_the_flexible_sum():
    """During a DSO window the battery inverter balances SH, DHW, EV and PV to the target."""
    from datetime import UTC, datetime

    from prosumer_daemon.simulation.reference_data import load_ev_sessions, load_inputs
    from prosumer_daemon.simulation.twin import DigitalTwin, TwinCommand, load_twin_config

    start = datetime(2021, 11, 18, 10, 0, tzinfo=UTC)  # daytime: PV varies within the step
    inputs = load_inputs(start, datetime(2021, 11, 19, tzinfo=UTC))
    twin = DigitalTwin(load_twin_config("config/twin.example.yaml"), start, inputs,
                       load_ev_sessions(start, datetime(2021, 11, 19, tzinfo=UTC)), seed=3)
    rec = twin.step(TwinCommand(phi_sh_kw={"272": 1.0}, dhw_on=True, p_bat_kw=-5.0,
                                p_flex_target_kw=1.5))
    err = rec.p_net_kw - rec.p_fix_kw - 1.5
    assert 1e-6 < abs(err) < 0.02  # close, but with a real meter and loop: not exact
    free = twin.step(TwinCommand(phi_sh_kw={"272": 1.0}, dhw_on=True, p_bat_kw=0.0))
    assert abs(free.p_net_kw - free.p_fix_kw - 1.5) > 0.1


def _grid_target_twin(params, **gt):
    start = datetime(2021, 11, 18, 10, 0, tzinfo=UTC)
    inputs = synthetic(start, 1.0, ghi=0.0, p_fix_kw=0.3)
    return DigitalTwin(replace(params, grid_target=replace(params.grid_target, **gt)), start,
                       inputs, [], seed=3)


def test_grid_target_meter_bias_moves_the_delivery(exact):
    twin = _grid_target_twin(exact, meter_delay_s=0.0, response_tau_s=0.0, ramp_kw_per_s=1e6,
                             meter_bias_rel=0.02, meter_noise_rel=0.0)
    e = twin._meter_bias
    assert e != 0.0
    rec = twin.step(TwinCommand(p_flex_target_kw=2.0))  # steady loads: only the meter errs
    assert rec.p_net_kw - rec.p_fix_kw == pytest.approx(2.0 / (1.0 + e), abs=1e-6)


def test_grid_target_loop_lags_load_changes(exact):
    """SH valves switching within the PWM period: a loop that acts late misses part of each
    change in the sub-step it happens; without delay, response time and ramp it misses none."""
    cmd = TwinCommand(phi_sh_kw={"272": 0.9, "273": 0.5}, p_flex_target_kw=3.0)
    ideal = _grid_target_twin(exact, meter_delay_s=0.0, response_tau_s=0.0, ramp_kw_per_s=1e6,
                              meter_bias_rel=0.0, meter_noise_rel=0.0)
    slow = _grid_target_twin(exact, meter_delay_s=5.0, response_tau_s=20.0, ramp_kw_per_s=0.5,
                             meter_bias_rel=0.0, meter_noise_rel=0.0)
    a, b = ideal.step(cmd), slow.step(cmd)
    assert a.p_net_kw - a.p_fix_kw == pytest.approx(3.0, abs=1e-6)
    assert abs(b.p_net_kw - b.p_fix_kw - 3.0) > 0.01


def test_grid_limit_mode_caps_the_metered_import_and_follows_the_setpoint_below_it(exact):
    """The inverter's grid-limit mode: with heat pumps on and a battery setpoint of 0 the import
    would pass the cap, so the battery discharges to hold it (a real meter and loop: close, not
    exact); where the import stays under the cap it follows ``p_bat_kw``."""
    cmd = TwinCommand(phi_sh_kw={"272": 2.0, "273": 2.0}, dhw_on=True, p_bat_kw=0.0)
    free = _grid_target_twin(exact).step(cmd)
    assert free.p_gtb_kw > 2.0
    capped = _grid_target_twin(exact).step(replace(cmd, p_import_cap_kw=1.0))
    assert capped.p_bat_kw < -0.5
    assert 1.0 - 0.1 < capped.p_gtb_kw < 1.0 + 0.1 and capped.p_gtb_kw != pytest.approx(1.0)
    below = _grid_target_twin(exact).step(TwinCommand(p_bat_kw=0.5, p_import_cap_kw=5.0))
    assert below.p_bat_kw == pytest.approx(0.5, abs=1e-6)
    # an export cap: the battery charges what would go beyond it
    noon = utc(2021, 11, 20, 11)
    day = DigitalTwin(exact, noon, synthetic(noon, 1.0, ghi=250.0, p_fix_kw=0.2), seed=0,
                      initial=replace(exact.initial, soc_bat_pct=30.0))
    r = day.step(TwinCommand(p_bat_kw=0.0, p_export_cap_kw=0.5))
    assert r.p_pv_kw < -1.5 and r.p_bat_kw > 0.5
    assert -r.p_btg_kw < 0.5 + 0.1
