"""The paper's rule-based benchmark (DESIGN §7): hysteresis thresholds, memory across calls,
EV/battery rules, energy balance with the paper's signs, emissions and physical limits.

T0 is Monday 2021-11-15 12:00 UTC (13:00 local): the room band is [21, 25] °C until 19:00 UTC."""

from dataclasses import replace
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.domain.params import BandSchedule
from prosumer_daemon.domain.signals import PlantState
from prosumer_daemon.errors import InputError
from prosumer_daemon.models.assets import storage_coefficients
from tests.support.factories import T0, forecasts, site, state

LO = 21.0  # room lower bound at T0
TOL = 1e-9
STEP = timedelta(minutes=15)


def dark(t0=T0, n=16, **kw):
    """Forecasts without irradiance (no PV, no solar gains)."""
    return forecasts(t0, n, ghi=0.0, **kw)


def sunny(t0=T0, n=16, pv_kw=-3.0, **kw):
    """Constant irradiance giving ``pv_kw`` of PV output."""
    return forecasts(t0, n, ghi=300.0, pv_scale=pv_kw / 300.0, **kw)


def with_temps(s, temps, **kw):
    st_ = state(s, **kw)
    return replace(st_, t_room_c=dict(zip(s.room_names, temps, strict=True)))


def first_phi(plan):
    return np.array([plan.phi_sh_kw[r][0] for r in plan.phi_sh_kw])


def ev_site(self_loss_pct_per_h=20.0):
    s = site()
    return replace(s, ev=replace(s.ev, self_loss_pct_per_h=self_loss_pct_per_h))


# --- space heating ------------------------------------------------------------------------------


@pytest.mark.parametrize(("t_room", "heats"), [
    (LO - 1.0, True), (LO, True), (LO + 0.2, True), (LO + 0.2 + 1e-6, False),
    (LO + 0.5, False), (LO + 0.7, False), (LO + 2.0, False),
])
def test_sh_switch_on_threshold_from_off(t_room, heats):
    s = site()
    plan = RuleBasedController(s).make_step(state(s, t_room=t_room), dark())
    phi = first_phi(plan)
    assert np.all(phi > 0) if heats else np.all(phi == 0)
    assert plan.setpoints.p_sh_kw == pytest.approx(
        s.space_heating.p_max_kw if heats else 0.0)


@pytest.mark.parametrize(("t_second", "heats"), [
    (LO + 0.3, True), (LO + 0.7 - 1e-6, True), (LO + 0.7, False), (LO + 0.9, False),
])
def test_sh_hysteresis_memory_across_calls(t_second, heats):
    s = site()
    ctl = RuleBasedController(s)
    assert np.all(first_phi(ctl.make_step(state(s, t_room=LO + 0.1), dark())) > 0)
    plan = ctl.make_step(state(s, t_room=t_second), dark(T0 + STEP))
    assert np.all(first_phi(plan) > 0) if heats else np.all(first_phi(plan) == 0)


def test_sh_memory_with_state_advanced_from_the_plan():
    """Heat on at 21.1, the next state (the plan's boundary 1, between the thresholds) keeps
    heating; from off, the same temperature does not start heating."""
    s = site()
    ctl = RuleBasedController(s)
    p1 = ctl.make_step(state(s, t_room=LO + 0.1), dark())
    t1 = [float(p1.t_room_c[r][1]) for r in s.room_names]
    assert all(LO + 0.2 < t < LO + 0.7 for t in t1)
    p2 = ctl.make_step(with_temps(s, t1), dark(T0 + STEP))
    assert np.all(first_phi(p2) > 0)
    fresh = RuleBasedController(s).make_step(with_temps(s, t1), dark(T0 + STEP))
    assert np.all(first_phi(fresh) == 0)


