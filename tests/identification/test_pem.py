"""Prediction-error identification: synthetic recovery, robustness to outliers, a measured home."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from prosumer_daemon.domain.params import BandSchedule, RoomParams
from prosumer_daemon.identification import (
    fit_scalar_affine,
    identify_room,
    identify_tank,
    k_step_errors,
)
from prosumer_daemon.identification.pem import rmse_summary, valid_starts
from prosumer_daemon.models.assets import room_step

DATA = Path(__file__).parent / "data" / "leprince_blg_2_nov2021.csv"
TRUE = {"a": 0.97, "phi_sh_kw": 0.05, "t_amb_c": 0.02, "ghi_w_per_m2": 2e-4, "c": 0.1}


def _excitation(n: int, seed: int) -> dict[str, np.ndarray]:
    """PRBS heating (0 / 6 kW, random dwell 2–12 steps), drifting ambient, cloudy irradiance."""
    rng = np.random.default_rng(seed)
    phi = np.zeros(n)
    i, on = 0, 0
    while i < n:
        dwell = int(rng.integers(2, 13))
        phi[i:i + dwell] = 6.0 * on
        on, i = 1 - on, i + dwell
    day = np.arange(n) / 96
    amb = 5 + 4 * np.sin(2 * np.pi * (day - 0.3)) + np.cumsum(rng.normal(0, 0.1, n))
    ghi = np.clip(np.sin(2 * np.pi * (day - 0.25)), 0, None) * 600 * rng.uniform(0.3, 1, n)
    return {"phi_sh_kw": phi, "t_amb_c": amb, "ghi_w_per_m2": ghi}


def _room(n: int = 1344, seed: int = 0) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Two weeks simulated with the project's own room model (room_step, eqn:sh_model)."""
    u = _excitation(n, seed)
    room = RoomParams(name="r", a=TRUE["a"], b_k_per_kw=TRUE["phi_sh_kw"], e_amb=TRUE["t_amb_c"],
                      e_irr_k_per_w_m2=TRUE["ghi_w_per_m2"], c_k=TRUE["c"],
                      band=BandSchedule(20.0, 23.0))
    y = np.empty(n)
    y[0] = 20.0
    for k in range(n - 1):
        y[k + 1] = room_step(room, y[k], u["phi_sh_kw"][k], u["t_amb_c"][k], u["ghi_w_per_m2"][k])
    return y, u


def _rel_err(coef: dict[str, float]) -> dict[str, float]:
    return {k: abs(coef[k] - v) / abs(v) for k, v in TRUE.items()}


@pytest.mark.parametrize("criterion", ["k_step", "all_horizons"])
def test_recovers_noise_free_parameters_from_a_poor_start(criterion):
    y, u = _room()
    x0 = {"a": 0.9, "phi_sh_kw": 0.01, "t_amb_c": 0.05, "ghi_w_per_m2": 0.0, "c": 1.0}
    fit = fit_scalar_affine(y, u, k_steps=96, x0=x0, criterion=criterion)
    assert fit.success, fit.message
    assert max(_rel_err(fit.coefficients).values()) < 1e-4
    assert fit.rmse_k_step < 1e-6 and fit.rmse_mean_1_to_k < 1e-6
    assert fit.n_windows == y.size - 96


def test_nan_windows_are_skipped():
    y, u = _room()
    y = y.copy()
    y[500] = np.nan
    u["t_amb_c"] = u["t_amb_c"].copy()
    u["t_amb_c"][900] = np.nan
    starts = valid_starts(y, np.vstack(list(u.values())), 96)
    assert not np.any((starts <= 500) & (starts + 96 >= 500))  # y[s..s+k] must be finite
    assert not np.any((starts <= 900) & (starts + 96 > 900))  # u[s..s+k-1] must be finite
    fit = fit_scalar_affine(y, u, k_steps=96)
    assert fit.n_windows == starts.size < y.size - 96
    assert max(_rel_err(fit.coefficients).values()) < 1e-4


def test_huber_fit_is_robust_to_noise_and_outliers_and_beats_least_squares():
    y, u = _room()
    rng = np.random.default_rng(1)
    y_meas = y + rng.normal(0, 0.05, y.size)  # 0.05 K sensor noise
    y_meas[rng.choice(y.size, 20, replace=False)] += 4.0  # 20 one-sided +4 K spikes
    huber = fit_scalar_affine(y_meas, u, delta=0.2)
    plain = fit_scalar_affine(y_meas, u, delta=None)
    err = _rel_err(huber.coefficients)
    assert abs(huber.coefficients["a"] - TRUE["a"]) < 1e-3
    assert max(err.values()) < 0.05, err  # every coefficient within 5 %
    # judged on the clean trajectory: the Huber model predicts 24 h ahead far better
    rmse_h = rmse_summary(k_step_errors(y, u, huber.coefficients, 96))[0]
    rmse_ls = rmse_summary(k_step_errors(y, u, plain.coefficients, 96))[0]
    assert rmse_h < 0.02
    assert rmse_h < 0.5 * rmse_ls, (rmse_h, rmse_ls)


