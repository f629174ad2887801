"""Asset models against hand calculations, and exact resampling."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prosumer_daemon.domain.params import BatteryParams, PvParams
from prosumer_daemon.domain.timegrid import TimeGrid
from prosumer_daemon.models.assets import (
    net_exchange_kw,
    pv_forecast_kw,
    resample,
    room_step,
    soc_step,
    split_exchange_kw,
    storage_coefficients,
    tank_step,
)
from tests.support.factories import site


def test_room_step_hand_numbers():
    r = site().rooms[0]  # UA 0.025 kW/K, C 2.5 kWh/K, 15 min
    assert r.a == pytest.approx(0.9975)
    assert r.b_k_per_kw == pytest.approx(0.1)
    # 22 °C, 1 kW thermal, 5 °C outside, no sun: 0.9975·22 + 0.1·1 + 0.0025·5
    assert room_step(r, 22.0, 1.0, 5.0, 0.0) == pytest.approx(21.945 + 0.1 + 0.0125)


def test_tank_step_hand_numbers():
    d = site().dhw
    c = 300 * 4.186 / 3600
    # heat pump on for 15 min: 1.2 kW el · COP 2.5 = 3 kW thermal → 0.75 kWh / C
    t = tank_step(d, 50.0, 1.0, 0.0)
    assert t == pytest.approx(d.a * 50.0 + 0.75 / c + d.c_k)
    # 20 L drawn with the pump off lowers the average by 2 K (e = −0.1 K/L)
    assert tank_step(d, 50.0, 0.0, 20.0) == pytest.approx(d.a * 50.0 - 2.0 + d.c_k)


def test_storage_hand_numbers():
    b = BatteryParams(20.0, 5.0, 5.0, 0.9, 0.8, 1.0, 10.0)
    c = storage_coefficients(b, 0.5)
    assert c.a == pytest.approx(1 - 0.01 * 0.5)
    # 4 kW for 0.5 h at η 0.9 into 20 kWh: +9 %
    assert c.b_ch_pct_per_kw * 4 == pytest.approx(9.0)
    # −4 kW for 0.5 h at η 0.8: −2 kWh/0.8 = −2.5 kWh = −12.5 %
    assert c.b_ds_pct_per_kw * -4 == pytest.approx(-12.5)
    assert soc_step(b, 0.5, 50.0, 0.0, 0.0, drive_kwh=2.0) == pytest.approx(50 * c.a - 10.0)


def test_pv_is_never_positive_and_zero_at_night():
    pv = PvParams(0.3, -0.0085, 0.01)
    p = pv_forecast_kw(pv, np.array([0.0, 100.0, 800.0]), np.array([5.0, 5.0, 5.0]))
    assert p[0] == 0.0 and np.all(p <= 0.0)
    assert p[2] == pytest.approx(0.3 - 6.8 + 0.05)


def test_balance_signs():
    net = net_exchange_kw(0.5, 1.2, 2.0, 0.0, 0.0, -3.0, -4.0, 0.4)
    imp, exp = split_exchange_kw(np.array([net, -net]))
    assert net == pytest.approx(-2.9)
    assert imp[0] == 0.0 and exp[0] == pytest.approx(-2.9)
    assert imp[1] == pytest.approx(2.9) and exp[1] == 0.0


@settings(max_examples=50, deadline=None)
@given(a=st.floats(0.5, 1.0), x0=st.floats(-20, 80), u=st.floats(0, 5),
       d=st.lists(st.floats(-2, 2), min_size=4, max_size=4))
def test_one_60min_step_equals_four_15min_steps(a, x0, u, d):
    """A_k = a^m, B_k = Σ a^i b, w = Σ a^(m-1-i) d_i reproduces four base steps exactly."""
    b = 0.3
    x = x0
    for di in d:
        x = a * x + b * u + di
    rs = resample(a, np.array(d), TimeGrid((60,)))
    assert rs.a[0] * x0 + rs.gain[0] * b * u + rs.w[0] == pytest.approx(x, abs=1e-9)


def test_grid_defaults():
    g = TimeGrid.inequidistant()
    assert g.n == 33 and g.horizon_h == 24.0 and g.n_base == 96
    assert TimeGrid.uniform().n == 96
    np.testing.assert_allclose(g.mean_over_steps(np.arange(96.0))[:5], [0, 1, 2, 3, 4.5])