def test_sh_stays_off_between_thresholds_after_switching_off():
    s = site()
    ctl = RuleBasedController(s)
    ctl.make_step(state(s, t_room=LO), dark())
    assert np.all(first_phi(ctl.make_step(state(s, t_room=LO + 0.7), dark(T0 + STEP))) == 0)
    assert np.all(first_phi(ctl.make_step(state(s, t_room=LO + 0.4), dark(T0 + 2 * STEP))) == 0)
    assert np.all(first_phi(ctl.make_step(state(s, t_room=LO + 0.2), dark(T0 + 3 * STEP))) > 0)


def test_sh_trajectory_follows_the_hysteresis():
    s = site()
    plan = RuleBasedController(s).make_step(state(s, t_room=LO - 0.3), dark(n=96, t_amb=-5.0))
    for r in s.room_names:
        on = False
        t, lo, hi, phi = (plan.t_room_c[r], plan.t_room_lo_c[r], plan.t_room_hi_c[r],
                          plan.phi_sh_kw[r])
        for k in range(plan.n):
            if t[k] >= hi[k] or t[k] >= lo[k] + 0.7:
                on = False
            elif t[k] <= lo[k] + 0.2:
                on = True
            assert (phi[k] > 0) == on, (r, k)
        assert np.any(phi > 0) and np.any(phi == 0)


@pytest.mark.parametrize(("hi", "t_room"), [(21.1, 21.1), (21.1, 21.15), (21.5, 21.5)])
def test_sh_never_heats_at_or_above_upper_bound(hi, t_room):
    s = site()
    band = BandSchedule(LO, hi)
    s = replace(s, rooms=tuple(replace(r, band=band) for r in s.rooms))
    ctl = RuleBasedController(s)
    ctl.make_step(state(s, t_room=LO - 0.5), dark())  # memory: heating on
    plan = ctl.make_step(state(s, t_room=t_room), dark(T0 + STEP))
    assert np.all(first_phi(plan) == 0)
    for r in s.room_names:  # along the whole trajectory too
        assert np.all(plan.phi_sh_kw[r][plan.t_room_c[r][:-1] >= hi] == 0)


@pytest.mark.parametrize("n_calling", [1, 2, 3])
def test_sh_full_thermal_power_shared_among_calling_rooms(n_calling):
    s = site()
    temps = [LO] * n_calling + [LO + 1.0] * (3 - n_calling)
    plan = RuleBasedController(s).make_step(with_temps(s, temps), dark())
    full = s.space_heating.cop * s.space_heating.p_max_kw
    phi = first_phi(plan)
    np.testing.assert_allclose(phi[:n_calling], full / n_calling)
    np.testing.assert_array_equal(phi[n_calling:], 0.0)
    assert plan.p_sh_kw[0] == pytest.approx(s.space_heating.p_max_kw)


def test_sh_share_capped_by_phi_max():
    s = site()
    s = replace(s, rooms=(replace(s.rooms[0], phi_max_kw=1.0),) + s.rooms[1:])
    plan = RuleBasedController(s).make_step(state(s, t_room=LO), dark())
    full = s.space_heating.cop * s.space_heating.p_max_kw
    np.testing.assert_allclose(first_phi(plan), [1.0, full / 3, full / 3])


# --- domestic hot water -------------------------------------------------------------------------


@pytest.mark.parametrize(("t_dhw", "on"), [(40.0, True), (54.99, True), (55.0, False),
                                           (58.0, False), (60.0, False)])
def test_dhw_switch_on_below_55_from_off(t_dhw, on):
    s = site()
    plan = RuleBasedController(s).make_step(state(s, t_dhw=t_dhw), dark())
    assert plan.setpoints.dhw_on is on
    assert plan.p_dhw_kw[0] == pytest.approx(s.dhw.p_max_kw if on else 0.0)


@pytest.mark.parametrize(("t_second", "on"), [(55.0, True), (57.5, True), (59.99, True),
                                              (60.0, False), (61.0, False)])
def test_dhw_hysteresis_memory_across_calls(t_second, on):
    s = site()
    ctl = RuleBasedController(s)
    assert ctl.make_step(state(s, t_dhw=54.0), dark()).setpoints.dhw_on
    assert ctl.make_step(state(s, t_dhw=t_second), dark(T0 + STEP)).setpoints.dhw_on is on


