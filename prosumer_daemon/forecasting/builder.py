"""The cycle's forecast phase assembled: every forecaster of this package on one ``History``.

``ForecastBuilder.build(t0, history)`` returns the controller's ``Forecasts`` for the horizon:
weather and carbon from ``inputs`` (the weather issued every ``issue_every_h`` with growing
error, the NWP emulator of ``weather``; in production the forecast table itself, with the errors
set to zero by ``ForecastSettings.for_table``), uncontrolled load and DHW draws by persistence
from the history, PV by the regression on the weather forecast, EV windows from the sessions.
``History`` is the historian's view on the 15-min grid that the persistence forecasters read
(strictly before ``t0``). Pure numpy/pandas: no IO, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from datetime import datetime

import numpy as np
import pandas as pd

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.signals import EvSession, EvWindow, Forecasts, ev_series
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.forecasting.carbon import CarbonForecaster
from prosumer_daemon.forecasting.dhw import DhwForecaster
from prosumer_daemon.forecasting.load import LoadForecaster
from prosumer_daemon.forecasting.pv import PvForecaster
from prosumer_daemon.forecasting.weather import WeatherForecaster

#: trip energy assumed before any session was observed [kWh]
DEFAULT_TRIP_KWH = 10.0


@dataclass(frozen=True)
class ForecastSettings:
    """How forecasts are made: the NWP emulator's error growth and issue period, the carbon
    forecast (``perfect``, ``noisy`` or ``history``), the load blend's time constant and daily
    pattern (``load_profile_days`` 0: the day before; D: the mean of the last D days), the DHW
    draw model (``week_ago`` or ``profile`` over ``dhw_profile_days``), the PV regressor
    (``ghi`` or ``poa``: plane-of-array irradiance of the site's array)."""

    weather_sigma_t_c_per_sqrt_h: float = 0.4
    weather_sigma_ghi_rel_per_sqrt_h: float = 0.08
    weather_issue_every_h: float = 12.0
    carbon: str = "perfect"
    carbon_sigma_rel_per_sqrt_h: float = 0.03
    load_tau_h: float = 1.5
    load_profile_days: int = 14
    dhw_model: str = "profile"
    dhw_profile_days: int = 21
    pv_model: str = "ghi"

    @property
    def lookback_days(self) -> int:
        """Days of history the persistence forecasters read (one more: the horizon's 2nd day)."""
        dhw = self.dhw_profile_days if self.dhw_model == "profile" else 7
        return max(dhw, self.load_profile_days, 7) + 1

    def for_table(self) -> ForecastSettings:
        """These settings for a real forecast table as ``inputs``: the table already *is* the
        forecast, so no emulated error is added and it is re-read every cycle."""
        return replace(self, weather_sigma_t_c_per_sqrt_h=0.0,
                       weather_sigma_ghi_rel_per_sqrt_h=0.0, weather_issue_every_h=0.25,
                       carbon="perfect")


class History:
    """The historian's view on the base grid: measured signals, filled cycle by cycle.
    Forecasters get slices strictly before t0."""

    COLUMNS = ("p_fix_kw", "dhw_draw_l", "p_pv_kw", "t_amb_c", "ghi_w_per_m2")

    def __init__(self, index: pd.DatetimeIndex):
        self.index = index
        self.data = {c: np.full(len(index), np.nan) for c in self.COLUMNS}
        self.pos = {t: i for i, t in enumerate(index)}

    def put(self, t: datetime, **values: float) -> None:
        i = self.pos[pd.Timestamp(t)]
        for k, v in values.items():
            self.data[k][i] = v

    def before(self, t0: datetime, column: str) -> pd.Series:
        i = self.pos[pd.Timestamp(t0)]
        return pd.Series(self.data[column][:i], index=self.index[:i], name=column)

    def frame_before(self, t0: datetime, columns) -> pd.DataFrame:
        i = self.pos[pd.Timestamp(t0)]
        return pd.DataFrame({c: self.data[c][:i] for c in columns}, index=self.index[:i])


class ForecastBuilder:
    """Builds the controller's realistic ``Forecasts`` each cycle (see the module doc).

    ``inputs``: a 15-min table with ``t_amb_c``, ``ghi_w_per_m2``, ``ci_g_per_kwh`` covering
    t0 + horizon; ``sessions``: the EV windows (replace the attribute to refresh them)."""

    def __init__(self, site: SiteParams, settings: ForecastSettings, seed: int,
                 inputs: pd.DataFrame, sessions: list[EvSession]):
        f = settings
        self.site, self.settings, self.inputs, self.sessions = site, settings, inputs, sessions
        self.n = sum(site.horizon.step_minutes) // site.model_dt_min
        self.weather = WeatherForecaster(seed, issue_every_h=f.weather_issue_every_h,
                                         sigma_t_c_per_sqrt_h=f.weather_sigma_t_c_per_sqrt_h,
                                         sigma_ghi_rel_per_sqrt_h=f.weather_sigma_ghi_rel_per_sqrt_h)
        self.carbon = CarbonForecaster(mode=f.carbon, seed=seed,
                                       sigma_rel_per_sqrt_h=f.carbon_sigma_rel_per_sqrt_h)
        self.load = LoadForecaster(tau_h=f.load_tau_h, profile_days=f.load_profile_days)
        self.dhw = DhwForecaster(f.dhw_model, f.dhw_profile_days, site.timezone)
        self.pv = PvForecaster(site.pv, plane_of_array=f.pv_model == "poa")
        self.target = site.ev.departure_soc_pct if site.ev.departure_soc_pct is not None else 80.0

    def ev(self, t0: datetime, trip_kwh=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Plug-in share, drive energy and departure targets on the base grid from t0.
        ``trip_kwh(session)``: the trip energy to plan for (default: the mean of the last ten
        observed trips, as a driver's history gives it)."""
        n = self.n
        est = self._trip_estimate(t0)
        windows = [EvWindow(s.arrival_utc, s.departure_utc, self.target,
                            est if trip_kwh is None else trip_kwh(s))
                   for s in self.sessions
                   if s.departure_utc > t0 and s.arrival_utc < t0 + n * QUARTER_HOUR]
        prev = [s for s in self.sessions if s.departure_utc <= t0]
        if prev:  # the previous departure anchors the first trip's drive energy
            last = prev[-1]
            windows.insert(0, EvWindow(last.arrival_utc, last.departure_utc, self.target, 0.0))
        return ev_series(windows, t0, n, self.site.model_dt_min, self.target)

    def build(self, t0: datetime, hist: History) -> Forecasts:
        n = self.n
        ci = self.carbon.forecast(t0, self.inputs["ci_g_per_kwh"], n)
        wf = self.weather.forecast(t0, self.inputs[["t_amb_c", "ghi_w_per_m2"]], n)
        p_fix = self.load.forecast(t0, hist.before(t0, "p_fix_kw"), n)
        draws = self.dhw.forecast(t0, hist.before(t0, "dhw_draw_l"), n).draw_l
        p_pv = self.pv.forecast(t0, hist.before(t0, "p_pv_kw"),
                                hist.frame_before(t0, ["ghi_w_per_m2", "t_amb_c"]), wf)
        return forecasts_from(self.site, t0, wf.t_amb_c, wf.ghi_w_per_m2, ci, p_fix, p_pv, draws,
                              self.ev(t0))

    def _trip_estimate(self, t0: datetime) -> float:
        past = [s.trip_kwh for s in self.sessions if s.arrival_utc < t0 and s.trip_kwh > 0]
        return float(np.mean(past[-10:])) if past else DEFAULT_TRIP_KWH


def forecasts_from(site: SiteParams, t0: datetime, t_amb, ghi, ci, p_fix, p_pv, draws,
                   ev: tuple[np.ndarray, np.ndarray, np.ndarray]) -> Forecasts:
    """``Forecasts`` from raw series, each put in its physical range (irradiance, carbon, load
    ≥ 0, PV ≤ 0, missing draws 0)."""
    connected, drive, target = ev
    return Forecasts(
        t0_utc=t0, dt_base_min=site.model_dt_min, t_amb_c=np.asarray(t_amb, float),
        ghi_w_per_m2=np.maximum(np.asarray(ghi, float), 0.0),
        ci_g_per_kwh=np.maximum(np.asarray(ci, float), 0.0),
        p_fix_kw=np.maximum(np.asarray(p_fix, float), 0.0),
        p_pv_kw=np.minimum(np.asarray(p_pv, float), 0.0),
        dhw_draw_l=np.maximum(np.nan_to_num(np.asarray(draws, float)), 0.0),
        ev_connected=connected, ev_drive_kwh=drive, ev_departure_soc_pct=target)
