"""The carbon forecast from history only (``CarbonForecaster(mode="history")``)."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pandas as pd
import pytest

from prosumer_daemon.errors import InputError
from prosumer_daemon.forecasting.carbon import CarbonForecaster

T0 = datetime(2021, 11, 20, 6, tzinfo=UTC)


def _series(values_per_day, days=6, start=datetime(2021, 11, 15, tzinfo=UTC)):
    idx = pd.date_range(start, periods=96 * days, freq="15min", tz=UTC)
    return pd.Series(np.tile(values_per_day, days), index=idx)


def test_a_daily_pattern_is_forecast_exactly_and_the_future_is_never_read():
    day = 150 + 60 * np.sin(np.arange(96) / 96 * 2 * np.pi)
    s = _series(day)
    fc = CarbonForecaster("history").forecast(T0, s, 96)
    k0 = int((T0 - s.index[0]) / pd.Timedelta("15min")) % 96
    np.testing.assert_allclose(fc, np.roll(day, -k0), atol=1e-9)
    future = s.copy()
    future[future.index >= T0] = 999.0
    np.testing.assert_allclose(CarbonForecaster("history").forecast(T0, future, 96), fc)


def test_the_last_anomaly_decays_onto_the_profile():
    s = _series(np.full(96, 100.0))
    s[s.index == T0 - pd.Timedelta("15min")] = 160.0  # the last observation is 60 high
    fc = CarbonForecaster("history", anomaly_tau_h=6.0, profile_days=3).forecast(T0, s, 96)
    # the profile's slot of the last observation: (160 + 100 + 100) / 3 = 120; anomaly 40
    k = np.arange(96)
    want = np.where(k == 95, 120.0, 100.0) + 40.0 * np.exp(-(k + 1) * 0.25 / 6.0)
    np.testing.assert_allclose(fc, want, rtol=1e-12)


def test_too_little_history_is_a_clear_error():
    s = _series(np.full(96, 100.0), days=2, start=datetime(2021, 11, 18, 12, tzinfo=UTC))
    with pytest.raises(InputError, match="spans less than 3 days"):
        CarbonForecaster("history").forecast(T0, s, 8)