def test_dhw_stays_off_between_55_and_60_after_reaching_60():
    s = site()
    ctl = RuleBasedController(s)
    ctl.make_step(state(s, t_dhw=50.0), dark())
    assert not ctl.make_step(state(s, t_dhw=60.0), dark(T0 + STEP)).setpoints.dhw_on
    assert not ctl.make_step(state(s, t_dhw=57.0), dark(T0 + 2 * STEP)).setpoints.dhw_on
    assert ctl.make_step(state(s, t_dhw=54.9), dark(T0 + 3 * STEP)).setpoints.dhw_on


def test_dhw_trajectory_follows_the_hysteresis():
    s = site()
    draws = np.tile([0.0, 0.0, 30.0, 0.0], 24)
    plan = RuleBasedController(s).make_step(state(s, t_dhw=52.0), dark(n=96, draws=draws))
    on = False
    for k in range(plan.n):
        t = plan.t_dhw_c[k]
        if t >= 60.0:
            on = False
        elif t < 55.0:
            on = True
        assert plan.z_dhw[k] == (1.0 if on else 0.0), k
    assert np.any(plan.z_dhw == 1) and np.any(plan.z_dhw == 0)
    np.testing.assert_allclose(plan.p_dhw_kw, s.dhw.p_max_kw * plan.z_dhw)


# --- EV -----------------------------------------------------------------------------------------


def test_ev_full_power_from_arrival_until_full():
    s = site()
    conn = np.r_[np.zeros(4), np.ones(44)]
    plan = RuleBasedController(s).make_step(state(s, soc_ev=30.0), dark(n=48, connected=conn))
    p, soc = plan.p_ev_ch_kw, plan.soc_ev_pct
    np.testing.assert_array_equal(p[:4], 0.0)
    full = int(np.argmax(soc >= 99.9))  # first boundary at ~100 %
    assert full > 4
    np.testing.assert_allclose(p[4:full - 1], s.ev.p_ch_max_kw)
    assert 0.0 < p[full - 1] <= s.ev.p_ch_max_kw
    np.testing.assert_array_equal(p[full:], 0.0)
    assert soc[full] == pytest.approx(100.0)
    assert np.all(soc <= 100.0 + TOL)
    np.testing.assert_array_equal(plan.p_ev_ds_kw, 0.0)


def test_ev_plugged_in_at_first_call_is_an_arrival():
    s = site()
    plan = RuleBasedController(s).make_step(state(s, soc_ev=60.0, ev_connected=True),
                                            dark(connected=np.ones(16)))
    assert plan.setpoints.p_ev_kw == pytest.approx(s.ev.p_ch_max_kw)


def test_ev_full_mode_kept_across_calls_and_no_rearrival_while_plugged():
    s = site()
    conn = np.ones(16)
    ctl = RuleBasedController(s)
    ctl.make_step(state(s, soc_ev=40.0, ev_connected=True), dark(connected=conn))
    nxt = ctl.make_step(state(s, soc_ev=60.0, ev_connected=True), dark(T0 + STEP, connected=conn))
    assert nxt.setpoints.p_ev_kw == pytest.approx(s.ev.p_ch_max_kw)  # still "to full"
    ctl = RuleBasedController(s)
    ctl.make_step(state(s, soc_ev=100.0, ev_connected=True), dark(connected=conn))
    nxt = ctl.make_step(state(s, soc_ev=60.0, ev_connected=True), dark(T0 + STEP, connected=conn))
    assert nxt.setpoints.p_ev_kw == 0.0  # full once: now only the SOC_min hysteresis


