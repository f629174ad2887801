"""Hot-water draw forecast: pure, no IO.

``week_ago`` (DESIGN §1): the draw forecast for the valid time v is the draw observed at v − 7
days (v − 14 days … for horizons beyond a week, so it is always observed). Where that value is
missing, the step takes the mean daily profile of the available history (mean per UTC 15-min slot
of the day; the overall mean for a slot never observed); with no usable history at all, zeros.
:class:`DhwForecast` says which.

``profile``: the expected draw of v's 15-min slot of the day over the last ``profile_days`` days
(21): the mean of that slot on days of v's own type (weekday or weekend, in the site's time zone)
averaged half and half with its mean on all days. One week's single draws put a 90-L draw
exactly where it was once; the profile spreads what the household usually draws over the times it
draws. On the five shipped weeks it beats week-ago on the per-step RMSE (9.0–9.3 vs 11.4–12.8 L)
and on the 2-h and 6-h totals (``benchmarks/forecast_skill.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Literal

import numpy as np
import pandas as pd

from prosumer_daemon.errors import InputError
from prosumer_daemon.forecasting._common import (
    STEP,
    STEPS_PER_DAY,
    check_n,
    check_t0,
    history_before,
    mean_observed,
)

STEPS_PER_WEEK = 7 * STEPS_PER_DAY
DhwSource = Literal["week_ago", "mean_daily_profile", "profile", "zeros"]


@dataclass(frozen=True, eq=False)
class DhwForecast:
    """``draw_l`` (litres per base step, ≥ 0); ``source``: "week_ago" when every step is the
    week-ago value, "mean_daily_profile" when some step fell back to the profile, "zeros" when
    there was no history; ``n_fallback_steps``: steps not taken from the week-ago value."""

    draw_l: np.ndarray
    source: DhwSource
    n_fallback_steps: int


class DhwForecaster:
    """Week-ago persistence of the hot-water draw with a daily-profile fallback, or the
    day-type profile (see the module doc)."""

    def __init__(self, mode: str = "week_ago", profile_days: int = 21,
                 timezone: str = "UTC"):
        if mode not in ("week_ago", "profile"):
            raise InputError(f"DHW forecast mode {mode!r}: choose week_ago or profile")
        if int(profile_days) != profile_days or profile_days < 1:
            raise InputError(f"DHW profile_days={profile_days!r} must be an integer >= 1")
        self.mode, self.profile_days, self.timezone = mode, int(profile_days), timezone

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
        if self.mode == "profile":
            return DhwForecast(self._profile(hist, valid), "profile", 0)
        source_t = valid - STEPS_PER_WEEK * STEP * (k // STEPS_PER_WEEK + 1)
        draw = hist.reindex(source_t).to_numpy(float, copy=True)
        missing = ~np.isfinite(draw)
        if missing.any():
            draw[missing] = _daily_profile(hist)[_slot(valid[missing])]
        return DhwForecast(np.maximum(draw, 0.0),
                           "mean_daily_profile" if missing.any() else "week_ago",
                           int(missing.sum()))


    def _profile(self, hist: pd.Series, valid: pd.DatetimeIndex) -> np.ndarray:
        n = len(valid)
        days_back = np.arange(n) // STEPS_PER_DAY + 1       # keeps the source time before t0
        weekend = _weekend(valid, self.timezone)
        rows, same = [], []
        for d in range(self.profile_days):
            src = valid - pd.to_timedelta(days_back + d, unit="D")
            rows.append(hist.reindex(src).to_numpy(float))
            same.append(_weekend(src, self.timezone) == weekend)
        rows_a, same_a = np.array(rows), np.array(same)
        overall = float(hist.mean())
        all_days = mean_observed(rows_a, overall)
        own_type = mean_observed(np.where(same_a, rows_a, np.nan), all_days)
        return np.maximum(0.5 * own_type + 0.5 * all_days, 0.0)


def _weekend(index: pd.DatetimeIndex, tz: str) -> np.ndarray:
    return np.asarray(index.tz_convert(tz).day_of_week >= 5)


def _slot(index: pd.DatetimeIndex) -> np.ndarray:
    return np.asarray(index.hour * 4 + index.minute // 15)


def _daily_profile(hist: pd.Series) -> np.ndarray:
    """Mean draw per UTC 15-min slot of the day (96 values), overall mean where unobserved."""
    means = hist.groupby(_slot(hist.index)).mean()
    profile = np.full(STEPS_PER_DAY, float(hist.mean()))
    profile[means.index.to_numpy(int)] = means.to_numpy(float)
    return profile
