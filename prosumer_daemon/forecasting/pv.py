"""PV power forecast (paper eqn:pv plus persistence): pure, no IO, but stateful coefficients.

Regression eqn:pv, ``P̂ = β0 + β1·G + β2·T_amb`` (kW, ≤ 0, 0 when G = 0), with G the forecast
GHI (W/m²) and T_amb the forecast temperature (°C), evaluated by
:func:`~prosumer_daemon.models.assets.pv_forecast_kw`.

Re-identification: once per UTC day (the first forecast of a new day), β is fitted by ordinary
least squares on the last ``fit_days`` days before t0 of measured PV power against measured GHI and
temperature, daylight samples only (G ≥ ``ghi_daylight_w_per_m2``). The fit is kept only if it has
at least ``min_samples`` samples, R² ≥ ``r2_min`` and β1 < 0; otherwise the previous β stay.

Persistence (first hours): the last observed PV power scaled by the ratio of forecast GHI to the
last observed GHI, ``p_last · Ĝ_k / G_last`` — it carries the current performance (snow, soiling,
shading) and still goes to 0 at night. It is used only when the last base step before t0 was
observed with G_last ≥ ``ghi_persistence_min_w_per_m2`` (a low-sun ratio is too noisy). Its weight
falls linearly from 1 at lead 0 to 0 at ``persistence_h`` (3 h), after which the forecast is the
regression. The result is clipped to ≤ 0 and set to 0 where the forecast GHI is 0.

With ``plane_of_array`` (forecast setting ``pv_model: poa``) G is the irradiance in the plane of
the site's array (``PvParams.array``) transposed from GHI by :mod:`.poa`, in the fit, the
regression and the persistence ratio alike.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import pandas as pd

from prosumer_daemon.domain.params import PvParams
from prosumer_daemon.errors import InputError
from prosumer_daemon.forecasting._common import (
    DT_BASE_H,
    STEP,
    check_n,
    check_t0,
    history_before,
)
from prosumer_daemon.forecasting.poa import poa_w_per_m2
from prosumer_daemon.models.assets import pv_forecast_kw


@dataclass(frozen=True)
class PvFit:
    """One re-identification: the fitted β (kW, kW per W/m², kW per °C), its R², the number of
    daylight samples, whether it was accepted, and why not."""

    t0_utc: pd.Timestamp
    beta0_kw: float
    beta1_kw_per_w_m2: float
    beta2_kw_per_c: float
    r2: float
    n_samples: int
    accepted: bool
    reason: str


class PvForecaster:
    """eqn:pv regression re-identified daily, blended with irradiance-scaled persistence."""

    def __init__(self, initial: PvParams, fit_days: int = 7, r2_min: float = 0.8,
                 min_samples: int = 40, ghi_daylight_w_per_m2: float = 10.0,
                 ghi_persistence_min_w_per_m2: float = 50.0, persistence_h: float = 3.0,
                 plane_of_array: bool = False):
        if fit_days < 1 or min_samples < 3 or persistence_h < 0:
            raise InputError("PV forecaster: fit_days >= 1, min_samples >= 3, persistence_h >= 0")
        if plane_of_array and initial.array is None:
            raise InputError("PV forecast pv_model 'poa' needs the array's geometry: "
                             "pv.array {latitude_deg, longitude_deg, tilt_deg, azimuth_deg} "
                             "in the site config")
        self.plane_of_array = bool(plane_of_array)
        self._params = initial
        self.fit_days = int(fit_days)
        self.r2_min = float(r2_min)
        self.min_samples = int(min_samples)
        self.ghi_daylight_w_per_m2 = float(ghi_daylight_w_per_m2)
        self.ghi_persistence_min_w_per_m2 = float(ghi_persistence_min_w_per_m2)
        self.persistence_h = float(persistence_h)
        self._last_fit: PvFit | None = None

    @property
    def params(self) -> PvParams:
        """The coefficients in use."""
        return self._params

    @property
    def last_fit(self) -> PvFit | None:
        """The latest re-identification attempt (accepted or not), None before the first."""
        return self._last_fit

    @property
    def last_r2(self) -> float | None:
        """R² of the latest re-identification attempt."""
        return None if self._last_fit is None else self._last_fit.r2

    def reidentify(self, t0_utc: datetime, history_pv_kw: pd.Series,
                   history_weather: pd.DataFrame) -> PvFit:
        """Fit β on the ``fit_days`` days before t0 and adopt them if the fit is good."""
        t0 = check_t0(t0_utc)
        start = t0 - pd.Timedelta(days=self.fit_days)
        pv = history_before(history_pv_kw, t0, "PV history").astype(float)
        wx = history_before(history_weather[["ghi_w_per_m2", "t_amb_c"]], t0, "weather history")
        data = pd.concat([pv.rename("p"), wx.astype(float)], axis=1, join="inner")
        data = data[(data.index >= start) & (data["ghi_w_per_m2"] >= self.ghi_daylight_w_per_m2)]
        data = data.dropna()
        data["ghi_w_per_m2"] = self._irradiance(data.index, data["ghi_w_per_m2"])
        n = len(data)
        if n < self.min_samples:
            fit = PvFit(t0, np.nan, np.nan, np.nan, np.nan, n, False,
                        f"{n} daylight samples < {self.min_samples}")
        else:
            x = np.column_stack([np.ones(n), data["ghi_w_per_m2"], data["t_amb_c"]])
            y = data["p"].to_numpy(float)
            beta = np.linalg.lstsq(x, y, rcond=None)[0]
            ss_tot = float(np.sum((y - y.mean()) ** 2))
            r2 = 1.0 - float(np.sum((y - x @ beta) ** 2)) / ss_tot if ss_tot > 0 else np.nan
            reason = ("" if r2 >= self.r2_min and beta[1] < 0
                      else f"R²={r2:.3f} (min {self.r2_min}) or β1={beta[1]:.3g} not < 0")
            fit = PvFit(t0, *map(float, beta), r2, n, not reason, reason)
        if fit.accepted:
            self._params = dataclasses.replace(
                self._params, beta0_kw=fit.beta0_kw, beta1_kw_per_w_m2=fit.beta1_kw_per_w_m2,
                beta2_kw_per_c=fit.beta2_kw_per_c)
        self._last_fit = fit
        return fit

    def forecast(self, t0_utc: datetime, history_pv_kw: pd.Series,
                 history_weather: pd.DataFrame, weather_forecast) -> np.ndarray:
        """PV power (kW, ≤ 0) for the steps of ``weather_forecast`` (anything with arrays
        ``ghi_w_per_m2`` and ``t_amb_c`` from t0, e.g. a WeatherForecast); re-identifies first
        if no attempt was made yet on t0's UTC day. Reads history strictly before t0 only."""
        t0 = check_t0(t0_utc)
        if self._last_fit is None or self._last_fit.t0_utc.date() != t0.date():
            self.reidentify(t0, history_pv_kw, history_weather)
        ghi = np.asarray(weather_forecast.ghi_w_per_m2, float)
        t_amb = np.asarray(weather_forecast.t_amb_c, float)
        n = check_n(len(ghi))
        if len(t_amb) != n:
            raise InputError("PV forecast: weather forecast arrays differ in length")
        ghi = self._irradiance(pd.date_range(t0, periods=n, freq=STEP), ghi)
        p = pv_forecast_kw(self._params, ghi, t_amb)
        pers = self._persistence(t0, history_pv_kw, history_weather, ghi)
        if pers is not None:
            w = np.clip(1.0 - np.arange(n) * DT_BASE_H / self.persistence_h, 0.0, 1.0) \
                if self.persistence_h > 0 else np.zeros(n)
            p = w * pers + (1.0 - w) * p
        return np.where(ghi > 0.0, np.minimum(p, 0.0), 0.0)

    def _irradiance(self, times: pd.DatetimeIndex, ghi) -> np.ndarray:
        """The regressor G: GHI, or its plane-of-array transposition."""
        ghi = np.asarray(ghi, float)
        if not self.plane_of_array:
            return ghi
        return poa_w_per_m2(self._params.array, times, ghi)

    def _persistence(self, t0: pd.Timestamp, history_pv_kw: pd.Series,
                     history_weather: pd.DataFrame, ghi_fc: np.ndarray) -> np.ndarray | None:
        last = t0 - STEP
        pv = history_before(history_pv_kw, t0, "PV history")
        wx = history_before(history_weather, t0, "weather history")
        if last not in pv.index or last not in wx.index:
            return None
        p_last = float(pv.loc[last])
        g_last = float(self._irradiance(pd.DatetimeIndex([last]),
                                        [wx.loc[last, "ghi_w_per_m2"]])[0])
        if not (np.isfinite(p_last) and np.isfinite(g_last)
                and g_last >= self.ghi_persistence_min_w_per_m2):
            return None
        return min(p_last, 0.0) * ghi_fc / g_last