def test_ev_hold_hysteresis_across_calls():
    s = site()
    conn = np.ones(4)
    ctl = RuleBasedController(s)
    t = T0

    def p_ev(soc):
        nonlocal t
        plan = ctl.make_step(state(s, soc_ev=soc, ev_connected=True), dark(t, n=4, connected=conn))
        t += STEP
        return plan.setpoints.p_ev_kw

    assert p_ev(100.0) == 0.0
    assert p_ev(20.0) == 0.0  # at SOC_min: no charging
    assert p_ev(19.9) == pytest.approx(s.ev.p_ch_max_kw)  # below SOC_min: charge
    assert p_ev(22.0) == pytest.approx(s.ev.p_ch_max_kw)  # keeps charging inside the band
    assert p_ev(24.99) == pytest.approx(s.ev.p_ch_max_kw)
    assert p_ev(25.0) == 0.0  # stops at SOC_min + 5
    assert p_ev(22.0) == 0.0  # and stays off inside the band


def test_ev_hold_trajectory_keeps_soc_min():
    s = ev_site(self_loss_pct_per_h=20.0)
    plan = RuleBasedController(s).make_step(state(s, soc_ev=100.0, ev_connected=True),
                                            dark(n=96, connected=np.ones(96)))
    soc, p = plan.soc_ev_pct, plan.p_ev_ch_kw
    smin = s.ev.soc_min_pct
    charging = False
    for k in range(plan.n):
        if soc[k] < smin:
            charging = True
        elif soc[k] >= smin + 5.0:
            charging = False
        assert (p[k] > 0) == charging, k
        if charging:
            assert p[k] == pytest.approx(s.ev.p_ch_max_kw)
    assert np.any(p > 0)
    c = storage_coefficients(s.ev, 0.25)
    assert soc.min() >= c.a * smin - TOL  # at most one step of self-loss below SOC_min


def test_ev_zero_power_while_away():
    s = site()
    conn = np.r_[np.ones(6), np.zeros(10)]
    # the state says unplugged now although the forecast says plugged: the state wins
    plan = RuleBasedController(s).make_step(state(s, soc_ev=10.0, ev_connected=False),
                                            dark(connected=conn))
    assert plan.setpoints.p_ev_kw == 0.0
    assert plan.ev_connected[0] == 0.0
    away = plan.ev_connected == 0
    np.testing.assert_array_equal(plan.p_ev_ch_kw[away], 0.0)
    np.testing.assert_array_equal(plan.p_ev_ds_kw, 0.0)
    plan = RuleBasedController(s).make_step(state(s, soc_ev=10.0, ev_connected=True),
                                            dark(connected=conn))
    np.testing.assert_array_equal(plan.p_ev_ch_kw[6:], 0.0)
    assert np.all(plan.p_ev_ch_kw[:6] > 0)


def test_ev_rearrival_charges_to_full_again():
    s = site()
    conn = np.r_[np.ones(2), np.zeros(4), np.ones(30)]
    drive = np.r_[np.zeros(2), np.full(4, 5.0), np.zeros(30)]
    plan = RuleBasedController(s).make_step(state(s, soc_ev=100.0, ev_connected=True),
                                            dark(n=36, connected=conn, drive=drive))
    assert plan.soc_ev_pct[6] == pytest.approx(60.0)
    np.testing.assert_array_equal(plan.p_ev_ch_kw[:6], 0.0)
    assert plan.p_ev_ch_kw[6] == pytest.approx(s.ev.p_ch_max_kw)
    assert plan.soc_ev_pct[-1] == pytest.approx(100.0)


# --- battery ------------------------------------------------------------------------------------


@pytest.mark.parametrize("pv_kw", [-1.0, -3.0, -8.0])
def test_battery_charges_with_pv_production_up_to_its_limits(pv_kw):
    s = site()
    plan = RuleBasedController(s).make_step(state(s, soc_bat=50.0), sunny(n=6, pv_kw=pv_kw))
    np.testing.assert_allclose(plan.p_bat_ch_kw, min(-pv_kw, s.battery.p_ch_max_kw))
    np.testing.assert_array_equal(plan.p_bat_ds_kw, 0.0)  # no discharge while PV produces


