"""The OCP: DPP, balance, binaries, EV targets, robustness, oracles and a hand-worked case."""

from dataclasses import replace
from datetime import datetime, timedelta

import numpy as np
import pytest

from prosumer_daemon.domain.params import BandRule, BandSchedule, GridSpec
from prosumer_daemon.errors import InputError, SolveError, SolverTimeout
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.optimization.problem import OcpProblem
from tests.support.factories import ALL_DAYS, T0, UTC, forecasts, site, state
from tests.support.plans import check_balance_and_limits, evening_forecasts


@pytest.fixture(scope="module")
def milp():
    return MpcController(site(), mode="milp")


@pytest.fixture(scope="module")
def relaxed():
    return MpcController(site(), mode="relaxed")


@pytest.mark.parametrize("mode", ["milp", "relaxed"])
@pytest.mark.parametrize("steps", [None, (15,) * 96])
def test_problem_is_dpp(mode, steps):
    s = site() if steps is None else site(steps=steps)
    from prosumer_daemon.optimization.mpc import grid_for
    ocp = OcpProblem(s, grid_for(s), mode)
    assert ocp.is_dpp()
    if mode == "relaxed":
        assert ocp.n_binaries == 0
    else:  # DHW, battery, EV, grid binaries on the first 4 steps by default
        assert ocp.n_binaries == 16


@pytest.mark.parametrize("fixture", ["milp", "relaxed"])
def test_energy_balance_with_paper_signs(fixture, request):
    ctl = request.getfixturevalue(fixture)
    s = ctl.site
    plan = ctl.make_step(state(s, soc_ev=30, ev_connected=True), evening_forecasts())
    check_balance_and_limits(plan, s)
    assert plan.report.status in ("optimal", "optimal_inaccurate")
    # with PV forecast zero at night the export is only battery/EV discharge
    assert plan.p_flex_kw == pytest.approx(plan.p_gtb_kw + plan.p_btg_kw - plan.p_fix_kw)


def test_dhw_binary_steps_are_zero_or_pmax(milp):
    s = milp.site
    plan = milp.make_step(state(s, t_dhw=46.0), evening_forecasts())
    n_bin = milp.ocp.dhw.n_bin
    assert n_bin == 4
    p = plan.p_dhw_kw[:n_bin]
    assert np.all(np.isclose(p, 0.0, atol=1e-6) | np.isclose(p, s.dhw.p_max_kw, atol=1e-6))


def test_all_binaries_every_step():
    s = site(dhw_binary_steps=None, battery_binary_steps=None, ev_binary_steps=None,
             grid_binary_steps=None, time_limit_s=20.0, mip_rel_gap=0.05)
    ctl = MpcController(s)
    plan = ctl.make_step(state(s, soc_ev=30, ev_connected=True), evening_forecasts())
    assert ctl.ocp.n_binaries == 4 * 33
    z = plan.z_dhw
    assert np.all(np.isclose(z, 0, atol=1e-6) | np.isclose(z, 1, atol=1e-6))
    for ch, ds in ((plan.p_bat_ch_kw, plan.p_bat_ds_kw), (plan.p_ev_ch_kw, plan.p_ev_ds_kw),
                   (plan.p_gtb_kw, plan.p_btg_kw)):
        assert np.all(np.minimum(np.abs(ch), np.abs(ds)) <= 1e-6)


def test_no_simultaneous_charge_discharge_where_binaries_on(milp):
    s = milp.site
    # a sunny noon with PV surplus: the relaxation would like to burn surplus in round trips
    fc = forecasts(T0, ghi=600.0, ci=np.r_[np.full(16, 20.0), np.full(80, 250.0)])
    plan = milp.make_step(state(s, soc_bat=60, soc_ev=50, ev_connected=True),
                          replace_connected(fc, np.ones(96)))
    n = 4
    for ch, ds in ((plan.p_bat_ch_kw, plan.p_bat_ds_kw), (plan.p_ev_ch_kw, plan.p_ev_ds_kw),
                   (plan.p_gtb_kw, plan.p_btg_kw)):
        assert np.all(np.minimum(np.abs(ch[:n]), np.abs(ds[:n])) <= 1e-6)


