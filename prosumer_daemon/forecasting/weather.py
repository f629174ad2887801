"""Numerical-weather-forecast *emulator* for the virtual experiment (pure, no IO).

A real NWP is issued every ``issue_every_h`` hours (00 and 12 UTC by default) and stays fixed until
the next issue. This emulator builds such a forecast from the *true* future weather passed in by the
virtual experiment (it is not a forecaster of its own and it is the one place that reads values at
or after t0, on purpose): the forecast valid at lead L hours after the issue is

* ambient temperature ``T + e_T(L)``, with ``e_T`` a Gaussian random walk in lead,
  ``std = sigma_t_c_per_sqrt_h · sqrt(L)`` °C;
* irradiance ``G · exp(e_G(L))``, a multiplicative (log-normal) error with the same random-walk
  shape, ``std(e_G) = sigma_ghi_rel_per_sqrt_h · sqrt(L)``, so GHI stays ≥ 0 and is 0 at night.

Error paths are seeded by (seed, issue time), so a run is reproducible and every t0 between two
issues sees the same forecast for the same valid time.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import numpy as np
import pandas as pd

from prosumer_daemon.errors import InputError
from prosumer_daemon.forecasting._common import (
    STEP,
    check_n,
    check_t0,
    issue_time,
    lead_random_walk,
    truth_window,
)


@dataclass(frozen=True, eq=False)
class WeatherForecast:
    """Weather on the base grid from ``t0_utc``: ``t_amb_c`` (°C), ``ghi_w_per_m2`` (W/m², ≥ 0),
    from the NWP issued at ``issue_utc``."""

    t0_utc: pd.Timestamp
    issue_utc: pd.Timestamp
    t_amb_c: np.ndarray
    ghi_w_per_m2: np.ndarray


class WeatherForecaster:
    """Emulated NWP (see the module docstring). ``truth`` for :meth:`forecast` is a DataFrame with
    ``t_amb_c`` and ``ghi_w_per_m2`` on a 15-min UTC index covering ``[t0, t0 + n·15 min)``."""

    def __init__(self, seed: int, issue_every_h: float = 12.0,
                 sigma_t_c_per_sqrt_h: float = 0.4, sigma_ghi_rel_per_sqrt_h: float = 0.08):
        if sigma_t_c_per_sqrt_h < 0 or sigma_ghi_rel_per_sqrt_h < 0:
            raise InputError("weather forecast error scales must be >= 0")
        self.seed = int(seed)
        self.issue_every_h = float(issue_every_h)
        self.sigma_t_c_per_sqrt_h = float(sigma_t_c_per_sqrt_h)
        self.sigma_ghi_rel_per_sqrt_h = float(sigma_ghi_rel_per_sqrt_h)

    def forecast(self, t0_utc: datetime, truth: pd.DataFrame, n: int) -> WeatherForecast:
        """The forecast issued last at or before ``t0_utc``, for the ``n`` base steps from t0.

        Reads ``truth`` only on ``[t0, t0 + n·15 min)``; InputError if it is missing there.
        """
        t0 = check_t0(t0_utc)
        n = check_n(n)
        issue = issue_time(t0, self.issue_every_h)
        offset = int((t0 - issue) / STEP)
        window = truth_window(truth[["t_amb_c", "ghi_w_per_m2"]], t0, n, "weather truth")
        e_t = lead_random_walk(self.seed, issue, 0, offset + n, self.sigma_t_c_per_sqrt_h)[offset:]
        e_g = lead_random_walk(self.seed, issue, 1, offset + n,
                               self.sigma_ghi_rel_per_sqrt_h)[offset:]
        ghi = np.maximum(window["ghi_w_per_m2"].to_numpy(float), 0.0) * np.exp(e_g)
        return WeatherForecast(t0_utc=t0, issue_utc=issue,
                               t_amb_c=window["t_amb_c"].to_numpy(float) + e_t,
                               ghi_w_per_m2=ghi)