def test_battery_stops_at_full_without_overshoot():
    s = site()
    plan = RuleBasedController(s).make_step(state(s, soc_bat=80.0), sunny(n=16, pv_kw=-5.0))
    soc, ch = plan.soc_bat_pct, plan.p_bat_ch_kw
    assert np.all(soc <= 100.0 + TOL)
    assert soc[-1] == pytest.approx(100.0, abs=0.01)
    assert ch[0] == pytest.approx(5.0)
    assert ch[-1] < 0.1  # only the self-loss is topped up
    assert np.all(plan.p_btg_kw[-4:] < 0)  # the surplus is exported


def test_battery_discharges_only_to_cover_the_other_loads():
    s = site()
    plan = RuleBasedController(s).make_step(state(s, t_room=LO, t_dhw=50.0, soc_bat=80.0),
                                            dark(p_fix=0.4))
    assert plan.p_sh_kw[0] > 0 and plan.p_dhw_kw[0] > 0
    assert plan.setpoints.p_bat_kw == pytest.approx(plan.p_bat_ds_kw[0])
    other = plan.p_sh_kw + plan.p_dhw_kw + plan.p_ev_ch_kw + plan.p_fix_kw
    np.testing.assert_allclose(-plan.p_bat_ds_kw, other)
    np.testing.assert_allclose(plan.p_gtb_kw, 0.0, atol=TOL)
    np.testing.assert_allclose(plan.p_btg_kw, 0.0, atol=TOL)  # never discharges into the grid
    np.testing.assert_array_equal(plan.p_bat_ch_kw, 0.0)


def test_battery_discharge_limited_by_power_rating():
    s = site()
    plan = RuleBasedController(s).make_step(state(s, t_room=23.0, t_dhw=58.0, soc_bat=80.0),
                                            dark(n=4, p_fix=8.0))
    np.testing.assert_allclose(plan.p_bat_ds_kw, -s.battery.p_ds_max_kw)
    np.testing.assert_allclose(plan.p_gtb_kw, 8.0 - s.battery.p_ds_max_kw)


@pytest.mark.parametrize("soc0", [5.0, 10.0, 12.0])
def test_battery_never_discharges_below_soc_min(soc0):
    s = site()
    plan = RuleBasedController(s).make_step(state(s, soc_bat=soc0), dark(n=32, p_fix=3.0))
    soc, ds = plan.soc_bat_pct, plan.p_bat_ds_kw
    smin = s.battery.soc_min_pct
    assert np.all(soc[1:][ds < 0] >= smin - TOL)
    assert np.all(soc[1:] >= min(soc0, smin) * 0.999)  # below SOC_min only by self-loss
    if soc0 <= smin:
        np.testing.assert_array_equal(ds, 0.0)
    np.testing.assert_array_equal(plan.p_bat_ch_kw, 0.0)  # never charges from the grid


def test_battery_never_charges_from_the_grid_at_night():
    s = site()
    ci = np.r_[np.full(8, 20.0), np.full(8, 400.0)]  # cheap-carbon night hours
    plan = RuleBasedController(s).make_step(state(s, soc_bat=0.0), dark(ci=ci))
    np.testing.assert_array_equal(plan.p_bat_ch_kw, 0.0)


# --- balance, emissions, setpoints --------------------------------------------------------------


