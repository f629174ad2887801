"""Grid carbon-intensity forecast for the virtual experiment (pure, no IO).

``mode="perfect"`` returns the true future intensity, as in the paper. ``mode="noisy"`` emulates a
forecast issued every ``issue_every_h`` hours: truth × exp(e(L)), e a Gaussian random walk in lead
L hours since the issue with ``std = sigma_rel_per_sqrt_h · sqrt(L)``, seeded by (seed, issue time),
so it is reproducible, ≥ 0 and fixed between issues. Like the weather emulator, it reads the truth
on the horizon on purpose; it is not a forecaster of its own.
"""

from __future__ import annotations

from datetime import datetime
from typing import Literal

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


class CarbonForecaster:
    """Carbon intensity (gCO₂eq/kWh) on the base grid from t0: perfect or noisy."""

    def __init__(self, mode: Literal["perfect", "noisy"] = "perfect", seed: int = 0,
                 sigma_rel_per_sqrt_h: float = 0.03, issue_every_h: float = 1.0):
        if mode not in ("perfect", "noisy"):
            raise InputError(f"carbon forecast mode {mode!r} must be 'perfect' or 'noisy'")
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
        ci = np.maximum(
            truth_window(truth_ci_g_per_kwh, t0, n, "carbon-intensity truth").to_numpy(float), 0.0)
        if self.mode == "perfect":
            return ci
        issue = issue_time(t0, self.issue_every_h)
        offset = int((t0 - issue) / STEP)
        e = lead_random_walk(self.seed, issue, 2, offset + n, self.sigma_rel_per_sqrt_h)[offset:]
        return ci * np.exp(e)
