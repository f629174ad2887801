"""Shared checks for the forecasters: the 15-min grid, t0 validation and the no-look-ahead slice.

Pure helpers, no IO. Every forecaster calls :func:`history_before` so that nothing at or after
``t0`` can reach a forecast.
"""

from __future__ import annotations

from datetime import datetime

import numpy as np
import pandas as pd

from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.errors import InputError

STEP = pd.Timedelta(QUARTER_HOUR)  # the base step, as pandas needs it
DT_BASE_MIN = int(QUARTER_HOUR.total_seconds() // 60)
DT_BASE_H = DT_BASE_MIN / 60.0
STEPS_PER_DAY = 96


def check_t0(t0_utc: datetime | pd.Timestamp) -> pd.Timestamp:
    """``t0_utc`` as a UTC Timestamp; InputError if naive or not on the 15-min grid."""
    t0 = pd.Timestamp(t0_utc)
    if t0.tzinfo is None:
        raise InputError(f"t0 {t0.isoformat()} must be timezone-aware (UTC)")
    t0 = t0.tz_convert("UTC")
    if t0 != t0.floor(STEP):
        raise InputError(f"t0 {t0.isoformat()} is not on the {DT_BASE_MIN}-min grid")
    return t0


def check_n(n: int) -> int:
    """The number of base steps to forecast; InputError unless a positive integer."""
    if int(n) != n or n < 1:
        raise InputError(f"forecast length n={n!r} must be a positive integer")
    return int(n)


def _utc_index(data: pd.Series | pd.DataFrame, what: str) -> pd.Series | pd.DataFrame:
    idx = data.index
    if not isinstance(idx, pd.DatetimeIndex) or idx.tz is None:
        raise InputError(f"{what} must have a timezone-aware (UTC) DatetimeIndex")
    if not idx.is_monotonic_increasing or not idx.is_unique:
        raise InputError(f"{what} index must be increasing and unique")
    out = data.copy()
    out.index = idx.tz_convert("UTC")
    return out


def history_before(data: pd.Series | pd.DataFrame, t0: pd.Timestamp,
                   what: str) -> pd.Series | pd.DataFrame:
    """Only the rows strictly before ``t0`` (a copy): the guard against look-ahead."""
    data = _utc_index(data, what)
    return data[data.index < t0]


def on_grid(data: pd.Series | pd.DataFrame, start: pd.Timestamp, n: int):
    """``data`` reindexed onto the ``n`` 15-min steps from ``start`` (NaN where missing)."""
    return data.reindex(pd.date_range(start, periods=n, freq=STEP))


def truth_window(truth: pd.Series | pd.DataFrame, t0: pd.Timestamp, n: int,
                 what: str) -> pd.Series | pd.DataFrame:
    """The emulators' truth on ``[t0, t0 + n·15 min)``; InputError where it is missing."""
    window = on_grid(_utc_index(truth, what), t0, n)
    values = np.asarray(window, dtype=float)
    if not np.all(np.isfinite(values)):
        raise InputError(f"{what} has no finite value for part of [{t0.isoformat()}, "
                         f"{(t0 + n * STEP).isoformat()})")
    return window


def lead_random_walk(seed: int, issue_utc: pd.Timestamp, stream: int, n_steps: int,
                     sigma_per_sqrt_h: float) -> np.ndarray:
    """Error path e_k at lead k·15 min after an issue: a Gaussian random walk, e_0 = 0 and
    std(e_k) = sigma·sqrt(k·0.25 h). Seeded by (seed, issue time, stream) so one issue always
    gets the same path, and the first k values do not depend on ``n_steps``."""
    key = int(issue_utc.value // STEP.value)
    rng = np.random.default_rng([int(seed), key, int(stream)])
    z = rng.standard_normal(max(n_steps - 1, 0))
    return np.concatenate([[0.0], np.cumsum(z)])[:n_steps] * sigma_per_sqrt_h * np.sqrt(DT_BASE_H)


def issue_time(t0: pd.Timestamp, issue_every_h: float) -> pd.Timestamp:
    """The latest issue time ≤ t0 on a grid of ``issue_every_h`` hours from 00 UTC."""
    every = pd.Timedelta(hours=issue_every_h)
    if every < STEP or every % STEP != pd.Timedelta(0) or pd.Timedelta(days=1) % every:
        raise InputError(f"issue_every_h={issue_every_h} must be a multiple of 15 min "
                         "that divides 24 h")
    return t0.floor(every)


def mean_observed(rows: np.ndarray, default) -> np.ndarray:
    """Column means over the finite values of ``rows``; ``default`` where none is finite."""
    seen = np.isfinite(rows)
    count = seen.sum(axis=0)
    total = np.where(seen, rows, 0.0).sum(axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), default)


def time_of_day_profile(series: pd.Series, t0: pd.Timestamp, days: int) -> np.ndarray:
    """The mean of each quarter hour of the day over the last ``days`` days before ``t0`` (96
    values, slot 0 at t0's time of day); NaN where a slot was never observed."""
    recent = series[series.index >= t0 - days * STEPS_PER_DAY * STEP].dropna()
    slot = ((recent.index - t0) / STEP).astype(int) % STEPS_PER_DAY
    return recent.groupby(slot).mean().reindex(range(STEPS_PER_DAY)).to_numpy(float)
