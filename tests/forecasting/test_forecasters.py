"""Forecasters: no look-ahead, error growth, blends, fallbacks, PV re-identification."""

from datetime import UTC, datetime, timedelta

import numpy as np
import pandas as pd
import pytest

from prosumer_daemon.domain.params import PvParams
from prosumer_daemon.errors import InputError
from prosumer_daemon.forecasting.carbon import CarbonForecaster
from prosumer_daemon.forecasting.dhw import DhwForecaster
from prosumer_daemon.forecasting.load import LoadForecaster
from prosumer_daemon.forecasting.pv import PvForecaster
from prosumer_daemon.forecasting.weather import WeatherForecast, WeatherForecaster
from prosumer_daemon.simulation.reference_data import load_inputs

T0 = datetime(2021, 11, 15, 0, 0, tzinfo=UTC)
BETA = PvParams(beta0_kw=0.05, beta1_kw_per_w_m2=-0.008, beta2_kw_per_c=0.02)


def _index(start, days):
    return pd.date_range(start, periods=int(days * 96), freq="15min")


def _weather(start=T0 - timedelta(days=14), days=28):
    idx = _index(start, days)
    hour = idx.hour + idx.minute / 60
    ghi = np.clip(600 * np.sin(np.pi * (hour - 7) / 10), 0, None)
    t_amb = 5 + 4 * np.sin(2 * np.pi * (hour - 9) / 24)
    rng = np.random.default_rng(5)
    ghi = ghi * rng.uniform(0.3, 1.0, len(idx))  # clouds
    return pd.DataFrame({"ghi_w_per_m2": ghi, "t_amb_c": t_amb}, index=idx)


def _corrupt(data, t0):
    out = data.copy()
    out[out.index >= t0] = 1e6
    return out


def _pv_truth(wx, noise_kw=0.05, seed=1):
    rng = np.random.default_rng(seed)
    p = BETA.beta0_kw + BETA.beta1_kw_per_w_m2 * wx["ghi_w_per_m2"] + BETA.beta2_kw_per_c * wx[
        "t_amb_c"] + rng.normal(0, noise_kw, len(wx))
    return pd.Series(np.where(wx["ghi_w_per_m2"] > 0, np.minimum(p, 0), 0.0), index=wx.index)


# --------------------------------------------------------------------------- look-ahead leaks
def test_load_ignores_history_at_and_after_t0():
    s = pd.Series(np.random.default_rng(0).uniform(0.2, 2, 4 * 96), index=_index(T0 - timedelta(
        days=2), 4))
    f = LoadForecaster()
    assert np.array_equal(f.forecast(T0, s, 96), f.forecast(T0, _corrupt(s, T0), 96))
    assert np.array_equal(f.forecast(T0, s, 96), f.forecast(T0, s[s.index < T0], 96))


def test_dhw_ignores_history_at_and_after_t0():
    s = pd.Series(np.random.default_rng(0).uniform(0, 20, 16 * 96), index=_index(T0 - timedelta(
        days=8), 16))
    f = DhwForecaster()
    a, b = f.forecast(T0, s, 96), f.forecast(T0, _corrupt(s, T0), 96)
    assert np.array_equal(a.draw_l, b.draw_l) and a.source == b.source == "week_ago"
    short = s[s.index >= T0 - timedelta(days=2)]  # the daily-profile fallback path
    a, b = f.forecast(T0, short, 96), f.forecast(T0, _corrupt(short, T0), 96)
    assert np.array_equal(a.draw_l, b.draw_l) and a.source == "mean_daily_profile"


def test_pv_ignores_history_at_and_after_t0():
    wx = _weather()
    pv = _pv_truth(wx)
    t0 = T0 + timedelta(hours=11)
    fc = WeatherForecast(t0, t0, wx["t_amb_c"].to_numpy()[:96], wx["ghi_w_per_m2"].to_numpy()[:96])
    a = PvForecaster(BETA).forecast(t0, pv, wx, fc)
    b_fc = PvForecaster(BETA)
    b = b_fc.forecast(t0, _corrupt(pv, t0), _corrupt(wx, t0), fc)
    assert np.array_equal(a, b)
    assert b_fc.last_fit.accepted


