"""Shared by the OCP, property and tracking tests: the energy-balance and limit checks of an MPC
plan, and an evening forecast with the EV plugged in overnight."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np

from tests.support.factories import forecasts

TOL = 1e-6


def evening_forecasts(**kw):
    t0 = datetime(2021, 11, 15, 17, 0, tzinfo=UTC)
    conn = np.r_[np.ones(56), np.zeros(40)]  # plugged in until 07:00 UTC next day
    tgt = np.full(97, np.nan)
    tgt[56] = 80.0
    draws = np.tile([0.0, 0.0, 15.0, 0.0], 24)
    return forecasts(t0, connected=conn, targets=tgt, draws=draws, **kw)


def check_balance_and_limits(plan, s):
    assets = (plan.p_sh_kw + plan.p_dhw_kw + plan.p_bat_ch_kw + plan.p_bat_ds_kw + plan.p_ev_ch_kw
              + plan.p_ev_ds_kw + plan.p_pv_kw + plan.p_fix_kw)
    np.testing.assert_allclose(plan.p_gtb_kw + plan.p_btg_kw, assets, atol=1e-5)
    assert np.all(plan.p_gtb_kw >= -TOL) and np.all(plan.p_btg_kw <= TOL)
    assert np.all(plan.p_pv_kw <= TOL) and np.all(plan.p_pv_kw >= plan.p_pv_forecast_kw - TOL)
    assert np.all(plan.p_bat_ch_kw >= -TOL) and np.all(plan.p_bat_ch_kw <= s.battery.p_ch_max_kw
                                                       + TOL)
    assert np.all(plan.p_bat_ds_kw <= TOL) and np.all(plan.p_bat_ds_kw >= -s.battery.p_ds_max_kw
                                                      - TOL)
    assert np.all(plan.p_ev_ch_kw <= s.ev.p_ch_max_kw * plan.ev_connected + TOL)
    assert np.all(plan.p_ev_ds_kw >= -s.ev.p_ds_max_kw * plan.ev_connected - TOL)
    assert np.all(plan.p_sh_kw >= -TOL) and np.all(plan.p_sh_kw <= s.space_heating.p_max_kw + TOL)
    for phi in plan.phi_sh_kw.values():
        assert np.all(phi >= -TOL)
    assert np.all(plan.soc_bat_pct[1:] <= 100 + 1e-5) and np.all(plan.soc_ev_pct[1:] <= 100 + 1e-5)
    assert np.all((plan.z_dhw >= -TOL) & (plan.z_dhw <= 1 + TOL))
