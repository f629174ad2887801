"""Hot-water draw forecast (DESIGN §1: the same time one week earlier): pure, no IO.

The draw forecast for the valid time v is the draw observed at v − 7 days (v − 14 days … for
horizons beyond a week, so it is always observed). Where that value is missing, the step takes the
mean daily profile of the available history (mean per UTC 15-min slot of the day; the overall mean
for a slot never observed); with no usable history at all, zeros. :class:`DhwForecast` says which.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Literal

import numpy as np
import pandas as pd

from prosumer_daemon.forecasting._common import (
    STEP,
    STEPS_PER_DAY,
    check_n,
    check_t0,
    history_before,
)

STEPS_PER_WEEK = 7 * STEPS_PER_DAY
DhwSource = Literal["week_ago", "mean_daily_profile", "zeros"]


@dataclass(frozen=True, eq=False)
class DhwForecast:
    """``draw_l`` (litres per base step, ≥ 0); ``source``: "week_ago" when every step is the
    week-ago value, "mean_daily_profile" when some step fell back to the profile, "zeros" when
    there was no history; ``n_fallback_steps``: steps not taken from the week-ago value."""

    draw_l: np.ndarray
    source: DhwSource
    n_fallback_steps: int


class DhwForecaster:
    """Week-ago persistence of the hot-water draw with a daily-profile fallback."""

    def forecast(self, t0_utc: datetime, history_dhw_draw_l: pd.Series, n: int) -> DhwForecast:
        """``n`` values from ``t0_utc`` from the history strictly before t0 (no minimum length:
        a short history degrades to the profile, then to zeros)."""
        t0 = check_t0(t0_utc)
        n = check_n(n)
        hist = history_before(history_dhw_draw_l, t0, "hot-water draw history")
        hist = hist.astype(float).dropna()
        if len(hist) == 0:
            return DhwForecast(np.zeros(n), "zeros", n)
        k = np.arange(n)
        valid = pd.date_range(t0, periods=n, freq=STEP)
        source_t = valid - STEPS_PER_WEEK * STEP * (k // STEPS_PER_WEEK + 1)
        draw = hist.reindex(source_t).to_numpy(float, copy=True)
        missing = ~np.isfinite(draw)
        if missing.any():
            draw[missing] = _daily_profile(hist)[_slot(valid[missing])]
        return DhwForecast(np.maximum(draw, 0.0),
                           "mean_daily_profile" if missing.any() else "week_ago",
                           int(missing.sum()))


def _slot(index: pd.DatetimeIndex) -> np.ndarray:
    return np.asarray(index.hour * 4 + index.minute // 15)


def _daily_profile(hist: pd.Series) -> np.ndarray:
    """Mean draw per UTC 15-min slot of the day (96 values), overall mean where unobserved."""
    means = hist.groupby(_slot(hist.index)).mean()
    profile = np.full(STEPS_PER_DAY, float(hist.mean()))
    profile[means.index.to_numpy(int)] = means.to_numpy(float)
    return profile
