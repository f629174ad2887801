"""The EMHASS peer adapter (benchmarks/peer): the parameter mapping reproduces our models
exactly, EV sessions become deferrable loads, unreachable hard bands are moved. Only the last
test needs emhass (the optional extra ``peer``); it is skipped without it."""

from datetime import UTC, datetime
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from benchmarks.peer.emhass_controller import (
    DT_H,
    N_STEPS,
    _bounds,
    ev_loads,
    room_maps,
    tank_capacity_kwh_per_k,
)
from prosumer_daemon.config import load_site_config

SITE = Path(__file__).resolve().parents[2] / "config" / "site.example.yaml"


@pytest.fixture(scope="module")
def site():
    return load_site_config(SITE)


def test_room_thermal_config_reproduces_our_room_model(site):
    rng = np.random.default_rng(1)
    for rm, m in zip(site.rooms, room_maps(site), strict=True):
        t, p_w = rng.uniform(18, 24, 50), rng.uniform(0, m.nominal_w, 50)
        w = rng.uniform(-0.05, 0.1, 50)  # e_amb·T_amb + e_irr·G + c per step
        t_out = w / (1.0 - rm.a)  # the driving temperature fed to EMHASS
        emhass = (t + m.heating_rate_k_per_h * DT_H * p_w / m.nominal_w
                  - m.cooling_constant_per_h * DT_H * (t - t_out))
        ours = rm.a * t + rm.b_k_per_kw * m.cop * p_w / 1000.0 + w
        np.testing.assert_allclose(emhass, ours, rtol=0, atol=1e-12)
    # the heat pump's electric limit is shared: the rooms' nominal powers add up to it
    assert sum(m.nominal_w for m in room_maps(site)) <= site.space_heating.p_max_kw * 1000 + 1e-9


def test_tank_thermal_battery_reproduces_our_tank_model_at_the_measured_temperature(site):
    d = site.dhw
    c = tank_capacity_kwh_per_k(site)
    conversion = 3600.0 / (1000.0 * 3.6 * c)  # EMHASS: 3600 / (density · heat_capacity · V)
    t0, w = 52.0, np.array([0.03, -2.0, -5.0])
    demand = c * ((1.0 - d.a) * t0 - w)
    for on in (0.0, 1.0):
        emhass = t0 + conversion * (d.cop * on * d.p_max_kw * DT_H - demand)
        ours = d.a * t0 + d.b_k_per_kw * d.cop * d.p_max_kw * on + w
        np.testing.assert_allclose(emhass, ours, atol=1e-12)


def test_ev_sessions_become_deferrable_loads_with_the_energy_to_their_target(site):
    conn = np.zeros(N_STEPS)
    conn[:10] = 1.0
    conn[40:] = 1.0
    drive = np.zeros(N_STEPS)
    drive[10:40] = 0.5  # % per step away
    x = SimpleNamespace(ev_avail=conn, soc_ev0_pct=60.0, ev_drive_pct=drive)
    target = np.full(N_STEPS + 1, np.nan)
    target[10] = 80.0  # departure after the first session; the second one leaves beyond
    first, second = ev_loads(site, x, target)
    assert (first.start, first.end) == (0, 10)
    e = 0.2 * site.ev.capacity_kwh / site.ev.eta_ch
    assert first.hours == pytest.approx(e / site.ev.p_ch_max_kw)
    assert (second.start, second.end, second.hours) == (40, N_STEPS, 0.0)
    # a target out of reach in the window: capped at what full power gives
    x.soc_ev0_pct = 0.0
    first, _ = ev_loads(site, x, target)
    assert first.hours <= 10 * DT_H


def test_hard_bands_move_only_where_no_plan_keeps_them():
    lo = np.full(N_STEPS + 1, 22.0)
    hi = np.full(N_STEPS + 1, 23.0)
    full = 21.0 + 0.2 * np.arange(N_STEPS)  # heating at full power from 21 °C
    free = np.full(N_STEPS, 21.0)
    lo_e, hi_e, moved = _bounds(lo, hi, free, full)
    assert lo_e[0] < 21.0 and lo_e[4] < 21.8 + 1e-9 and lo_e[6] == 22.0
    assert hi_e == [23.0] * N_STEPS
    assert moved == 6


@pytest.mark.slow  # seconds: imports emhass and builds its MILP
def test_one_emhass_step_gives_setpoints_within_the_site_limits(site):
    pytest.importorskip("emhass.optimization")
    from benchmarks.peer.emhass_controller import EmhassController
    from prosumer_daemon.simulation.scenario import default_state, reference_forecasts

    fc = reference_forecasts(site, datetime(2021, 11, 16, 18, 0, tzinfo=UTC))
    st = default_state(site, fc, t_dhw_c=50.0, soc_bat_pct=50.0, soc_ev_pct=40.0)
    plan = EmhassController(site).make_step(st, fc)
    sp = plan.setpoints
    assert plan.report.status == "optimal"
    assert sum(sp.phi_sh_kw.values()) <= site.space_heating.cop * site.space_heating.p_max_kw + 1e-6
    assert -site.battery.p_ds_max_kw - 1e-6 <= sp.p_bat_kw <= site.battery.p_ch_max_kw + 1e-6
    assert 0.0 <= sp.p_ev_kw <= site.ev.p_ch_max_kw + 1e-6