def check_plan(s, plan):
    """Energy balance with the paper's signs, physical limits and battery/EV rules."""
    total = (plan.p_sh_kw + plan.p_dhw_kw + plan.p_bat_ch_kw + plan.p_bat_ds_kw + plan.p_ev_ch_kw
             + plan.p_ev_ds_kw + plan.p_pv_kw + plan.p_fix_kw)
    np.testing.assert_allclose(plan.p_gtb_kw + plan.p_btg_kw, total, atol=1e-9)
    assert np.all(plan.p_gtb_kw >= 0) and np.all(plan.p_btg_kw <= 0)
    assert np.all((plan.p_gtb_kw == 0) | (plan.p_btg_kw == 0))
    assert np.all(plan.p_bat_ch_kw <= -plan.p_pv_kw + TOL)  # never charges from the grid
    b, e = s.battery, s.ev
    assert np.all((plan.p_bat_ch_kw >= 0) & (plan.p_bat_ch_kw <= b.p_ch_max_kw + TOL))
    assert np.all((plan.p_bat_ds_kw <= 0) & (plan.p_bat_ds_kw >= -b.p_ds_max_kw - TOL))
    assert np.all((plan.p_bat_ch_kw == 0) | (plan.p_bat_ds_kw == 0))
    assert np.all((plan.p_ev_ch_kw >= 0) & (plan.p_ev_ch_kw <= e.p_ch_max_kw + TOL))
    assert np.all((plan.p_ev_ds_kw <= 0) & (plan.p_ev_ds_kw >= -e.p_ds_max_kw - TOL))
    assert np.all(plan.p_ev_ch_kw[plan.ev_connected == 0] == 0)
    for soc in (plan.soc_bat_pct, plan.soc_ev_pct):
        assert np.all((soc >= -TOL) & (soc <= 100.0 + TOL))
    assert np.all(plan.soc_bat_pct[1:][plan.p_bat_ds_kw < 0] >= b.soc_min_pct - TOL)
    phi = np.array([plan.phi_sh_kw[r] for r in s.room_names])
    assert np.all(phi >= 0)
    assert np.all(phi.sum(axis=0) <= s.space_heating.cop * s.space_heating.p_max_kw + TOL)
    np.testing.assert_allclose(plan.p_sh_kw, phi.sum(axis=0) / s.space_heating.cop)
    assert np.all((plan.p_sh_kw >= 0) & (plan.p_sh_kw <= s.space_heating.p_max_kw + TOL))
    assert set(np.unique(plan.z_dhw)) <= {0.0, 1.0}
    assert np.all((plan.p_dhw_kw >= 0) & (plan.p_dhw_kw <= s.dhw.p_max_kw + TOL))
    for arr in (plan.t_dhw_c, plan.soc_bat_pct, plan.soc_ev_pct, plan.p_gtb_kw, plan.p_btg_kw):
        assert np.all(np.isfinite(arr))


def test_energy_balance_with_import_and_export():
    s = site()
    plan = RuleBasedController(s).make_step(
        state(s, t_room=LO, t_dhw=50.0, soc_bat=90.0, soc_ev=30.0, ev_connected=True),
        forecasts(T0 - timedelta(hours=6), 96, connected=np.r_[np.ones(60), np.zeros(36)],
                  pv_scale=-0.03))
    check_plan(s, plan)
    assert np.any(plan.p_gtb_kw > 0) and np.any(plan.p_btg_kw < 0)


def test_emissions_in_report():
    s = site()
    plan = RuleBasedController(s).make_step(state(s, t_room=LO, t_dhw=50.0, soc_bat=90.0),
                                            forecasts(T0 - timedelta(hours=6), 96,
                                                      pv_scale=-0.03))
    assert np.any(plan.p_btg_kw < 0)  # exports must not count
    expected = float(np.sum(plan.ci_g_per_kwh * plan.p_gtb_kw * plan.dt_h)) / 1000.0
    assert expected > 0
    assert plan.report.emissions_kg == pytest.approx(expected, rel=1e-12)
    assert plan.report.status == "rule_based"


def test_setpoints_are_the_first_step_of_the_plan():
    s = site()
    plan = RuleBasedController(s).make_step(
        state(s, t_room=LO, t_dhw=50.0, soc_ev=30.0, ev_connected=True),
        sunny(connected=np.ones(16)))
    sp = plan.setpoints
    assert sp.p_bat_kw == pytest.approx(plan.p_bat_ch_kw[0] + plan.p_bat_ds_kw[0])
    assert sp.p_ev_kw == pytest.approx(plan.p_ev_ch_kw[0])
    assert sp.p_sh_kw == pytest.approx(plan.p_sh_kw[0])
    assert sp.phi_sh_kw == {r: plan.phi_sh_kw[r][0] for r in s.room_names}
    assert sp.dhw_on and sp.p_dhw_kw == pytest.approx(s.dhw.p_max_kw)
    assert sp.valid_from_utc == T0


