"""Plane-of-array irradiance from global horizontal irradiance, with pvlib: pure, no IO.

A PV array tilted 30° south sees more than GHI on a low winter sun and less at dawn and dusk; a
regression on GHI (eqn:pv) mixes both into one slope. The forecaster therefore regresses on the
irradiance in the array's plane: solar position (pvlib's NREL SPA, at the middle of each 15-min
step, since the values are step means), the diffuse share by Erbs' correlation, and the
Hay–Davies transposition (circumsolar diffuse, ground reflection with the array's albedo). These
are standard choices a site without irradiance components would make; they are not the
simulation twin's own chain (isotropic sky), which the controller must not know.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib

from prosumer_daemon.domain.params import PvArray
from prosumer_daemon.forecasting._common import STEP


def poa_w_per_m2(array: PvArray, times_utc: pd.DatetimeIndex,
                 ghi_w_per_m2: np.ndarray) -> np.ndarray:
    """Mean plane-of-array irradiance [W/m², ≥ 0] of the 15-min steps starting at
    ``times_utc`` for their mean GHI; 0 where the GHI is 0 or the sun is down."""
    ghi = np.maximum(np.nan_to_num(np.asarray(ghi_w_per_m2, float)), 0.0)
    mid = pd.DatetimeIndex(times_utc) + STEP / 2
    sun = pvlib.solarposition.get_solarposition(mid, array.latitude_deg, array.longitude_deg)
    zenith = sun["apparent_zenith"].to_numpy(float)
    dni_extra = pvlib.irradiance.get_extra_radiation(mid).to_numpy(float)
    parts = pvlib.irradiance.erbs(ghi, zenith, mid)
    total = pvlib.irradiance.get_total_irradiance(
        array.tilt_deg, array.azimuth_deg, zenith, sun["azimuth"].to_numpy(float),
        dni=np.asarray(parts["dni"], float), ghi=ghi, dhi=np.asarray(parts["dhi"], float),
        dni_extra=dni_extra, albedo=array.albedo, model="haydavies")
    poa = np.nan_to_num(np.asarray(total["poa_global"], float))
    return np.where(ghi > 0.0, np.maximum(poa, 0.0), 0.0)
