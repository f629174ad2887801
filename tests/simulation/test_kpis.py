"""KPI arithmetic on a hand-made series."""

import pandas as pd
import pytest

from prosumer_daemon.simulation.kpis import EvDeparture, kpis, reduction_pct


def test_kpis_on_a_hand_made_series():
    df = pd.DataFrame({
        "ci_g_per_kwh": [100.0, 200.0, 50.0, 0.0],
        "p_gtb_kw": [2.0, 1.0, 0.0, 4.0],
        "p_btg_kw": [0.0, 0.0, -1.0, 0.0],
        "p_pv_kw": [0.0, -1.0, -3.0, 0.0],
        "t_room_c.a": [21.0, 22.5, 25.5, 22.0],
        "t_room_lo_c.a": [22.0, 22.0, 21.0, 22.0],
        "t_room_hi_c.a": [23.0, 23.0, 25.0, 23.0],
        "t_dhw_c": [44.0, 50.0, 61.0, 58.0],
        "t_dhw_lo_c": [45.0, 45.0, 45.0, 59.0],
        "t_dhw_hi_c": [60.0, 60.0, 60.0, 60.0],
        "solve_s": [0.1, 0.3, float("nan"), 0.2],
        "fallback": ["mpc", "mpc", "baseline", "mpc"],
    })
    deps = [EvDeparture("2021-11-16T06:00:00Z", 70.0, 80.0, True, 5.0),
            EvDeparture("2021-11-17T06:00:00Z", 30.0, 80.0, False, 25.0)]
    k = kpis(df, ["a"], 0.5, deps)
    # emission: 0.5 h · (100·2 + 200·1 + 0 + 0·4) g = 200 g
    assert k["emission_kg"] == pytest.approx(0.2)
    assert k["import_kwh"] == pytest.approx(3.5)
    assert k["export_kwh"] == pytest.approx(0.5)
    assert k["pv_kwh"] == pytest.approx(2.0)
    # consumed = 3.5 + 2.0 − 0.5 = 5 kWh → 40 g/kWh
    assert k["avg_footprint_g_per_kwh"] == pytest.approx(40.0)
    assert k["comfort_kh"] == {"a": pytest.approx(0.5)}  # 1 K for 0.5 h
    assert k["overheat_kh"] == {"a": pytest.approx(0.25)}  # 0.5 K for 0.5 h
    assert k["dhw_below_kh"] == pytest.approx(0.5 * (1 + 1))
    assert k["dhw_above_kh"] == pytest.approx(0.5)
    assert k["dhw_violation_kh"] == pytest.approx(1.5)
    assert k["ev_departure_shortfall_kwh"] == pytest.approx(30.0)
    assert k["ev_departure_shortfall_reachable_kwh"] == pytest.approx(5.0)
    assert k["cycles"] == 4
    assert k["solve_s_median"] == pytest.approx(0.2) and k["solve_s_max"] == pytest.approx(0.3)
    assert k["fallbacks"] == {"mpc": 3, "baseline": 1}


def test_reduction():
    assert reduction_pct(87.5, 100.0) == pytest.approx(12.5)
