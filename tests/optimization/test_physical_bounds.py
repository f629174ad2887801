"""Physical limits are hard in every solve: 0 ≤ SOC ≤ 100 % for battery and EV in the MPC plan,
both energy-bound solves and the verification of DSO requests; only SOC_min and the departure
target are soft, and a trip longer than the EV's energy is an unserved-trip slack."""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prosumer_daemon.app import load_site
from prosumer_daemon.errors import SolveError
from prosumer_daemon.optimization.envelope import EnvelopeProblems
from prosumer_daemon.optimization.mpc import MpcController, TrackingWindow
from prosumer_daemon.simulation.scenario import default_state, reference_forecasts

ROOT = Path(__file__).resolve().parents[2]
EPS = 1e-5
T0 = datetime(2021, 11, 20, 14, 30, tzinfo=UTC)


@pytest.fixture(scope="module")
def site():
    return load_site(ROOT / "config/site.example.yaml")


def _inside(soc) -> bool:
    a = np.asarray(soc, float)
    return bool(np.all(a >= -EPS) and np.all(a <= 100.0 + EPS))


def test_long_discharge_request_never_plans_a_negative_soc(site):
    """−11.5 kW for 4 h from a low start: the old soft lower bound took the battery to −5.3 %."""
    fc = reference_forecasts(site, T0)
    state = default_state(site, fc, soc_bat_pct=15.0, soc_ev_pct=25.0)
    mpc = MpcController(site)
    mpc.make_step(state, fc)
    start = T0 + timedelta(hours=3)
    for hours in (4, 6):
        try:
            plan = mpc.verify(state, fc, TrackingWindow(start, start + timedelta(hours=hours),
                                                        -11.5), 0.5)
        except SolveError:
            continue  # refused: the building cannot hold it
        assert plan.soc_bat_pct.min() >= -EPS and plan.soc_ev_pct.min() >= -EPS


def test_trip_longer_than_the_battery_is_unserved_energy_not_negative_soc(site):
    fc = reference_forecasts(site, T0)
    # a trip that needs 150 % of the EV's capacity during a step it is away
    away = np.flatnonzero(fc.ev_connected < 0.5)
    assert away.size, "the reference week has the EV away at some point"
    k = int(away[0])
    drive = np.zeros_like(fc.ev_drive_kwh)
    drive[k] = 1.5 * site.ev.capacity_kwh
    fc = replace(fc, ev_drive_kwh=drive)
    plan = MpcController(site).make_step(default_state(site, fc, soc_ev_pct=30.0), fc)
    assert _inside(plan.soc_ev_pct)
    assert plan.report.penalties_g["ev_unserved_trip"] > 0


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(soc_bat=st.floats(0.0, 100.0), soc_ev=st.floats(0.0, 100.0),
       t_room=st.floats(17.0, 27.0), t_dhw=st.floats(40.0, 62.0),
       hours_ahead=st.integers(0, 96), start_h=st.integers(1, 16), dur_q=st.integers(1, 24),
       power=st.floats(-16.0, 16.0))
def test_no_plan_or_bound_ever_leaves_a_physical_limit(site, soc_bat, soc_ev, t_room, t_dhw,
                                                       hours_ahead, start_h, dur_q, power):
    t0 = T0 + timedelta(hours=hours_ahead)
    fc = reference_forecasts(site, t0)
    state = default_state(site, fc, t_room_c=t_room, t_dhw_c=t_dhw, soc_bat_pct=soc_bat,
                          soc_ev_pct=soc_ev)
    mpc = MpcController(site)
    plan = mpc.make_step(state, fc)
    assert _inside(plan.soc_bat_pct) and _inside(plan.soc_ev_pct)
    bounds = EnvelopeProblems(site, mpc.grid)
    bounds.bounds(mpc.last_inputs, plan)
    for name, soc in bounds.soc_pct.items():
        assert _inside(soc), name
    start = t0 + timedelta(hours=start_h)
    window = TrackingWindow(start, start + dur_q * timedelta(minutes=15), power)
    try:
        verified = mpc.verify(state, fc, window, 0.5)
    except SolveError:
        return  # the building cannot hold it: refused, which is allowed
    assert _inside(verified.soc_bat_pct) and _inside(verified.soc_ev_pct)