def replace_connected(fc, conn):
    return replace(fc, ev_connected=np.asarray(conn, float))


def test_ev_departure_target_met_when_reachable(milp):
    s = milp.site
    # 14 h plugged in, 30 % → 80 % needs 25 kWh / 0.92: easily reachable
    plan = milp.make_step(state(s, soc_ev=30, ev_connected=True), evening_forecasts())
    k = int(np.flatnonzero(np.isfinite(plan.ev_target_soc_pct))[0])
    assert plan.soc_ev_pct[k] >= 80.0 - 1e-4
    assert plan.report.ev_departure_penalty_g == pytest.approx(0.0, abs=1e-3)
    assert np.all(plan.p_ev_ch_kw[k:] == pytest.approx(0.0, abs=1e-6))


def test_unreachable_ev_target_still_gives_a_plan(milp):
    s = milp.site
    t0 = datetime(2021, 11, 15, 17, 0, tzinfo=UTC)
    conn = np.r_[np.ones(4), np.zeros(92)]  # leaves in one hour at 5 %
    tgt = np.full(97, np.nan)
    tgt[4] = 80.0
    plan = milp.make_step(state(s, soc_ev=5, ev_connected=True),
                          forecasts(t0, connected=conn, targets=tgt))
    # charges flat out for the hour it has: +7 kW · 1 h · 0.92 / 50 kWh = +12.88 %
    assert plan.soc_ev_pct[4] == pytest.approx(5 + 12.88, abs=1e-3)
    assert plan.report.ev_departure_penalty_g > 0


@pytest.mark.parametrize("fixture", ["milp", "relaxed"])
def test_room_4k_below_band_still_plans(fixture, request):
    ctl = request.getfixturevalue(fixture)
    s = ctl.site
    t0 = datetime(2021, 11, 15, 22, 0, tzinfo=UTC)  # night band 22–23 °C
    plan = ctl.make_step(state(s, t_room=18.0), forecasts(t0))
    check_balance_and_limits(plan, s)
    # heats flat out at first and recovers the band
    assert plan.p_sh_kw[0] == pytest.approx(s.space_heating.p_max_kw, abs=1e-4)
    assert plan.report.penalties_g["eps_sh_lo"] > 0


def test_heating_moves_into_low_carbon_window(relaxed):
    """Oracle: with a cheap window 10–14 UTC the SH energy shifts into it (daytime band 21–25)."""
    s = relaxed.site
    t0 = datetime(2021, 11, 15, 6, 0, tzinfo=UTC)
    hours = np.array([(t0 + timedelta(minutes=15 * i)).hour for i in range(96)])
    window = (hours >= 10) & (hours < 14)
    flat = forecasts(t0, ci=np.full(96, 200.0), ghi=0.0)
    dip = forecasts(t0, ci=np.where(window, 20.0, 200.0), ghi=0.0)
    st = state(s, t_room=21.6, soc_bat=10.0)
    # keep the battery out of it so the room is the only store
    ctl = MpcController(replace(s, battery=replace(s.battery, p_ch_max_kw=1e-6, p_ds_max_kw=1e-6)),
                        mode="relaxed")

    def window_share(fc):
        plan = ctl.make_step(st, fc)
        starts = np.array([(t - t0).total_seconds() / 3600 for t in plan.starts_utc])
        e = plan.p_sh_kw * plan.dt_h
        in_w = (starts >= 4) & (starts < 8)
        return e[in_w].sum() / e.sum(), plan

    share_flat, _ = window_share(flat)
    share_dip, plan = window_share(dip)
    assert share_dip > share_flat + 0.3
    # and the rooms come out of the window warmer than they went in (pre-heating)
    k_end = int(np.flatnonzero(np.isclose(np.cumsum(plan.dt_h), 8.0))[0]) + 1
    assert plan.t_room_c["272"][k_end] > 22.0