def test_only_the_first_step_decisions_are_remembered():
    """A long plan switching DHW on and off must not leak its last step into the memory."""
    s = site()
    ctl = RuleBasedController(s)
    plan = ctl.make_step(state(s, t_dhw=58.0), dark(n=96, draws=np.full(96, 30.0)))
    assert plan.z_dhw[0] == 0 and plan.z_dhw[-1] == 1  # cools below 55 later in the plan
    assert not ctl.make_step(state(s, t_dhw=57.0), dark(T0 + STEP)).setpoints.dhw_on
    ctl.reset()
    assert ctl.memory is None


@pytest.mark.parametrize("bad", ["nan_room", "nan_soc", "dt", "empty"])
def test_invalid_inputs_raise_input_error(bad):
    s = site()
    stt, fc = state(s), dark()
    if bad == "nan_room":
        stt = with_temps(s, [float("nan"), 22.0, 22.0])
    elif bad == "nan_soc":
        stt = replace(stt, soc_bat_pct=float("nan"))
    elif bad == "dt":
        fc = replace(fc, dt_base_min=60)
    else:
        fc = dark(n=0)
    with pytest.raises(InputError):
        RuleBasedController(s).make_step(stt, fc)


# --- property: physically possible states give physically possible plans ------------------------


SITE = site()


@st.composite
def cases(draw):
    plugged = draw(st.booleans())
    stt = PlantState(
        t_room_c={r: draw(st.floats(10.0, 30.0)) for r in SITE.room_names},
        t_dhw_c=draw(st.floats(30.0, 70.0)), soc_bat_pct=draw(st.floats(0.0, 100.0)),
        soc_ev_pct=draw(st.floats(0.0, 100.0)), ev_connected=plugged)
    t0 = datetime(2021, 11, 15, tzinfo=UTC) + timedelta(minutes=15 * draw(st.integers(0, 95)))
    leave = draw(st.integers(1, 48)) if plugged else 0
    back = draw(st.integers(leave, 48))
    conn = np.r_[np.ones(leave), np.zeros(back - leave), np.ones(48 - back)]
    fc = forecasts(t0, 48, connected=conn, t_amb=draw(st.floats(-15.0, 20.0)),
                   p_fix=draw(st.floats(0.0, 6.0)), pv_scale=draw(st.floats(-0.04, 0.0)),
                   draws=np.full(48, draw(st.floats(0.0, 20.0))))
    return stt, fc, draw(st.integers(0, 2))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_plans_stay_within_physical_limits(case):
    stt, fc, n_calls = case
    ctl = RuleBasedController(SITE)
    for _ in range(n_calls):  # some memory from earlier calls
        ctl.make_step(stt, fc)
    check_plan(SITE, ctl.make_step(stt, fc))


def test_selfconsumption_baseline_stores_only_the_surplus_and_hands_the_battery_over():
    """The second fixed baseline: the same rules, the battery in the inverter's self-consumption
    mode — its plan charges only the PV surplus (all PV with the paper's rule), and the
    setpoints hand the battery to the inverter."""
    s = site()
    st_ = state(s, t_room=LO, t_dhw=50.0, soc_bat=40.0)
    paper = RuleBasedController(s).make_step(st_, sunny(pv_kw=-3.0, p_fix=0.4))
    own = RuleBasedController(s, self_consumption=True).make_step(st_,
                                                                   sunny(pv_kw=-3.0, p_fix=0.4))
    assert not paper.setpoints.battery_self_consumption
    assert own.setpoints.battery_self_consumption and own.controller == "selfconsumption"
    loads = own.p_sh_kw + own.p_dhw_kw + own.p_ev_ch_kw + own.p_fix_kw
    surplus = np.maximum(-(own.p_pv_kw + loads), 0.0)
    np.testing.assert_allclose(own.p_bat_ch_kw, np.minimum(surplus, s.battery.p_ch_max_kw),
                               atol=1e-6)
    assert paper.p_bat_ch_kw[0] == pytest.approx(3.0)  # the paper's rule: all of the PV
    assert own.p_bat_ch_kw[0] < paper.p_bat_ch_kw[0]  # the heat pumps take their share first
