"""Solar geometry, irradiance on tilted planes and PV output, in numpy (no pvlib dependency).

The chain follows pvlib-python's standard functions (same formulas and defaults, checked against
pvlib 0.16.1 in ``tests/simulation/test_twin_solar.py``):

* :func:`solar_position` — the NOAA solar calculator (Meeus' low-precision solar coordinates;
  geometric zenith, no refraction), ≈ 0.01° against NREL SPA;
* :func:`extra_radiation_w_per_m2` — Spencer (1971), as ``pvlib.irradiance.get_extra_radiation``;
* :func:`erbs` — Erbs, Klein & Duffie (1982) diffuse fraction from the clearness index, as
  ``pvlib.irradiance.erbs`` (min cos zenith 0.065, max zenith 87°, kt ≤ 1);
* :func:`poa_isotropic` — Liu & Jordan (1963) isotropic sky + ground reflection, as
  ``pvlib.irradiance.get_total_irradiance(model="isotropic")``;
* :func:`pv_ac_kw` — ASHRAE beam incidence modifier (``pvlib.iam.ashrae``), Faiman (2008) cell
  temperature (``pvlib.temperature.faiman``), PVWatts DC (``pvlib.pvsystem.pvwatts_dc``) with a
  lumped system loss, PVWatts inverter (Dobos 2014, ``pvlib.inverter.pvwatts``).

Inputs are interval means of GHI (W/m²) and air temperature (°C); the geometry is evaluated at
the interval midpoints given by the caller. Angles in degrees, azimuth clockwise from north.
PV output is returned as a positive available AC power [kW]; the twin applies the sign.
"""

from __future__ import annotations

import numpy as np

from prosumer_daemon.simulation.twin.params import PvTwinParams

_NS_PER_DAY = 86_400e9


def _day_of_year(times_utc: np.ndarray) -> np.ndarray:
    """Day of the year (1 = 1 January) of datetime64 instants."""
    t = np.asarray(times_utc, dtype="datetime64[ns]")
    return ((t.astype("datetime64[D]") - t.astype("datetime64[Y]")).astype(np.int64) + 1).astype(
        float)