def test_hand_worked_three_step_case():
    """One lossy room, three 15-min steps, carbon [300, 100, 300] g/kWh, band ≥ 21 °C.

    Hand solution: hold 21 °C in step 0 (φ = (21 − 0.99·21)/0.1 = 2.1 kW), pre-heat in the cheap
    step 1 so that step 2 needs no heat (T2 = 21/0.99 → φ1 = (21/0.99 − 20.79)/0.1 = 4.2121…),
    φ2 = 0. Emissions (COP 4, 0.2 kW base load): 0.25·(300·0.725 + 100·(φ1/4 + 0.2) + 300·0.2) g.
    """
    band = BandSchedule(21.0, 30.0)
    s = site(steps=(15, 15, 15))
    rm = replace(s.rooms[0], a=0.99, b_k_per_kw=0.1, e_amb=0.0, e_irr_k_per_w_m2=0.0, c_k=0.0,
                 band=band)
    s = replace(
        s, rooms=(rm,),
        dhw=replace(s.dhw, a=1.0, c_k=0.0, band=BandSchedule(0.0, 100.0)),
        battery=replace(s.battery, p_ch_max_kw=0.0, p_ds_max_kw=0.0),
        horizon=GridSpec((15, 15, 15)),
    )
    fc = forecasts(T0, n=3, ci=[300.0, 100.0, 300.0], t_amb=0.0, ghi=0.0, p_fix=0.2)
    st = state(s, t_room=21.0, t_dhw=50.0, soc_bat=10.0)
    phi1 = (21 / 0.99 - 0.99 * 21) / 0.1
    expected_g = 0.25 * (300 * (2.1 / 4 + 0.2) + 100 * (phi1 / 4 + 0.2) + 300 * 0.2)
    # w2 = 1e5: the first PWL segment costs 0.125·w2·Δτ = 3125 g/K, far above heating's marginal
    # 187.5 g/K, so the MILP holds the band exactly. The exact quadratic near zero lets the
    # relaxation dip by x = 187.5 / (2·w2·Δτ) = 3.75 mK, hence its looser tolerance.
    s = replace(s, weights=replace(s.weights, w2=1e5),
                solver=replace(s.solver, mip_rel_gap=1e-9))
    for mode, tol in (("milp", 1e-6), ("relaxed", 0.05)):
        plan = MpcController(s, mode=mode).make_step(st, fc)
        np.testing.assert_allclose(plan.phi_sh_kw[rm.name], [2.1, phi1, 0.0], atol=tol)
        np.testing.assert_allclose(plan.t_room_c[rm.name], [21.0, 21.0, 21 / 0.99, 21.0],
                                   atol=tol / 10)
        np.testing.assert_allclose(plan.p_gtb_kw, [2.1 / 4 + 0.2, phi1 / 4 + 0.2, 0.2],
                                   atol=tol)
        assert plan.report.emissions_kg * 1000 == pytest.approx(expected_g, rel=tol)
        assert plan.p_dhw_kw == pytest.approx(np.zeros(3), abs=1e-7)
        assert plan.setpoints.phi_sh_kw[rm.name] == pytest.approx(2.1, abs=tol)


def test_inputs_are_validated(milp):
    s = milp.site
    with pytest.raises(InputError, match="t_room_c"):
        milp.make_step(replace(state(s), t_room_c={"272": 22.0}), forecasts(T0))
    with pytest.raises(InputError, match="base steps"):
        milp.make_step(state(s), forecasts(T0, n=40))
    with pytest.raises(InputError, match="t_dhw_c"):
        milp.make_step(replace(state(s), t_dhw_c=float("nan")), forecasts(T0))
    with pytest.raises(InputError, match="ci_g_per_kwh"):
        forecasts(T0, ci=np.full(96, -1.0))


def test_soc_outside_range_is_clamped_and_reported(milp):
    plan = milp.make_step(state(milp.site, soc_bat=100.4), forecasts(T0))
    assert plan.soc_bat_pct[0] == 100.0
    assert "soc_bat_pct=100.4" in plan.report.message


