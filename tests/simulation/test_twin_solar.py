"""The twin's numpy PV chain against pvlib-python 0.16.1 (reference numbers computed once with
pvlib outside the project; pvlib is not a dependency) and physical plausibility."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest

from prosumer_daemon.simulation.reference_data import load_inputs
from prosumer_daemon.simulation.twin import solar
from prosumer_daemon.simulation.twin.params import PvTwinParams

LAT, LON = 50.775, 6.083  # DWD Aachen, where the reference irradiance was measured
PV = PvTwinParams(LAT, LON, tilt_deg=30.0, azimuth_deg=180.0, p_dc0_kw=10.0, p_ac0_kw=9.0,
                  system_loss_frac=0.10, wind_m_per_s=1.5)

# (UTC interval midpoint, GHI of its interval from inputs_15min.csv) → pvlib 0.16.1 values:
# zenith (SPA, geometric), azimuth, Erbs DNI, DHI, POA (30°, south, isotropic, albedo 0.2),
# vertical façade 225° POA, PVWatts AC [kW] (ASHRAE b0 0.05, Faiman wind 1.5, γ −0.0037,
# 10 % loss, inverter 9 kW AC, η_nom 0.96).
PVLIB = {
    "2021-11-08T11:22:30": (67.48463, 180.798985, 394.043495, 153.508427, 459.965865,
                            368.151094, 3.975687),
    "2021-11-09T08:37:30": (76.468117, 140.288598, 66.996145, 107.123812, 140.222851,
                            71.84568, 1.233437),
    "2021-11-15T13:07:30": (73.289611, 206.496897, 0.67349, 29.206349, 28.100133,
                            18.154878, 0.209825),
    "2021-11-21T10:07:30": (72.633826, 161.783917, 7.441423, 96.078904, 96.256477,
                            61.069903, 0.84257),
    "2021-11-27T14:52:30": (85.410877, 227.707685, 4.715202, 21.322738, 22.093204,
                            17.526207, 0.154087),
}
PVLIB_NOV_DAILY_KWH = 12.611430707285285  # mean daily AC energy, November 2021, same chain


@pytest.fixture(scope="module")
def nov():
    return load_inputs(datetime(2021, 11, 1, tzinfo=UTC), datetime(2021, 12, 1, tzinfo=UTC))


def _mid(df):
    return (df.index + (df.index[1] - df.index[0]) / 2).tz_convert(None).to_numpy()


def test_chain_matches_pvlib_at_sample_intervals(nov):
    mid = _mid(nov)
    comp = solar.irradiance_components(mid, nov["ghi_w_per_m2"].to_numpy(), LAT, LON)
    ac = solar.pv_ac_kw(PV, comp, nov["t_amb_c"].to_numpy())
    vert = solar.plane_irradiance_w_per_m2(comp, 90.0, 225.0, 0.2)
    poa = solar.plane_irradiance_w_per_m2(comp, 30.0, 180.0, 0.2)
    stamps = [str(t)[:19] for t in mid.astype("datetime64[s]")]
    for stamp, (zen, az, dni, dhi, poa_ref, vert_ref, ac_ref) in PVLIB.items():
        i = stamps.index(stamp)
        assert comp["zenith"][i] == pytest.approx(zen, abs=0.02)
        assert comp["azimuth"][i] == pytest.approx(az, abs=0.02)
        assert comp["dni"][i] == pytest.approx(dni, rel=0.01, abs=1.0)
        assert comp["dhi"][i] == pytest.approx(dhi, rel=0.005, abs=0.3)
        assert poa[i] == pytest.approx(poa_ref, rel=0.005, abs=0.5)
        assert vert[i] == pytest.approx(vert_ref, rel=0.005, abs=0.5)
        assert ac[i] == pytest.approx(ac_ref, rel=0.005, abs=0.005)


def test_monthly_energy_matches_pvlib_and_is_plausible(nov):
    comp = solar.irradiance_components(_mid(nov), nov["ghi_w_per_m2"].to_numpy(), LAT, LON)
    ac = solar.pv_ac_kw(PV, comp, nov["t_amb_c"].to_numpy())
    daily_kwh = ac.sum() * 0.25 / 30
    assert daily_kwh == pytest.approx(PVLIB_NOV_DAILY_KWH, rel=0.002)
    # November at 51° N: ≈ 0.3–2 kWh per kWp and day (PVGIS-type yields ≈ 1 kWh/kWp/day)
    assert 3.0 < daily_kwh < 20.0
    night = comp["zenith"] > 90
    assert np.all(ac[night] == 0.0)
    assert ac.max() <= PV.p_ac0_kw


def test_erbs_and_extraterrestrial_against_pvlib():
    ghi = np.array([20.0, 150.0, 400.0, 700.0])
    zen = np.array([85.0, 70.0, 55.0, 35.0])
    days = np.array(["2021-02-01", "2021-04-30", "2021-07-19", "2021-10-27"],
                    dtype="datetime64[ns]")  # days of the year 32, 120, 200, 300
    ext = solar.extra_radiation_w_per_m2(days)
    np.testing.assert_allclose(ext, [1407.955135, 1345.658025, 1321.76862, 1383.636203],
                               rtol=1e-8)
    dni, dhi = solar.erbs(ghi, zen, ext)
    np.testing.assert_allclose(dni, [3.366059, 31.526812, 278.782303, 511.823765], rtol=1e-6)
    np.testing.assert_allclose(dhi, [19.706629, 139.217195, 240.09704, 280.738517], rtol=1e-6)


def test_pvwatts_inverter_against_pvlib():
    ac = solar.pvwatts_inverter_kw(np.array([0.0, 0.5, 3.0, 8.0, 11.0]), 9.0, 0.96)
    np.testing.assert_allclose(ac, [0.0, 0.435477099, 2.875453025, 7.690853668, 9.0], rtol=1e-8)


def test_solar_noon_and_equinox_geometry():
    # at the March equinox the sun culminates near zenith = latitude, due south
    t = np.arange("2021-03-20T10:00", "2021-03-20T14:00", np.timedelta64(1, "m"),
                  dtype="datetime64[m]").astype("datetime64[ns]")
    zen, az = solar.solar_position(t, LAT, LON)
    i = int(np.argmin(zen))
    assert zen[i] == pytest.approx(LAT, abs=0.5)
    assert az[i] == pytest.approx(180.0, abs=1.0)
    # solar noon at 6.083 E ≈ 12:00 − 24 min − equation of time (≈ +7.5 min) ≈ 11:43 UTC
    assert abs((t[i] - np.datetime64("2021-03-20T11:43", "ns")) / np.timedelta64(1, "m")) < 3
