"""Grid carbon-intensity forecast for the virtual experiment (pure, no IO).

``mode="perfect"`` returns the true future intensity, as in the paper. ``mode="noisy"`` emulates a
forecast issued every ``issue_every_h`` hours: truth × exp(e(L)), e a Gaussian random walk in lead
L hours since the issue with ``std = sigma_rel_per_sqrt_h · sqrt(L)``, seeded by (seed, issue time),
so it is reproducible, ≥ 0 and fixed between issues. Like the weather emulator, it reads the truth
on the horizon on purpose; it is not a forecaster of its own. ``mode="history"`` is one: it reads
only the intensity observed strictly before t0 — the mean profile of the last ``profile_days``
days at each time of day, plus the last observed anomaly (last value − its profile value)
decaying with ``anomaly_tau_h`` — a forecast any site can make from the intensity it has
recorded (and the fallback when a carbon service is down).
"""

from __future__ import annotations

from datetime import datetime
from typing import Literal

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
    issue_time,
    lead_random_walk,
    time_of_day_profile,
    truth_window,
)


class CarbonForecaster:
    """Carbon intensity (gCO₂eq/kWh) on the base grid from t0: perfect, noisy or history."""

    def __init__(self, mode: Literal["perfect", "noisy", "history"] = "perfect", seed: int = 0,
                 sigma_rel_per_sqrt_h: float = 0.03, issue_every_h: float = 1.0,
                 profile_days: int = 3, anomaly_tau_h: float = 6.0):
        if mode not in ("perfect", "noisy", "history"):
            raise InputError(f"carbon forecast mode {mode!r} must be 'perfect', 'noisy' or "
                             "'history'")
        if profile_days < 1 or not anomaly_tau_h > 0:
            raise InputError("carbon history forecast needs profile_days >= 1, anomaly_tau_h > 0")
        self.profile_days, self.anomaly_tau_h = int(profile_days), float(anomaly_tau_h)
        if sigma_rel_per_sqrt_h < 0:
            raise InputError("carbon forecast error scale must be >= 0")
        self.mode = mode
        self.seed = int(seed)
        self.sigma_rel_per_sqrt_h = float(sigma_rel_per_sqrt_h)
        self.issue_every_h = float(issue_every_h)

    def forecast(self, t0_utc: datetime, truth_ci_g_per_kwh: pd.Series, n: int) -> np.ndarray:
        """``n`` values from ``t0_utc`` (gCO₂eq/kWh, ≥ 0); reads the truth only on
        ``[t0, t0 + n·15 min)`` and raises InputError if it is missing there."""
        t0 = check_t0(t0_utc)
        n = check_n(n)
        if self.mode == "history":
            return self._from_history(t0, truth_ci_g_per_kwh, n)
        ci = np.maximum(
            truth_window(truth_ci_g_per_kwh, t0, n, "carbon-intensity truth").to_numpy(float), 0.0)
        if self.mode == "perfect":
            return ci
        issue = issue_time(t0, self.issue_every_h)
        offset = int((t0 - issue) / STEP)
        e = lead_random_walk(self.seed, issue, 2, offset + n, self.sigma_rel_per_sqrt_h)[offset:]
        return ci * np.exp(e)

    def _from_history(self, t0: pd.Timestamp, series: pd.Series, n: int) -> np.ndarray:
        """The ``history`` mode (module doc): only values strictly before ``t0``."""
        hist = history_before(series, t0, "carbon-intensity history").astype(float).dropna()
        days = self.profile_days
        if len(hist) == 0 or hist.index[0] > t0 - days * STEPS_PER_DAY * STEP:
            raise InputError(f"carbon-intensity history before {t0.isoformat()} spans less "
                             f"than {days} days")
        profile = time_of_day_profile(hist, t0, days)
        recent_mean = float(hist[hist.index >= t0 - days * STEPS_PER_DAY * STEP].mean())
        profile = np.where(np.isfinite(profile), profile, recent_mean)
        k = np.arange(n)
        base = profile[k % STEPS_PER_DAY]
        anomaly = float(hist.iloc[-1]) - profile[(-1) % STEPS_PER_DAY]
        decay = np.exp(-(k + 1) * DT_BASE_H / self.anomaly_tau_h)
        return np.maximum(base + anomaly * decay, 0.0)