def solar_position(times_utc: np.ndarray, latitude_deg: float, longitude_deg: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(zenith, azimuth) in degrees of the sun at UTC instants.

    NOAA solar calculator (Meeus, "Astronomical Algorithms", low-precision solar coordinates);
    geometric zenith without refraction; ≈ 0.01° against NREL SPA for 1901–2099.
    """
    t = np.asarray(times_utc, dtype="datetime64[ns]")
    jd = (t - np.datetime64("2000-01-01T12:00", "ns")).astype(np.int64) / _NS_PER_DAY + 2451545.0
    jc = (jd - 2451545.0) / 36525.0
    l0 = np.mod(280.46646 + jc * (36000.76983 + jc * 0.0003032), 360)  # mean longitude
    m = np.radians(357.52911 + jc * (35999.05029 - 0.0001537 * jc))  # mean anomaly
    ecc = 0.016708634 - jc * (0.000042037 + 0.0000001267 * jc)
    center = (np.sin(m) * (1.914602 - jc * (0.004817 + 0.000014 * jc))
              + np.sin(2 * m) * (0.019993 - 0.000101 * jc) + np.sin(3 * m) * 0.000289)
    omega = np.radians(125.04 - 1934.136 * jc)
    app_long = np.radians(l0 + center - 0.00569 - 0.00478 * np.sin(omega))
    obliq0 = 23 + (26 + (21.448 - jc * (46.815 + jc * (0.00059 - jc * 0.001813))) / 60) / 60
    obliq = np.radians(obliq0 + 0.00256 * np.cos(omega))
    decl = np.arcsin(np.sin(obliq) * np.sin(app_long))
    y = np.tan(obliq / 2) ** 2
    l0r = np.radians(l0)
    eqtime_min = 4 * np.degrees(y * np.sin(2 * l0r) - 2 * ecc * np.sin(m)
                                + 4 * ecc * y * np.sin(m) * np.cos(2 * l0r)
                                - 0.5 * y * y * np.sin(4 * l0r) - 1.25 * ecc * ecc * np.sin(2 * m))
    minutes_utc = (t - t.astype("datetime64[D]")).astype(np.int64) / 6e10
    true_solar_min = minutes_utc + eqtime_min + 4 * longitude_deg
    ha = np.radians(true_solar_min / 4 - 180)
    lat = np.radians(latitude_deg)
    cos_z = np.sin(lat) * np.sin(decl) + np.cos(lat) * np.cos(decl) * np.cos(ha)
    zenith = np.degrees(np.arccos(np.clip(cos_z, -1, 1)))
    azimuth = np.degrees(np.arctan2(np.sin(ha), np.cos(ha) * np.sin(lat)
                                    - np.tan(decl) * np.cos(lat))) + 180
    return zenith, np.mod(azimuth, 360)


def extra_radiation_w_per_m2(times_utc: np.ndarray) -> np.ndarray:
    """Extraterrestrial normal irradiance [W/m²]: Spencer (1971), solar constant 1366.1 W/m²
    and day angle 2π(doy − 1)/365 (as pvlib)."""
    b = 2 * np.pi * (_day_of_year(times_utc) - 1) / 365
    return 1366.1 * (1.00011 + 0.034221 * np.cos(b) + 0.00128 * np.sin(b)
                     + 0.000719 * np.cos(2 * b) + 0.000077 * np.sin(2 * b))


def erbs(ghi_w_per_m2: np.ndarray, zenith_deg: np.ndarray, dni_extra_w_per_m2: np.ndarray,
         min_cos_zenith: float = 0.065, max_zenith_deg: float = 87.0
         ) -> tuple[np.ndarray, np.ndarray]:
    """(DNI, DHI) [W/m²] from GHI by the Erbs diffuse-fraction correlation."""
    ghi = np.asarray(ghi_w_per_m2, dtype=float)
    cos_z = np.cos(np.radians(zenith_deg))
    kt = ghi / (dni_extra_w_per_m2 * np.maximum(cos_z, min_cos_zenith))
    kt = np.clip(kt, 0.0, 1.0)
    df = np.where(kt <= 0.22, 1 - 0.09 * kt,
                  np.where(kt <= 0.8,
                           0.9511 - 0.1604 * kt + 4.388 * kt**2 - 16.638 * kt**3
                           + 12.336 * kt**4,
                           0.165))
    dhi = df * ghi
    with np.errstate(divide="ignore", invalid="ignore"):
        dni = (ghi - dhi) / cos_z
    bad = (zenith_deg > max_zenith_deg) | (ghi < 0) | ~(dni >= 0)
    return np.where(bad, 0.0, dni), np.where(bad, ghi, dhi)


def cos_aoi(tilt_deg: float, surface_azimuth_deg: float, zenith_deg: np.ndarray,
            azimuth_deg: np.ndarray) -> np.ndarray:
    """Cosine of the angle of incidence of beam radiation on a plane (may be < 0: behind it)."""
    t, z = np.radians(tilt_deg), np.radians(zenith_deg)
    c = np.cos(t) * np.cos(z) + np.sin(t) * np.sin(z) * np.cos(
        np.radians(azimuth_deg - surface_azimuth_deg))
    return np.clip(c, -1.0, 1.0)


def poa_isotropic(tilt_deg: float, surface_azimuth_deg: float, zenith_deg: np.ndarray,
                  azimuth_deg: np.ndarray, dni: np.ndarray, ghi: np.ndarray, dhi: np.ndarray,
                  albedo: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(beam, sky diffuse, ground-reflected) irradiance on the plane [W/m²], isotropic sky."""
    beam = np.maximum(dni * cos_aoi(tilt_deg, surface_azimuth_deg, zenith_deg, azimuth_deg), 0.0)
    ct = np.cos(np.radians(tilt_deg))
    return beam, dhi * (1 + ct) / 2, ghi * albedo * (1 - ct) / 2


def ashrae_iam(cos_incidence: np.ndarray, b0: float) -> np.ndarray:
    """ASHRAE incidence-angle modifier 1 − b0·(1/cos θ − 1), 0 at and beyond 90°."""
    with np.errstate(divide="ignore"):
        iam = 1 - b0 * (1 / cos_incidence - 1)
    return np.where(cos_incidence > 0, np.clip(iam, 0.0, 1.0), 0.0)


def irradiance_components(times_utc: np.ndarray, ghi_w_per_m2: np.ndarray,
                          latitude_deg: float, longitude_deg: float) -> dict[str, np.ndarray]:
    """Sun position and the Erbs split of GHI at the given instants (reused for many planes)."""
    zen, az = solar_position(times_utc, latitude_deg, longitude_deg)
    ghi = np.maximum(np.asarray(ghi_w_per_m2, dtype=float), 0.0)
    dni, dhi = erbs(ghi, zen, extra_radiation_w_per_m2(times_utc))
    return {"zenith": zen, "azimuth": az, "ghi": ghi, "dni": dni, "dhi": dhi}


def plane_irradiance_w_per_m2(comp: dict[str, np.ndarray], tilt_deg: float,
                              surface_azimuth_deg: float, albedo: float) -> np.ndarray:
    """Total irradiance on a plane (e.g. a vertical façade, tilt 90°) [W/m²]."""
    parts = poa_isotropic(tilt_deg, surface_azimuth_deg, comp["zenith"], comp["azimuth"],
                          comp["dni"], comp["ghi"], comp["dhi"], albedo)
    return parts[0] + parts[1] + parts[2]


def pv_ac_kw(p: PvTwinParams, comp: dict[str, np.ndarray], t_amb_c: np.ndarray) -> np.ndarray:
    """Available AC power [kW, ≥ 0] of the array for the irradiance components ``comp``."""
    beam, sky, ground = poa_isotropic(p.tilt_deg, p.azimuth_deg, comp["zenith"], comp["azimuth"],
                                      comp["dni"], comp["ghi"], comp["dhi"], p.albedo)
    poa = beam + sky + ground
    c_aoi = cos_aoi(p.tilt_deg, p.azimuth_deg, comp["zenith"], comp["azimuth"])
    effective = beam * ashrae_iam(c_aoi, p.iam_b0) + sky + ground
    t_cell = np.asarray(t_amb_c, dtype=float) + poa / (p.u0_w_per_m2_k
                                                       + p.u1_w_s_per_m3_k * p.wind_m_per_s)
    pdc = p.p_dc0_kw * effective / 1000.0 * (1 + p.gamma_pdc_per_k * (t_cell - 25.0))
    pdc = np.maximum(pdc * (1 - p.system_loss_frac), 0.0)
    return pvwatts_inverter_kw(pdc, p.p_ac0_kw, p.eta_inv_nom)


def pvwatts_inverter_kw(pdc_kw: np.ndarray, p_ac0_kw: float, eta_inv_nom: float = 0.96,
                        eta_inv_ref: float = 0.9637) -> np.ndarray:
    """PVWatts inverter: part-load efficiency curve, AC output clipped at ``p_ac0_kw``."""
    pdc0 = p_ac0_kw / eta_inv_nom  # the inverter's DC rating, as pvlib's pdc0
    pdc = np.asarray(pdc_kw, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        zeta = pdc / pdc0
        eta = eta_inv_nom / eta_inv_ref * (-0.0162 * zeta - 0.0059 / zeta + 0.9858)
    ac = np.minimum(np.maximum(eta, 0.0) * pdc, p_ac0_kw)
    return np.where(pdc > 0, ac, 0.0)