def test_time_limit_gives_incumbent_or_typed_error():
    s = site(dhw_binary_steps=None, battery_binary_steps=None, ev_binary_steps=None,
             grid_binary_steps=None, time_limit_s=0.001, mip_rel_gap=0.0)
    ctl = MpcController(s)
    try:
        plan = ctl.make_step(state(s, soc_ev=30, ev_connected=True), evening_forecasts())
    except SolverTimeout as err:
        assert err.report is not None and err.report.status == "failed"
    else:
        assert plan.report.status == "time_limit"
        check_balance_and_limits(plan, s)


def test_solver_failure_is_typed(monkeypatch, milp):
    import cvxpy as cp

    def boom(*a, **k):
        raise cp.error.SolverError("injected")

    ctl = MpcController(milp.site)
    monkeypatch.setattr(ctl.ocp.problem, "solve", boom)
    with pytest.raises(SolveError, match="injected"):
        ctl.make_step(state(ctl.site), forecasts(T0))


def test_weekly_band_reaches_the_ocp(milp):
    s = milp.site
    # Sunday 2021-11-21 03:00 UTC = 04:00 local: Legionella band 59–60 °C
    t0 = datetime(2021, 11, 21, 2, 0, tzinfo=UTC)
    plan = milp.make_step(state(s, t_dhw=50.0), forecasts(t0))
    starts = np.array([(t - t0).total_seconds() / 3600 for t in plan.starts_utc] + [24.0])
    lo = plan.t_dhw_lo_c
    assert np.all(lo[(starts >= 1) & (starts < 3)] == 59.0)
    assert np.all(lo[starts >= 3.0] == 45.0)
    # the plan heats the tank into the boost band by 04:00 local
    k = int(np.flatnonzero(starts == 2.0)[0])
    assert plan.t_dhw_c[k] >= 59.0 - 0.3
    assert ALL_DAYS  # the factory's room band applies every day
    assert BandRule


def test_plan_on_coarse_grid_equals_base_step_simulation(relaxed):
    """Resampling inside the OCP: simulating the base-step models with each grid step's inputs
    held over its 15-min sub-steps reproduces the planned states at every boundary."""
    from prosumer_daemon.models.assets import room_step, soc_step, tank_step

    s = relaxed.site
    fc = evening_forecasts()
    plan = relaxed.make_step(state(s, soc_ev=30, ev_connected=True, t_dhw=48.0), fc)
    m = [int(round(dt * 4)) for dt in plan.dt_h]
    assert sorted(set(m)) == [1, 2, 4]
    t_room = {r.name: plan.t_room_c[r.name][0] for r in s.rooms}
    t_dhw, soc_b, soc_e = plan.t_dhw_c[0], plan.soc_bat_pct[0], plan.soc_ev_pct[0]
    j = 0
    for k, mk in enumerate(m):
        for _ in range(mk):
            for r in s.rooms:
                t_room[r.name] = room_step(r, t_room[r.name], plan.phi_sh_kw[r.name][k],
                                           fc.t_amb_c[j], fc.ghi_w_per_m2[j])
            t_dhw = tank_step(s.dhw, t_dhw, plan.z_dhw[k], fc.dhw_draw_l[j], fc.t_amb_c[j])
            soc_b = soc_step(s.battery, 0.25, soc_b, plan.p_bat_ch_kw[k], plan.p_bat_ds_kw[k])
            soc_e = soc_step(s.ev, 0.25, soc_e, plan.p_ev_ch_kw[k], plan.p_ev_ds_kw[k],
                             fc.ev_drive_kwh[j])
            j += 1
        for r in s.rooms:
            assert t_room[r.name] == pytest.approx(plan.t_room_c[r.name][k + 1], abs=1e-6)
        assert t_dhw == pytest.approx(plan.t_dhw_c[k + 1], abs=1e-6)
        assert soc_b == pytest.approx(plan.soc_bat_pct[k + 1], abs=1e-6)
        assert soc_e == pytest.approx(plan.soc_ev_pct[k + 1], abs=1e-6)