def test_emulators_read_truth_only_on_the_horizon():
    wx = _weather()
    ci = pd.Series(np.linspace(100, 200, len(wx)), index=wx.index)
    t0 = T0 + timedelta(hours=5)
    end = t0 + timedelta(hours=24)
    outside = (wx.index < t0) | (wx.index >= end)
    wx_bad, ci_bad = wx.copy(), ci.copy()
    wx_bad[outside] = np.nan
    ci_bad[outside] = np.nan
    w = WeatherForecaster(seed=3)
    a, b = w.forecast(t0, wx, 96), w.forecast(t0, wx_bad, 96)
    assert np.array_equal(a.t_amb_c, b.t_amb_c) and np.array_equal(a.ghi_w_per_m2, b.ghi_w_per_m2)
    for mode in ("perfect", "noisy"):
        c = CarbonForecaster(mode, seed=3)
        assert np.array_equal(c.forecast(t0, ci, 96), c.forecast(t0, ci_bad, 96))
    with pytest.raises(InputError):
        w.forecast(t0, wx_bad, 97)


@pytest.mark.parametrize("t0", [T0 + timedelta(minutes=7), T0.replace(tzinfo=None)])
def test_off_grid_or_naive_t0_is_rejected(t0):
    wx = _weather()
    s = wx["t_amb_c"]
    fc = WeatherForecast(T0, T0, np.ones(4), np.ones(4))
    calls = [lambda: LoadForecaster().forecast(t0, s, 4),
             lambda: DhwForecaster().forecast(t0, s, 4),
             lambda: PvForecaster(BETA).forecast(t0, s, wx, fc),
             lambda: WeatherForecaster(0).forecast(t0, wx, 4),
             lambda: CarbonForecaster().forecast(t0, s, 4)]
    for call in calls:
        with pytest.raises(InputError):
            call()


def test_load_needs_a_day_of_history():
    s = pd.Series(1.0, index=_index(T0 - timedelta(hours=23), 1))
    with pytest.raises(InputError):
        LoadForecaster().forecast(T0, s, 8)


# ----------------------------------------------------------------------------------- weather
def _flat_truth(days=3):
    idx = _index(T0, days)
    return pd.DataFrame({"t_amb_c": 5.0, "ghi_w_per_m2": 500.0}, index=idx)


def test_weather_error_grows_with_lead_time():
    truth = _flat_truth()
    errs = np.array([WeatherForecaster(seed=s).forecast(T0, truth, 81).t_amb_c - 5.0
                     for s in range(300)])
    rel = np.array([np.log(WeatherForecaster(seed=s).forecast(T0, truth, 81).ghi_w_per_m2 / 500)
                    for s in range(300)])
    assert errs[:, 0].std() == 0.0
    for e in (errs, rel):
        ratio = e[:, 80].std() / e[:, 4].std()  # 20 h vs 1 h: sqrt(20) ≈ 4.5 expected
        assert 3.5 < ratio < 5.5


def test_weather_reproducible_and_fixed_between_issues():
    truth = _flat_truth()
    a = WeatherForecaster(seed=7).forecast(T0, truth, 96)
    b = WeatherForecaster(seed=7).forecast(T0, truth, 96)
    assert np.array_equal(a.t_amb_c, b.t_amb_c)
    assert not np.array_equal(a.t_amb_c, WeatherForecaster(seed=8).forecast(T0, truth, 96).t_amb_c)
    later = WeatherForecaster(seed=7).forecast(T0 + timedelta(hours=5), truth, 20)
    assert later.issue_utc == a.issue_utc == pd.Timestamp(T0)
    assert np.array_equal(later.t_amb_c, a.t_amb_c[20:40])
    assert np.array_equal(later.ghi_w_per_m2, a.ghi_w_per_m2[20:40])
    reissued = WeatherForecaster(seed=7).forecast(T0 + timedelta(hours=12), truth, 20)
    assert reissued.issue_utc == pd.Timestamp(T0 + timedelta(hours=12))
    assert not np.array_equal(reissued.t_amb_c, a.t_amb_c[48:68])


