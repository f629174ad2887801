"""The storage-corrected emission: the change in stored energy, as electricity, at the period's
mean import carbon intensity (hand-computed cases)."""

from __future__ import annotations

from types import SimpleNamespace as NS

import pandas as pd
import pytest

from prosumer_daemon.simulation.kpis import storage_corrected, stored_change_kwh

PARAMS = NS(rooms=(NS(name="a", c_air_kwh_per_k=0.5, c_slab_kwh_per_k=2.0),),
            dhw=NS(volume_l=200.0, rho_cp_kj_per_l_k=4.14),
            battery=NS(eta_ds=0.9), ev=NS(eta_ds=0.8))


def _state(t_air, t_slab, t_dhw, e_bat, e_ev):
    return NS(t_air_c={"a": t_air}, t_slab_c={"a": t_slab}, t_dhw_avg_c=t_dhw, e_bat_kwh=e_bat,
              e_ev_kwh=e_ev)


DF = pd.DataFrame({  # two quarter hours: SH COP 4, DHW COP 2.5; imports at 100 and 300 g/kWh
    "phi_sh_kw.a": [4.0, 0.0], "p_sh_kw": [1.0, 0.0], "phi_dhw_kw": [0.0, 5.0],
    "p_dhw_kw": [0.0, 2.0], "p_gtb_kw": [1.0, 3.0], "ci_g_per_kwh": [100.0, 300.0]})


def test_each_store_counts_as_the_electricity_it_takes_or_gives_back():
    got = stored_change_kwh(PARAMS, _state(21, 23, 50, 5, 20), _state(22, 24, 55, 7, 10), DF)
    c_tank = 200.0 * 4.14 / 3600.0
    assert got["rooms"] == pytest.approx((0.5 + 2.0) / 4.0)
    assert got["tank"] == pytest.approx(5 * c_tank / 2.5)
    assert got["battery"] == pytest.approx(2 * 0.9)
    assert got["ev"] == pytest.approx(-10 * 0.8)
    assert got["total"] == pytest.approx(got["rooms"] + got["tank"] + got["battery"] + got["ev"])


def test_more_stored_at_the_end_is_credited_at_the_mean_import_intensity():
    stored = {"total": 2.0}
    out = storage_corrected({"emission_kg": 10.0}, DF, stored)
    mean_ci = (1 * 100 + 3 * 300) / 4
    assert out["mean_import_ci_g_per_kwh"] == pytest.approx(mean_ci)
    assert out["emission_kg_corrected"] == pytest.approx(10.0 - 2.0 * mean_ci / 1000)
    less = storage_corrected({"emission_kg": 10.0}, DF, {"total": -2.0})
    assert less["emission_kg_corrected"] > 10.0