def test_pv_curtailment_variable_when_configured():
    s = site()
    s = replace(s, pv=replace(s.pv, curtailment=True))
    ctl = MpcController(s)
    fc = forecasts(T0, ghi=700.0, p_fix=0.1)
    plan = ctl.make_step(state(s, soc_bat=100.0, soc_ev=100.0), fc)
    check_balance_and_limits(plan, s)
    assert np.all(plan.p_pv_kw >= plan.p_pv_forecast_kw - 1e-6)
    # export is free in the base objective, so nothing is curtailed and no limit is written
    if np.all(plan.p_pv_kw <= plan.p_pv_forecast_kw + 1e-6):
        assert plan.setpoints.p_pv_limit_kw is None
    assert ctl.ocp.p_pv is not ctl.ocp.p_pv_hat


def test_measured_unplugged_ev_overrides_the_forecast_window(milp):
    s = milp.site
    fc = evening_forecasts()  # forecast: plugged in for the first 14 h
    plan = milp.make_step(state(s, soc_ev=30, ev_connected=False), fc)
    assert np.all(plan.ev_connected[:10] == 0.0)
    assert np.all(plan.p_ev_ch_kw == pytest.approx(0.0, abs=1e-7))


def test_planning_margin_tightens_the_band_the_ocp_sees(milp):
    from prosumer_daemon.optimization.inputs import planning_band

    s = milp.site
    tank = replace(s.dhw.band, plan_margin_k=4.0)
    times = [datetime(2021, 11, 15, 12, tzinfo=UTC), datetime(2021, 11, 21, 3, 30, tzinfo=UTC)]
    lo, hi = planning_band(tank, times, "Europe/Zurich")
    np.testing.assert_allclose(lo, [49.0, 59.5])  # 45+4; the 59–60 boost keeps 0.5 K of room
    np.testing.assert_allclose(hi, [60.0, 60.0])
    s2 = replace(s, dhw=replace(s.dhw, band=tank))
    plan = MpcController(s2).make_step(state(s2, t_dhw=52.0), forecasts(T0))
    assert np.all(plan.t_dhw_lo_c >= 49.0 - 1e-9)


def test_terminal_value_keeps_free_pv_surplus_stored(relaxed):
    """With a terminal value the plan stores PV surplus it cannot use inside the horizon
    (without one, storing and exporting are worth the same: nothing); the credit is in the
    exact objective."""
    s = relaxed.site
    t0 = datetime(2021, 11, 15, 6, 0, tzinfo=UTC)
    fc = forecasts(t0, ci=np.full(96, 100.0), ghi=600.0)  # ≈ 5 kW of PV all horizon
    st = state(s, soc_bat=40.0, t_dhw=50.0)
    credit = MpcController(replace(s, weights=replace(s.weights, terminal_share=0.5)),
                           mode="relaxed").make_step(st, fc)
    assert credit.soc_bat_pct[-1] > 99.0
    r = credit.report
    without_credit = (r.emissions_kg * 1000.0 + sum(r.penalties_g.values())
                      + r.ev_departure_penalty_g)
    # the credit by hand: 0.5 × 100 g/kWh × the change in stored electricity equivalent
    d, bat, ev = s.dhw, s.battery, s.ev
    stored = ((credit.soc_bat_pct[-1] - 40.0) * bat.capacity_kwh / 100 * bat.eta_ds
              + (credit.soc_ev_pct[-1] - credit.soc_ev_pct[0]) * ev.capacity_kwh / 100 * ev.eta_ds
              + (credit.t_dhw_c[-1] - 50.0) * 0.25 / d.b_k_per_kw / d.cop)
    assert stored > 5.0
    assert r.objective_exact_g == pytest.approx(without_credit - 0.5 * 100.0 * stored, abs=1.0)
    assert r.objective_exact_g == pytest.approx(r.objective_solver_g, rel=1e-3, abs=1.0)


