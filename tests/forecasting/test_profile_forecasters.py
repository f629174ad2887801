"""The profile forecasters (load over D days, DHW by day type) and plane-of-array PV."""

from datetime import UTC, datetime, timedelta

import numpy as np
import pandas as pd
import pytest

from prosumer_daemon.domain.params import PvArray, PvParams
from prosumer_daemon.errors import InputError
from prosumer_daemon.forecasting.builder import ForecastSettings
from prosumer_daemon.forecasting.dhw import DhwForecaster
from prosumer_daemon.forecasting.load import LoadForecaster
from prosumer_daemon.forecasting.poa import poa_w_per_m2
from prosumer_daemon.forecasting.pv import PvForecaster

T0 = datetime(2021, 11, 15, 0, 0, tzinfo=UTC)   # a Monday, 01:00 in Zurich
STEP = pd.Timedelta("15min")
AACHEN_SOUTH = PvArray(latitude_deg=50.775, longitude_deg=6.083, tilt_deg=30.0,
                       azimuth_deg=180.0)


def _index(days):
    return pd.date_range(T0 - timedelta(days=days), T0 - STEP, freq=STEP)


def test_load_profile_averages_out_one_days_noise():
    idx = _index(21)
    pattern = 0.5 + 0.3 * np.sin(2 * np.pi * (idx.hour + idx.minute / 60) / 24)
    day = (idx - idx[0]).days
    noise = np.where(day % 2 == 0, 0.2, -0.2)  # alternate days high / low
    hist = pd.Series(pattern + noise, index=idx)
    valid = pd.date_range(T0, periods=96, freq=STEP)
    truth = np.asarray(0.5 + 0.3 * np.sin(2 * np.pi * (valid.hour + valid.minute / 60) / 24))
    day_before = LoadForecaster(tau_h=1.5).forecast(T0, hist, 96)
    profile = LoadForecaster(tau_h=1.5, profile_days=14).forecast(T0, hist, 96)
    far = slice(48, 96)  # where the short-term persistence has faded
    assert np.abs(day_before[far] - truth[far]).mean() > 0.15
    assert np.abs(profile[far] - truth[far]).mean() < 0.02


def test_load_profile_reads_nothing_at_or_after_t0():
    idx = pd.date_range(T0 - timedelta(days=15), T0 + timedelta(days=2), freq=STEP)
    hist = pd.Series(1.0, index=idx)
    hist[hist.index >= T0] = 1e6
    assert LoadForecaster(profile_days=14).forecast(T0, hist, 192).max() == pytest.approx(1.0)


def test_load_profile_days_must_be_a_whole_number():
    with pytest.raises(InputError, match="profile_days"):
        LoadForecaster(profile_days=-1)


def _draws(end, days):
    """60 L at 07:00 local on weekdays, at 10:00 on weekends (Europe/Zurich), before ``end``."""
    idx = pd.date_range(end - timedelta(days=days), end - STEP, freq=STEP)
    local = idx.tz_convert("Europe/Zurich")
    weekend = local.day_of_week >= 5
    at7 = (local.hour == 7) & (local.minute == 0)
    at10 = (local.hour == 10) & (local.minute == 0)
    return pd.Series(np.where((at7 & ~weekend) | (at10 & weekend), 60.0, 0.0), index=idx)


def _draw_at(fc, start, local_day, hour):
    t = pd.Timestamp(f"{local_day} {hour:02d}:00", tz="Europe/Zurich").tz_convert("UTC")
    return fc[int((t - pd.Timestamp(start)) / STEP)]


def test_dhw_profile_expects_the_draws_of_the_day_type():
    t0 = datetime(2021, 11, 19, 23, 0, tzinfo=UTC)  # Saturday 00:00 local
    fc = DhwForecaster("profile", 21, "Europe/Zurich").forecast(
        t0, _draws(t0, 28), 96 * 3).draw_l
    sat, mon = "2021-11-20", "2021-11-22"
    # half own day type, half all days: 32 L vs 21 L; without the day type 17 L vs 43 L
    assert _draw_at(fc, t0, sat, 10) > 1.3 * _draw_at(fc, t0, sat, 7) > 0
    assert _draw_at(fc, t0, mon, 7) > 1.3 * _draw_at(fc, t0, mon, 10) > 0


def test_dhw_profile_ignores_the_future_and_is_never_negative():
    idx = pd.date_range(T0 - timedelta(days=22), T0 + timedelta(days=1), freq=STEP)
    hist = pd.Series(5.0, index=idx)
    hist[hist.index >= T0] = 1e6
    fc = DhwForecaster("profile", 21, "UTC").forecast(T0, hist, 96)
    assert fc.source == "profile"
    assert fc.draw_l.max() == pytest.approx(5.0) and fc.draw_l.min() >= 0


def test_dhw_mode_is_checked():
    with pytest.raises(InputError, match="week_ago or profile"):
        DhwForecaster("median")


def test_lookback_covers_the_longest_profile():
    assert ForecastSettings().lookback_days >= 8
    assert ForecastSettings(dhw_model="profile", dhw_profile_days=21).lookback_days >= 22
    assert ForecastSettings(load_profile_days=30).lookback_days >= 31


def test_poa_follows_the_arrays_orientation():
    # a clear winter noon at 50.8° N: the low sun favours a south-tilted plane over the horizontal
    times = pd.date_range("2021-12-21 11:00", periods=8, freq=STEP, tz="UTC")
    ghi = np.full(8, 250.0)
    south = poa_w_per_m2(AACHEN_SOUTH, times, ghi)
    north = poa_w_per_m2(PvArray(50.775, 6.083, 30.0, 0.0), times, ghi)
    flat = poa_w_per_m2(PvArray(50.775, 6.083, 0.0, 180.0), times, ghi)
    assert (south > 1.3 * ghi).all() and (north < 0.8 * ghi).all()
    np.testing.assert_allclose(flat, ghi, rtol=0.02)
    night = pd.date_range("2021-12-21 22:00", periods=4, freq=STEP, tz="UTC")
    assert (poa_w_per_m2(AACHEN_SOUTH, night, np.full(4, 0.0)) == 0).all()


def test_pv_poa_needs_the_arrays_geometry():
    with pytest.raises(InputError, match="pv.array"):
        PvForecaster(PvParams(0.0, -0.008, 0.0), plane_of_array=True)


def test_pv_poa_regression_recovers_a_plane_of_array_plant():
    """A plant that truly follows POA is fitted far better on POA than on GHI."""
    idx = _index(10)
    hour = idx.hour + idx.minute / 60
    rng = np.random.default_rng(3)
    ghi = np.clip(350 * np.sin(np.pi * (hour - 7.5) / 9), 0, None) * rng.uniform(0.4, 1, len(idx))
    wx = pd.DataFrame({"ghi_w_per_m2": ghi, "t_amb_c": 3.0}, index=idx)
    p = pd.Series(-0.009 * poa_w_per_m2(AACHEN_SOUTH, idx, ghi), index=idx)
    params = PvParams(0.0, -0.008, 0.0, array=AACHEN_SOUTH)
    r2 = {poa: PvForecaster(params, plane_of_array=poa).reidentify(T0, p, wx).r2
          for poa in (False, True)}
    assert r2[True] > 0.99 and r2[True] > r2[False] + 0.02