def test_weather_ghi_nonnegative_and_zero_at_night():
    wx = _weather()
    fc = WeatherForecaster(seed=1, sigma_ghi_rel_per_sqrt_h=0.5).forecast(T0, wx, 192)
    truth = wx.loc[wx.index >= T0, "ghi_w_per_m2"].to_numpy()[:192]
    assert np.all(fc.ghi_w_per_m2 >= 0)
    assert np.all(fc.ghi_w_per_m2[truth == 0] == 0) and np.any(truth == 0)


def test_carbon_perfect_and_noisy():
    ci = pd.Series(150.0, index=_index(T0, 2))
    assert np.array_equal(CarbonForecaster().forecast(T0, ci, 96), np.full(96, 150.0))
    noisy = np.array([CarbonForecaster("noisy", seed=s, issue_every_h=24).forecast(T0, ci, 96)
                      for s in range(200)])
    assert np.all(noisy >= 0)
    assert np.log(noisy[:, 90] / 150).std() > 3 * np.log(noisy[:, 4] / 150).std()
    again = CarbonForecaster("noisy", seed=0, issue_every_h=24).forecast(T0, ci, 96)
    assert np.array_equal(noisy[0], again)


# -------------------------------------------------------------------------------------- load
def test_load_blend_from_last_value_to_day_ago():
    idx = _index(T0 - timedelta(days=2), 2)
    s = pd.Series(np.arange(len(idx), dtype=float), index=idx)
    fc = LoadForecaster(tau_h=1.5).forecast(T0, s, 120)
    last = s.iloc[-1]
    day_ago = s[s.index >= T0 - timedelta(days=1)].to_numpy()
    assert fc[0] == last
    assert abs(fc[95] - day_ago[95]) < 1e-4 * last
    assert abs(fc[1] - last) < abs(fc[1] - day_ago[1])
    two_days = s.to_numpy()[96:120]  # beyond 24 h: the same slot two days back
    assert np.allclose(fc[96:120], two_days)


# --------------------------------------------------------------------------------------- dhw
def test_dhw_is_the_week_ago_series_with_flagged_fallbacks():
    idx = _index(T0 - timedelta(days=14), 14)
    s = pd.Series(np.random.default_rng(2).uniform(0, 30, len(idx)), index=idx)
    fc = DhwForecaster().forecast(T0, s, 96)
    week_ago = s[(s.index >= T0 - timedelta(days=7)) & (s.index < T0 - timedelta(days=6))]
    assert np.array_equal(fc.draw_l, week_ago.to_numpy())
    assert (fc.source, fc.n_fallback_steps) == ("week_ago", 0)
    short = s[s.index >= T0 - timedelta(days=3)]
    fb = DhwForecaster().forecast(T0, short, 96)
    slot_mean = np.mean([short.to_numpy()[d * 96 + 10] for d in range(3)])
    assert fb.source == "mean_daily_profile" and fb.n_fallback_steps == 96
    assert fb.draw_l[10] == pytest.approx(slot_mean)
    none = DhwForecaster().forecast(T0, s[s.index >= T0], 96)
    assert none.source == "zeros" and np.array_equal(none.draw_l, np.zeros(96))