def test_balanced_steps_go_to_the_inverters_self_consumption_mode(relaxed):
    """A first step the plan balances with the battery (no import) is handed to the inverter's
    own mode when the site has it; a step that imports, or a site without the mode, is not."""
    s = relaxed.site
    t0 = datetime(2021, 11, 15, 17, 0, tzinfo=UTC)
    high_now = forecasts(t0, ci=np.where(np.arange(96) < 8, 400.0, 100.0), ghi=0.0, p_fix=1.0)
    st = state(s, soc_bat=80.0, t_room=22.5, t_dhw=56.0)
    with_mode = replace(s, battery=replace(s.battery, self_consumption_mode=True))
    plan = MpcController(with_mode, mode="relaxed").make_step(st, high_now)
    assert plan.p_gtb_kw[0] <= 0.05 and plan.setpoints.p_bat_kw < -0.5
    assert plan.setpoints.battery_self_consumption
    assert not MpcController(s, mode="relaxed").make_step(st, high_now) \
        .setpoints.battery_self_consumption
    # PV surplus beyond what the battery takes: the plan exports, the step keeps its setpoint
    sunny = forecasts(t0, ci=np.full(96, 100.0), ghi=1500.0, p_fix=0.3)
    full_sun = MpcController(with_mode, mode="relaxed").make_step(state(s, soc_bat=30.0), sunny)
    assert full_sun.p_btg_kw[0] < -0.5 and full_sun.setpoints.p_bat_kw > 0.5
    assert not full_sun.setpoints.battery_self_consumption
    low_now = forecasts(t0, ci=np.where(np.arange(96) < 8, 20.0, 400.0), ghi=0.0, p_fix=1.0)
    charging = MpcController(with_mode, mode="relaxed").make_step(state(s, soc_bat=30.0), low_now)
    assert charging.p_gtb_kw[0] > 0.5 and not charging.setpoints.battery_self_consumption


def test_no_self_consumption_hand_over_while_a_dso_window_is_in_the_horizon(relaxed):
    """The mode would spend the battery the verified plan keeps for the window: with an
    accepted window later in the horizon the same balanced step keeps its setpoint."""
    from prosumer_daemon.optimization.mpc import TrackingWindow

    s = replace(relaxed.site, battery=replace(relaxed.site.battery, self_consumption_mode=True))
    t0 = datetime(2021, 11, 15, 17, 0, tzinfo=UTC)
    fc = forecasts(t0, ci=np.where(np.arange(96) < 8, 400.0, 100.0), ghi=0.0, p_fix=1.0)
    st = state(s, soc_bat=80.0, t_room=22.5, t_dhw=56.0)
    ctl = MpcController(s, mode="relaxed")
    assert ctl.make_step(st, fc).setpoints.battery_self_consumption
    ctl.set_windows([TrackingWindow(t0 + timedelta(hours=6), t0 + timedelta(hours=8), 2.0)])
    plan = ctl.make_step(st, fc)
    assert not plan.setpoints.battery_self_consumption
    assert plan.setpoints.p_flex_target_kw is None  # the window has not started


def test_rooms_are_planned_above_the_flex_comfort_margin_in_a_window(relaxed):
    """In a window and its rebound horizon the MPC plans the rooms ``comfort_margin_k`` above
    their band; the plan still reports (and the verification judges) the band itself."""
    from prosumer_daemon.optimization.mpc import TrackingWindow

    s = relaxed.site
    t0 = datetime(2021, 11, 15, 12, 0, tzinfo=UTC)
    fc = forecasts(t0, ci=np.full(96, 300.0), ghi=0.0)  # heating is dear: rooms sit at the band
    st = state(s, t_room=21.0)
    win = TrackingWindow(t0 + timedelta(hours=4), t0 + timedelta(hours=6), 6.0)
    by_margin = {}
    for m in (0.0, 0.5):
        ctl = MpcController(replace(s, flex=replace(s.flex, comfort_margin_k=m)), mode="relaxed")
        ctl.set_windows([win])
        by_margin[m] = ctl.make_step(st, fc)
    without, with_m = by_margin[0.0], by_margin[0.5]
    starts = np.array(with_m.starts_utc)
    inside = np.array([win.start_utc <= t < win.end_utc + timedelta(hours=3) for t in starts])
    room = s.room_names[0]
    lo = with_m.t_room_lo_c[room][1:]
    np.testing.assert_allclose(lo, without.t_room_lo_c[room][1:])  # the band reported is the band
    gap_without = (without.t_room_c[room][1:] - lo)[inside]
    gap_with = (with_m.t_room_c[room][1:] - lo)[inside]
    assert gap_without.min() < 0.1  # at the band without a margin (the test can fail)
    assert gap_with.min() > 0.5 - 0.05
    assert with_m.deficit_kh()[room] <= without.deficit_kh()[room] + 1e-6  # no cost vs the band


