"""Tracking of accepted DSO windows in the MPC, and the energy bounds E↑/E↓."""

from datetime import datetime, timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prosumer_daemon.domain.timegrid import TimeGrid
from prosumer_daemon.errors import SolveError
from prosumer_daemon.optimization.envelope import EnvelopeProblems
from prosumer_daemon.optimization.inputs import prepare_inputs
from prosumer_daemon.optimization.mpc import (
    MpcController,
    TrackingWindow,
    refine_grid,
    tracking_steps,
)
from tests.support.factories import UTC, forecasts, site, state
from tests.support.plans import check_balance_and_limits, evening_forecasts

T0 = datetime(2021, 11, 15, 17, 0, tzinfo=UTC)


def test_refine_grid_puts_boundaries_at_window_edges():
    g = TimeGrid.inequidistant()
    w = TrackingWindow(T0 + timedelta(hours=4, minutes=15), T0 + timedelta(hours=13, minutes=30),
                       0.0)
    r = refine_grid(g, T0, [w])
    assert r.horizon_h == 24.0 and all(m % 15 == 0 for m in r.step_minutes)
    edges = set(np.round(r.boundary_h, 6))
    assert 4.25 in edges and 13.5 in edges
    steps, power = tracking_steps(r, T0, [w])
    covered = sum(r.dt_h[k] for k in steps)
    assert covered == pytest.approx(9.25) and np.all(power == 0.0)
    with pytest.raises(ValueError, match="15-min"):
        refine_grid(g, T0, [TrackingWindow(T0 + timedelta(minutes=7), T0 + timedelta(hours=1),
                                           0.0)])


def test_mpc_tracks_a_zero_kw_window():
    s = site()
    ctl = MpcController(s)
    fc = evening_forecasts()
    start, end = T0 + timedelta(hours=4), T0 + timedelta(hours=10)
    free = ctl.make_step(state(s, soc_ev=30, ev_connected=True), fc)
    ctl.set_windows([TrackingWindow(start, end, 0.0, "r1")])
    plan = ctl.make_step(state(s, soc_ev=30, ev_connected=True), fc)
    check_balance_and_limits(plan, s)
    inside = [k for k, t in enumerate(plan.starts_utc) if start <= t < end]
    assert inside
    assert np.max(np.abs(plan.p_flex_kw[inside])) < 0.3
    # without the request the building would not sit at 0 kW then
    free_inside = [k for k, t in enumerate(free.starts_utc) if start <= t < end]
    assert np.max(np.abs(free.p_flex_kw[free_inside])) > 0.5
    # the same structure on the next call: no rebuild
    builds = ctl.builds
    ctl.make_step(state(s, soc_ev=30, ev_connected=True), fc)
    assert ctl.builds == builds


def test_verify_rejects_what_the_building_cannot_hold():
    s = site()
    ctl = MpcController(s)
    fc = evening_forecasts()
    st = state(s, soc_ev=30, ev_connected=True)
    w = TrackingWindow(T0 + timedelta(hours=2), T0 + timedelta(hours=4), 40.0)  # > every limit
    with pytest.raises(SolveError):
        ctl.verify(st, fc, w, 0.5)
    ok = ctl.verify(st, fc, TrackingWindow(T0 + timedelta(hours=2), T0 + timedelta(hours=4),
                                           2.0), 0.5)
    inside = [k for k, t in enumerate(ok.starts_utc)
              if T0 + timedelta(hours=2) <= t < T0 + timedelta(hours=4)]
    assert np.all(np.abs(ok.p_flex_kw[inside] - 2.0) <= 0.5 + 1e-6)


_S = site()
_CTL = MpcController(_S)
_ENV = EnvelopeProblems(_S, _CTL.grid)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hour=st.integers(0, 23), t_room=st.floats(19.0, 25.0), t_dhw=st.floats(40.0, 62.0),
       soc_bat=st.floats(0.0, 100.0), soc_ev=st.floats(0.0, 100.0), plugged=st.integers(0, 96),
       ghi=st.floats(0.0, 500.0))