# ---------------------------------------------------------------------------------------- pv
def test_pv_regression_recovers_known_beta():
    wx = _weather()
    f = PvForecaster(PvParams(0.0, -0.001, 0.0))
    fit = f.reidentify(T0, _pv_truth(wx), wx)
    assert fit.accepted and f.last_r2 > 0.95
    assert f.params.beta1_kw_per_w_m2 == pytest.approx(BETA.beta1_kw_per_w_m2, rel=0.02)
    assert f.params.beta0_kw == pytest.approx(BETA.beta0_kw, abs=0.03)
    assert f.params.beta2_kw_per_c == pytest.approx(BETA.beta2_kw_per_c, abs=0.01)


def test_pv_bad_fit_keeps_previous_beta():
    wx = _weather()
    junk = pd.Series(np.random.default_rng(9).uniform(-3, 0, len(wx)), index=wx.index)
    f = PvForecaster(BETA)
    fit = f.reidentify(T0, junk, wx)
    assert not fit.accepted and fit.r2 < 0.8 and f.params == BETA
    few = PvForecaster(BETA, min_samples=10_000)
    assert not few.reidentify(T0, _pv_truth(wx), wx).accepted and few.params == BETA


def test_pv_output_nonpositive_zero_at_night_and_persistence_at_lead_zero():
    wx = _weather()
    pv = _pv_truth(wx)
    t0 = pd.Timestamp(T0 + timedelta(hours=11))
    fut = wx[wx.index >= t0].iloc[:96]
    fc = WeatherForecast(t0, t0, fut["t_amb_c"].to_numpy(), fut["ghi_w_per_m2"].to_numpy())
    f = PvForecaster(BETA)
    p = f.forecast(t0, pv, wx, fc)
    assert np.all(p <= 0) and np.all(p[fc.ghi_w_per_m2 == 0] == 0)
    last = t0 - pd.Timedelta(minutes=15)
    assert p[0] == pytest.approx(pv[last] * fc.ghi_w_per_m2[0] / wx.loc[last, "ghi_w_per_m2"])
    reg = np.minimum(f.params.beta0_kw + f.params.beta1_kw_per_w_m2 * fc.ghi_w_per_m2
                     + f.params.beta2_kw_per_c * fc.t_amb_c, 0)
    assert np.allclose(p[12:], np.where(fc.ghi_w_per_m2 > 0, reg, 0)[12:])  # after 3 h


def test_pv_reidentifies_once_per_day():
    wx = _weather()
    pv = _pv_truth(wx)
    fc = WeatherForecast(T0, T0, np.full(4, 5.0), np.full(4, 100.0))
    f = PvForecaster(BETA)
    f.forecast(T0 + timedelta(hours=1), pv, wx, fc)
    first = f.last_fit
    f.forecast(T0 + timedelta(hours=2), pv, wx, fc)
    assert f.last_fit is first
    f.forecast(T0 + timedelta(days=1), pv, wx, fc)
    assert f.last_fit is not first


# ------------------------------------------------------------------------- reference data
def test_load_blend_on_reference_data():
    data = load_inputs(datetime(2021, 11, 1, tzinfo=UTC), datetime(2021, 11, 22, tzinfo=UTC))
    p = data["p_fix_kw"]
    n = 96
    f = LoadForecaster()
    err = {"blend": [], "persist_24h": [], "persist_15min": []}
    for t0 in pd.date_range("2021-11-02T00:00Z", "2021-11-20T23:00Z", freq="1h"):
        truth = p[(p.index >= t0)].to_numpy()[:n]
        hist = p[p.index < t0]
        err["blend"].append(f.forecast(t0, p, n) - truth)
        err["persist_24h"].append(hist.to_numpy()[-96:] - truth)
        err["persist_15min"].append(hist.iloc[-1] - truth)
    rmse = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    print("\nload forecast RMSE over 24 h, hourly t0 2021-11-02..20 (kW): "
          + ", ".join(f"{k} {v:.4f}" for k, v in rmse.items()))
    assert rmse["blend"] <= 1.2 * min(rmse["persist_24h"], rmse["persist_15min"])
