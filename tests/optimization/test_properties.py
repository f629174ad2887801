"""Hypothesis properties of MPC plans, PWL penalties, and the MILP–relaxation objective gap."""

from datetime import datetime, timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prosumer_daemon.domain.signals import PlantState
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.optimization.penalties import PwlSpec, huber_np
from tests.support.factories import UTC, forecasts, site
from tests.support.plans import check_balance_and_limits

CTL = {}


def controller(mode):
    if mode not in CTL:
        CTL[mode] = MpcController(site(), mode=mode)
    return CTL[mode]


@st.composite
def cases(draw):
    s = site()
    rooms = {r.name: draw(st.floats(10.0, 30.0)) for r in s.rooms}
    plugged = draw(st.booleans())
    stt = PlantState(t_room_c=rooms, t_dhw_c=draw(st.floats(30.0, 70.0)),
                     soc_bat_pct=draw(st.floats(0.0, 100.0)),
                     soc_ev_pct=draw(st.floats(0.0, 100.0)), ev_connected=plugged)
    hour = draw(st.integers(0, 23))
    t0 = datetime(2021, 11, 15, tzinfo=UTC) + timedelta(hours=hour, minutes=15 * draw(
        st.integers(0, 3)))
    leave = draw(st.integers(1, 96)) if plugged else 0
    conn = np.r_[np.ones(leave), np.zeros(96 - leave)]
    tgt = np.full(97, np.nan)
    if plugged and leave < 96:
        tgt[leave] = draw(st.floats(20.0, 100.0))
    ci = np.array(draw(st.lists(st.floats(5.0, 400.0), min_size=24, max_size=24))).repeat(4)
    fc = forecasts(t0, ci=ci, t_amb=draw(st.floats(-15.0, 20.0)),
                   ghi=draw(st.floats(0.0, 800.0)), p_fix=draw(st.floats(0.0, 8.0)),
                   draws=np.array(draw(st.lists(st.floats(0.0, 60.0), min_size=96,
                                                max_size=96))),
                   connected=conn, targets=tgt)
    return stt, fc


@pytest.mark.parametrize("mode", ["milp", "relaxed"])
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=cases())
def test_random_physical_states_give_plans_within_limits(mode, case):
    stt, fc = case
    ctl = controller(mode)
    plan = ctl.make_step(stt, fc)
    check_balance_and_limits(plan, ctl.site)
    assert plan.report.status in ("optimal", "optimal_inaccurate", "time_limit")
    assert np.all(np.isfinite(plan.report.emissions_kg))
    # the first step's setpoints are what the plan says
    sp = plan.setpoints
    assert sp.p_bat_kw == pytest.approx(plan.p_bat_ch_kw[0] + plan.p_bat_ds_kw[0], abs=1e-9)
    if not stt.ev_connected:
        assert sp.p_ev_kw == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=100, deadline=None)
@given(x=st.floats(0.0, 20.0), delta=st.floats(0.05, 2.0), n=st.integers(1, 8))
def test_pwl_huber_interpolates_and_bounds(x, delta, n):
    spec = PwlSpec.huber(delta, n)
    pwl, exact = float(spec.value(np.array([x]))[0]), float(huber_np(np.array([x]), delta)[0])
    assert pwl >= exact - 1e-9
    assert pwl - exact <= (delta / n) ** 2 / 4 + 1e-9  # chord error of x² on a width-δ/n piece
    bp = np.linspace(0, delta, n + 1)
    np.testing.assert_allclose(spec.value(bp), huber_np(bp, delta), atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(x=st.floats(0.0, 30.0), n=st.integers(1, 8))
def test_pwl_square_above_within_span_tangent_beyond(x, n):
    span = 20.0
    v = float(PwlSpec.square(span, n).value(np.array([x]))[0])
    if x <= span:
        assert x**2 - 1e-9 <= v <= x**2 + (span / n) ** 2 / 4 + 1e-9
    else:  # continues with the tangent slope 2·span: below x², never below the tangent
        assert span**2 + 2 * span * (x - span) - 1e-9 <= v <= x**2 + 1e-9


GAP_BOUND = 0.03  # 1 % MIP gap + PWL chord error + DHW/battery/EV/grid integrality on 4 steps


@pytest.mark.parametrize("hour", [0, 9, 18])
def test_milp_vs_relaxation_objective_gap(hour):
    """The default MILP scored with the exact penalties stays within 3 % of the exact continuous
    relaxation, which bounds the true MIQP optimum from below (measured 0.6–1.1 %)."""
    from prosumer_daemon.config import load_site_config
    from prosumer_daemon.simulation.scenario import default_state, reference_forecasts

    s = load_site_config("config/site.example.yaml")
    t0 = datetime(2021, 11, 16, hour, tzinfo=UTC)
    fc = reference_forecasts(s, t0)
    stt = default_state(s, fc)
    milp = MpcController(s, mode="milp").make_step(stt, fc).report
    rel = MpcController(s, mode="relaxed").make_step(stt, fc).report
    # relative to the emissions: the terminal credit can take the objective below zero
    scale = max(abs(rel.objective_exact_g), rel.emissions_kg * 1000.0)
    assert rel.objective_exact_g <= milp.objective_exact_g + 1e-4 * scale
    assert milp.objective_exact_g <= rel.objective_exact_g + GAP_BOUND * scale
