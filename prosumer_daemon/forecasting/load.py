"""Uncontrolled-load forecast (paper §"Uncontrolled loads"): pure, no IO.

A blend of the 15-min-ahead persistence (the last observed value) and the 24-h-ahead persistence
(the value one day before the valid time; for valid times a day or more ahead, whole days further
back so it is always observed). For the base step k (lead L = k·0.25 h from t0):

    p̂_k = w_k · p_last + (1 − w_k) · p_day_ago_k,   w_k = exp(−L / tau_h)

so the first step is pure short-term persistence and the forecast moves to the daily pattern with
time constant ``tau_h`` (default 1.5 h). A missing day-ago value falls back to ``p_last``.

With ``profile_days`` = D > 0 the daily pattern is the mean over the last D days of the same
15-min slot of the day (days that were not observed left out) instead of the single day before:
one day's noise averages out while the short-term term keeps the current level. On the five
shipped weeks this cuts the 24-h RMSE from 0.50–0.67 kW to 0.38–0.48 kW
(``benchmarks/forecast_skill.py``).
"""

from __future__ import annotations

from datetime import datetime

import numpy as np
import pandas as pd

from prosumer_daemon.errors import InputError
from prosumer_daemon.forecasting._common import (
    DT_BASE_H,
    STEP,
    STEPS_PER_DAY,
    check_n,
    check_t0,
    history_before,
    mean_observed,
)


class LoadForecaster:
    """Blend of 15-min persistence and the daily pattern (the day before, or the mean of the
    last ``profile_days`` days) for ``p_fix_kw`` (kW, ≥ 0)."""

    def __init__(self, tau_h: float = 1.5, profile_days: int = 0):
        if not tau_h > 0:
            raise InputError(f"load blend time constant tau_h={tau_h} must be > 0")
        if int(profile_days) != profile_days or profile_days < 0:
            raise InputError(f"load profile_days={profile_days!r} must be an integer >= 0")
        self.tau_h = float(tau_h)
        self.profile_days = int(profile_days)

    def weights(self, n: int) -> np.ndarray:
        """Weight of the short-term persistence at each of ``n`` steps (1 at lead 0)."""
        return np.exp(-np.arange(n) * DT_BASE_H / self.tau_h)

    def forecast(self, t0_utc: datetime, history_p_fix_kw: pd.Series, n: int) -> np.ndarray:
        """``n`` values from ``t0_utc`` (kW, ≥ 0) from the history strictly before t0.

        InputError if t0 is off the 15-min grid, the history spans less than a day before t0
        or has no finite value.
        """
        t0 = check_t0(t0_utc)
        n = check_n(n)
        hist = history_before(history_p_fix_kw, t0, "load history").astype(float).dropna()
        if len(hist) == 0 or hist.index[0] > t0 - STEPS_PER_DAY * STEP:
            raise InputError(f"load history before {t0.isoformat()} spans less than 24 h")
        p_last = float(hist.iloc[-1])
        valid = pd.date_range(t0, periods=n, freq=STEP)
        days_back = np.arange(n) // STEPS_PER_DAY + 1       # keeps the source time before t0
        p_day = np.array([hist.reindex(valid - pd.to_timedelta(days_back + d, unit="D"))
                          .to_numpy(float) for d in range(max(self.profile_days, 1))])
        p_day = mean_observed(p_day, p_last)
        w = self.weights(n)
        return np.maximum(w * p_last + (1.0 - w) * p_day, 0.0)