def test_energy_bounds_contain_the_mpc_trajectory(hour, t_room, t_dhw, soc_bat, soc_ev, plugged,
                                                   ghi):
    """Property on the solved (unclamped) bounds: E↓ ≤ E↑ at every boundary; where a bound
    crosses the baseline (the relaxation with the bound objectives may: seen up to 0.6 kWh) the
    crossing is reported in ``clamped_*`` and only there is the published bound the baseline
    (the baseline itself is a feasible trajectory, so the clamp never promises more)."""
    s, ctl, env = _S, _CTL, _ENV
    t0 = datetime(2021, 11, 15, hour, tzinfo=UTC)
    conn = np.r_[np.ones(plugged), np.zeros(96 - plugged)]
    fc = forecasts(t0, connected=conn, ghi=ghi, draws=np.tile([0.0, 10.0, 0.0, 0.0], 24))
    st_ = state(s, t_room=t_room, t_dhw=t_dhw, soc_bat=soc_bat, soc_ev=soc_ev,
                ev_connected=plugged > 0)
    plan = ctl.make_step(st_, fc)
    assert env.is_dpp()
    b = env.bounds(prepare_inputs(s, ctl.grid, st_, fc), plan)
    raw_up, raw_lo, base = b.raw_upper_kwh, b.raw_lower_kwh, b.committed_cum_kwh
    assert np.all(raw_lo <= raw_up + 1e-6)
    crossed_up = set(np.flatnonzero(raw_up < base - 1e-6).tolist())
    crossed_lo = set(np.flatnonzero(raw_lo > base + 1e-6).tolist())
    assert crossed_up <= set(b.clamped_upper) and crossed_lo <= set(b.clamped_lower)
    keep_up = np.setdiff1d(np.arange(len(base)), list(b.clamped_upper))
    np.testing.assert_allclose(b.upper_kwh[keep_up], raw_up[keep_up], atol=1e-5)
    assert np.all(b.lower_kwh <= b.upper_kwh + 1e-9)
    assert b.upper_kwh[0] == b.lower_kwh[0] == 0.0
    assert np.all(b.p_min_kw <= b.p_down_kw + 1e-5) and np.all(b.p_up_kw <= b.p_max_kw + 1e-5)
    # the bounds are really apart: the battery alone gives kWh of room within the first hour
    assert b.upper_kwh[4] - b.lower_kwh[4] > 1.0


def test_bounds_that_cannot_contain_a_baseline_say_so():
    """A 'plan' consuming 20 kW more than the building can: the solved E↑ lies below it by
    construction, the crossing is reported at every boundary after the first, not hidden."""
    from dataclasses import replace as dreplace

    s, ctl, env = _S, _CTL, _ENV
    fc = forecasts(T0)
    st_ = state(s)
    plan = ctl.make_step(st_, fc)
    fake = dreplace(plan, p_gtb_kw=plan.p_gtb_kw + 20.0)  # P = import + export − fixed load
    b = env.bounds(prepare_inputs(s, ctl.grid, st_, fc), fake)
    assert np.all(b.raw_upper_kwh[1:] < b.committed_cum_kwh[1:])
    assert b.clamped and list(b.clamped_upper) == list(range(1, len(b.committed_cum_kwh)))


def test_setpoints_carry_the_target_inside_a_window():
    s = site()
    ctl = MpcController(s)
    fc = evening_forecasts()
    ctl.set_windows([TrackingWindow(T0, T0 + timedelta(hours=2), 1.0, "r")])
    plan = ctl.make_step(state(s, soc_ev=30, ev_connected=True), fc)
    assert plan.setpoints.p_flex_target_kw == pytest.approx(1.0)
    ctl.set_windows([TrackingWindow(T0 + timedelta(hours=1), T0 + timedelta(hours=2), 1.0)])
    assert ctl.make_step(state(s, soc_ev=30, ev_connected=True), fc).setpoints \
        .p_flex_target_kw is None