def test_window_steps_keep_the_soc_headroom_and_a_store_beyond_it_only_stays():
    """A held high power fills the stores: with ``flex.soc_headroom_pct`` the plan stops 3 %
    short of full on window steps (without it, it fills up); a battery that starts above the
    cap is not forced down, only kept from rising."""
    from prosumer_daemon.optimization.mpc import TrackingWindow
    from tests.support.plans import evening_forecasts

    fc = evening_forecasts()
    t0 = fc.t0_utc
    win = TrackingWindow(t0 + timedelta(hours=1), t0 + timedelta(hours=4), 9.0)
    base = site()
    soc_end = {}
    for h in (0.0, 3.0):
        s = replace(base, flex=replace(base.flex, soc_headroom_pct=h))
        ctl = MpcController(s)
        plan = ctl.verify(state(s, soc_bat=70.0, soc_ev=85.0, ev_connected=True), fc, win, 0.25)
        inside = [k + 1 for k, t in enumerate(plan.starts_utc) if win.start_utc <= t < win.end_utc]
        soc_end[h] = (plan.soc_bat_pct[inside].max(), plan.soc_ev_pct[inside].max())
    assert soc_end[0.0][0] > 99.0 or soc_end[0.0][1] > 99.0  # it does fill up without
    assert soc_end[3.0][0] <= 97.0 + 1e-6 and soc_end[3.0][1] <= 97.0 + 1e-6
    s = replace(base, flex=replace(base.flex, soc_headroom_pct=3.0))
    high = MpcController(s).verify(state(s, soc_bat=99.0, soc_ev=85.0, ev_connected=True), fc,
                                   replace(win, power_kw=3.0), 0.25)
    assert high.soc_bat_pct.max() <= 99.0 + 1e-6


def test_the_window_margin_survives_a_narrow_band_with_an_upper_back_off(relaxed):
    """A 1-K night band planned [lo + 0.2, hi − 0.5] has no 0.5 K planning width left; the
    window's comfort margin still raises the lower bound (up to 0.1 K below the planning upper
    bound), outside the window nothing moves."""
    from prosumer_daemon.optimization.inputs import prepare_inputs
    from prosumer_daemon.optimization.mpc import TrackingWindow, with_flex_margin

    s = relaxed.site
    night = BandSchedule(22.0, 23.0, plan_margin_k=0.2, plan_margin_hi_k=0.5)
    s = replace(s, rooms=tuple(replace(r, band=night) for r in s.rooms))
    t0 = datetime(2021, 11, 15, 20, 0, tzinfo=UTC)
    x = prepare_inputs(s, relaxed.grid, state(s), forecasts(t0))
    np.testing.assert_allclose(x.t_room_lo_c, 22.0)  # the back-offs collide: lo + 0 here
    np.testing.assert_allclose(x.t_room_hi_c, 22.5)
    win = TrackingWindow(t0 + timedelta(hours=2), t0 + timedelta(hours=3), 1.0)
    lo = with_flex_margin(s, relaxed.grid, x, [win]).t_room_lo_c
    times = np.array(relaxed.grid.boundaries(t0))
    inside = np.array([win.start_utc <= t <= win.end_utc + timedelta(hours=3) for t in times])
    np.testing.assert_allclose(lo[:, inside], 22.0 + 0.3)
    np.testing.assert_allclose(lo[:, ~inside], 22.0)