def test_identify_tank_maps_roles_onto_dhw_coefficients():
    rng = np.random.default_rng(3)
    n = 1000
    phi = 6.0 * (rng.random(n) < 0.3)
    draw = rng.exponential(5.0, n) * (rng.random(n) < 0.2)
    amb = 15 + rng.normal(0, 1, n)
    y = np.empty(n)
    y[0] = 50.0
    for k in range(n - 1):
        y[k + 1] = 0.995 * y[k] + 0.4 * phi[k] - 0.05 * draw[k] + 0.004 * amb[k] + 0.1
    idx = pd.date_range("2021-11-01", periods=n, freq="15min", tz="UTC")
    hist = pd.DataFrame({"T": y, "q": phi, "m": draw, "amb": amb}, index=idx)
    hist = hist.drop(idx[400])  # a missing row becomes a NaN (skipped) window
    coef, fit = identify_tank(hist, {"t_dhw_c": "T", "phi_dhw_kw": "q", "draw_l": "m",
                                     "t_amb_c": "amb"}, k_steps=48)
    want = {"a": 0.995, "b_k_per_kw": 0.4, "e_k_per_l": -0.05, "e_amb": 0.004, "c_k": 0.1}
    assert coef.keys() == want.keys()
    for key, value in want.items():
        assert coef[key] == pytest.approx(value, rel=1e-4), key
    assert fit.n_windows == n - 48 - 49


def test_mapping_errors_are_reported():
    hist = pd.DataFrame({"T": [20.0] * 10, "phi": [0.0] * 10})
    with pytest.raises(ValueError, match="required roles"):
        identify_room(hist, {"t_room_c": "T", "phi_sh_kw": "phi"}, "r")
    with pytest.raises(ValueError, match="lacks columns"):
        identify_room(hist, {"t_room_c": "T", "phi_sh_kw": "phi", "t_amb_c": "Ta"}, "r")


# Measured on this fixture (Huber δ = 0.2 K, k = 96, paper's k-step criterion):
# fit (3 weeks) RMSE 0.44 K at 24 h; validation (4th week) 0.52 K at 24 h, 0.12 K at 15 min;
# naive "temperature stays constant" over 24 h on the validation week: 0.71 K.
VALIDATION_RMSE_BOUND_K = 0.65


def test_measured_home_24h_ahead_validation():
    d = pd.read_csv(DATA, comment="#")
    d.index = pd.to_datetime(d.pop("t"), utc=True)
    d["ghi_w_per_m2"] = d["Ps"] * 1000.0  # kW/m² → W/m²
    fit_df, val = d[:"2021-11-21 23:45"], d["2021-11-22":]
    # Thm is a heating signal (≈ supply temperature, °C): b is then K per °C of it, not per kW
    mapping = {"t_room_c": "yTi", "phi_sh_kw": "Thm", "t_amb_c": "Ta",
               "ghi_w_per_m2": "ghi_w_per_m2"}
    coef, fit = identify_room(fit_df, mapping, "blg_2", k_steps=96, delta=0.2)
    assert fit.success and 0 < coef["a"] < 1 and coef["b_k_per_kw"] > 0
    inputs = {"phi_sh_kw": val["Thm"].to_numpy(), "t_amb_c": val["Ta"].to_numpy(),
              "ghi_w_per_m2": val["ghi_w_per_m2"].to_numpy()}
    theta = {"a": coef["a"], "phi_sh_kw": coef["b_k_per_kw"], "t_amb_c": coef["e_amb"],
             "ghi_w_per_m2": coef["e_irr_k_per_w_m2"], "c": coef["c_k"]}
    y_val = val["yTi"].to_numpy()
    rmse_96, rmse_mean, _ = rmse_summary(k_step_errors(y_val, inputs, theta, 96))
    rmse_1 = rmse_summary(k_step_errors(y_val, inputs, theta, 1))[0]
    naive_96 = float(np.sqrt(np.mean((y_val[96:] - y_val[:-96]) ** 2)))
    print(f"\nblg_2 fit: k96 {fit.rmse_k_step:.3f} K, mean 1..96 {fit.rmse_mean_1_to_k:.3f} K, "
          f"k1 {fit.rmse_1_step:.3f} K; validation: k96 {rmse_96:.3f} K, mean 1..96 "
          f"{rmse_mean:.3f} K, k1 {rmse_1:.3f} K; naive k96 {naive_96:.3f} K")
    assert rmse_96 <= VALIDATION_RMSE_BOUND_K
    assert rmse_96 < 0.85 * naive_96
