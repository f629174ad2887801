"""Grid-limit windows (FlexRequest kind IMPORT_LIMIT / EXPORT_LIMIT, OpenADR 3's capacity
limits): the MPC keeps the grid import / export under the cap, the verification refuses a cap
the building cannot keep, the first step carries the cap to the inverter's grid-limit mode."""

from __future__ import annotations

from dataclasses import replace
from datetime import timedelta

import numpy as np
import pytest

from prosumer_daemon.errors import SolveError
from prosumer_daemon.optimization.mpc import MpcController, TrackingWindow
from tests.support.factories import site, state
from tests.support.plans import check_balance_and_limits, evening_forecasts

T0 = evening_forecasts().t0_utc


def _inside(plan, start, end):
    return [k for k, t in enumerate(plan.starts_utc) if start <= t < end]


def test_an_import_cap_is_kept_where_the_free_plan_imports_more():
    s = site()
    fc = evening_forecasts(ci=np.r_[np.full(8, 60.0), np.full(88, 300.0)])  # cheap first 2 h
    st = state(s, soc_ev=30, ev_connected=True, soc_bat=20.0, t_room=21.0)
    start, end = T0, T0 + timedelta(hours=2)
    free = MpcController(s).make_step(st, fc)
    assert free.p_gtb_kw[_inside(free, start, end)].max() > 4.0  # it charges while it is clean
    ctl = MpcController(s)
    ctl.set_windows([TrackingWindow(start, end, 2.0, "cap", kind="IMPORT_LIMIT")])
    plan = ctl.make_step(st, fc)
    check_balance_and_limits(plan, s)
    assert plan.p_gtb_kw[_inside(plan, start, end)].max() <= 2.0 + 1e-6
    assert plan.setpoints.p_import_cap_kw == pytest.approx(2.0)  # the inverter's mode gets it
    assert plan.setpoints.p_export_cap_kw is None and plan.setpoints.p_flex_target_kw is None
    assert not plan.setpoints.battery_self_consumption
    # a site without the inverter helper follows its 15-min setpoints: no cap is written
    open_loop = replace(s, flex=replace(s.flex, grid_target_mode=False))
    ctl2 = MpcController(open_loop)
    ctl2.set_windows(ctl.windows)
    plan2 = ctl2.make_step(st, fc)
    assert plan2.setpoints.p_import_cap_kw is None
    assert plan2.p_gtb_kw[_inside(plan2, start, end)].max() <= 2.0 + 1e-6


def test_an_export_cap_curbs_the_export_of_a_sunny_noon():
    s = site()
    from tests.support.factories import forecasts
    t0 = T0.replace(hour=10)
    fc = forecasts(t0, ci=np.full(96, 100.0), ghi=500.0, p_fix=0.2)  # ≈ 7 kW of PV
    st = state(s, soc_bat=50.0, t_dhw=59.0, t_room=23.5)
    start, end = t0 + timedelta(hours=1), t0 + timedelta(hours=3)
    free = MpcController(s).make_step(st, fc)
    assert (-free.p_btg_kw[_inside(free, start, end)]).max() > 1.5
    ctl = MpcController(s)
    ctl.set_windows([TrackingWindow(start, end, 0.5, "cap", kind="EXPORT_LIMIT")])
    plan = ctl.make_step(st, fc)
    assert (-plan.p_btg_kw[_inside(plan, start, end)]).max() <= 0.5 + 1e-6
    assert "export_cap_over" not in plan.report.penalties_g  # held hard, not by the penalty
    assert plan.setpoints.p_export_cap_kw is None  # the window has not started


def test_verification_refuses_a_cap_the_building_cannot_keep():
    from tests.support.factories import forecasts
    s = site()
    fc = forecasts(T0, p_fix=1.5, ghi=0.0)  # no EV at home, no sun
    st = state(s, soc_bat=0.0)
    ctl = MpcController(s)
    # uncontrolled load 1.5 kW and an empty battery: an import cap of 0.5 kW cannot hold
    w = TrackingWindow(T0, T0 + timedelta(hours=3), 0.5, kind="IMPORT_LIMIT")
    with pytest.raises(SolveError):
        ctl.verify(st, fc, w, 0.25)
    ok = ctl.verify(st, fc, replace(w, power_kw=3.0), 0.25)
    assert ok.p_gtb_kw[_inside(ok, w.start_utc, w.end_utc)].max() <= 3.0 + 1e-6
