"""Prediction-error identification of scalar affine thermal models (paper §sec:model_struct).

Pure numerics (numpy/scipy), no IO. Fits

    y[t+1] = a·y[t] + Σ_j b_j·u_j[t] + c                                  (eqn:system_model)

by minimising J = (1/N) Σ L_δ(ŷ − y) (eqn:model_id) over *k-step-ahead* predictions
(eqn:model_assumed): every prediction window starts from a measured y[s] and is simulated with
the measured inputs u[s..s+k−1]; the default horizon is 24 h = 96 base steps of 15 min.

This is what turns a measured history (room or tank temperature, thermal power or a heating
signal, ambient temperature, irradiance, draws) into the coefficients of
``prosumer_daemon.domain.params.RoomParams`` / ``DhwParams``; see
``prosumer_daemon.identification.thermal`` for the column mapping.

Criterion (``criterion``):

* ``"k_step"`` (default, the paper's eqn:model_assumed literally): one error per window, the
  prediction at horizon k;
* ``"all_horizons"``: every horizon 1..k of every window (a multi-step simulation error).

Windows with a NaN in y[s..s+k] or in any input u[s..s+k−1] are skipped. The Huber loss is
scipy's ``least_squares(loss="huber", f_scale=δ)``; its cost equals Σ L_δ with
L_δ(r) = r²/2 for |r| ≤ δ and δ(|r| − δ/2) otherwise. ``delta=None`` gives plain least squares.
The start is the one-step least-squares (ARX) estimate with a clipped into (0, 1).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

A_BOUNDS = (1e-6, 1.0 - 1e-9)  # 0 < a < 1: a stable, non-oscillating first-order model


@dataclass(frozen=True)
class FitResult:
    """Outcome of a fit. ``coefficients``: ``"a"``, one entry per input name, ``"c"``.

    RMSEs are in the unit of y (K for temperatures) over the windows used:
    ``rmse_k_step``: errors at horizon k; ``rmse_mean_1_to_k``: all horizons 1..k pooled;
    ``rmse_1_step``: horizon 1. ``cost``: J = mean Huber loss of the fitted criterion.
    """

    coefficients: dict[str, float]
    k_steps: int
    rmse_k_step: float
    rmse_mean_1_to_k: float
    rmse_1_step: float
    n_windows: int
    cost: float
    success: bool
    message: str


def _as_arrays(y, inputs: Mapping[str, np.ndarray]) -> tuple[np.ndarray, list[str], np.ndarray]:
    y = np.asarray(y, dtype=float).ravel()
    names = list(inputs)
    u = np.empty((len(names), y.size))
    for i, n in enumerate(names):
        col = np.asarray(inputs[n], dtype=float).ravel()
        if col.size != y.size:
            raise ValueError(f"input {n!r} has {col.size} samples, y has {y.size}")
        u[i] = col
    return y, names, u


def valid_starts(y: np.ndarray, u: np.ndarray, k_steps: int, stride: int = 1) -> np.ndarray:
    """Start indices s (every ``stride``-th) whose window y[s..s+k], u[:, s..s+k−1] is finite."""
    n = y.size
    if n <= k_steps:
        return np.empty(0, dtype=int)
    bad_y = np.concatenate([[0], np.cumsum(~np.isfinite(y))])
    bad_u = np.concatenate([[0], np.cumsum(~np.all(np.isfinite(u), axis=0))])
    s = np.arange(0, n - k_steps)
    ok = (bad_y[s + k_steps + 1] - bad_y[s] == 0) & (bad_u[s + k_steps] - bad_u[s] == 0)
    s = s[ok]
    return s[(s % stride) == 0] if stride > 1 else s


def _simulate(theta: np.ndarray, y: np.ndarray, u: np.ndarray, starts: np.ndarray, k_steps: int,
              with_jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Predictions ŷ[h−1, w] for horizons h = 1..k of windows w, and ∂ŷ/∂θ (k, W, p)."""
    a, b, c = theta[0], theta[1:-1], theta[-1]
    w = starts.size
    pred = np.empty((k_steps, w))
    jac = np.empty((k_steps, w, theta.size)) if with_jac else None
    yh = y[starts].copy()
    dy = np.zeros((w, theta.size))
    for h in range(k_steps):
        ut = u[:, starts + h]  # (m, W)
        if with_jac:
            dy = a * dy
            dy[:, 0] += yh
            dy[:, 1:-1] += ut.T
            dy[:, -1] += 1.0
            jac[h] = dy
        yh = a * yh + b @ ut + c
        pred[h] = yh
    return pred, jac


def _targets(y: np.ndarray, starts: np.ndarray, k_steps: int) -> np.ndarray:
    return y[starts[None, :] + np.arange(1, k_steps + 1)[:, None]]


def k_step_errors(y, inputs: Mapping[str, np.ndarray], coefficients: Mapping[str, float],
                  k_steps: int = 96, stride: int = 1) -> np.ndarray:
    """Prediction errors ŷ − y, shape (k, windows): row h−1 is horizon h. For validation."""
    y, names, u = _as_arrays(y, inputs)
    theta = np.array([coefficients["a"], *[coefficients[n] for n in names], coefficients["c"]])
    starts = valid_starts(y, u, k_steps, stride)
    pred, _ = _simulate(theta, y, u, starts, k_steps, with_jac=False)
    return pred - _targets(y, starts, k_steps)


def rmse_summary(errors: np.ndarray) -> tuple[float, float, float]:
    """(RMSE at horizon k, RMSE over horizons 1..k pooled, RMSE at horizon 1) of ``errors``."""
    if errors.size == 0:
        return float("nan"), float("nan"), float("nan")
    return (float(np.sqrt(np.mean(errors[-1] ** 2))), float(np.sqrt(np.mean(errors ** 2))),
            float(np.sqrt(np.mean(errors[0] ** 2))))


def arx_one_step(y, inputs: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Ordinary least squares of y[t+1] on (y[t], u[t], 1) over finite rows (no clipping)."""
    y, names, u = _as_arrays(y, inputs)
    x = np.column_stack([y[:-1], u[:, :-1].T, np.ones(y.size - 1)])
    t = y[1:]
    ok = np.isfinite(t) & np.all(np.isfinite(x), axis=1)
    if ok.sum() < x.shape[1]:
        raise ValueError("too few finite samples for the one-step estimate")
    theta, *_ = np.linalg.lstsq(x[ok], t[ok], rcond=None)
    return dict(zip(["a", *names, "c"], map(float, theta), strict=True))


def fit_scalar_affine(
    y,
    inputs: Mapping[str, np.ndarray],
    k_steps: int = 96,
    delta: float | None = 0.5,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    x0: Mapping[str, float] | None = None,
    stride: int = 1,
    criterion: str = "k_step",
    max_nfev: int = 200,
) -> FitResult:
    """Fit y[t+1] = a·y[t] + Σ_j b_j·u_j[t] + c by k-step-ahead prediction error.

    ``y``: measured output (e.g. °C), one sample per base step; ``inputs``: name → array of the
    same length (names become coefficient keys); ``k_steps``: prediction horizon in steps;
    ``delta``: Huber threshold in the unit of y (None: plain least squares); ``bounds``: name →
    (lo, hi), ``"a"`` always within (0, 1); ``x0``: start (default: the one-step ARX estimate);
    ``stride``: use every stride-th valid start; ``criterion``: ``"k_step"`` or
    ``"all_horizons"`` (module docstring).
    """
    if criterion not in ("k_step", "all_horizons"):
        raise ValueError(f"criterion must be 'k_step' or 'all_horizons', got {criterion!r}")
    if k_steps < 1:
        raise ValueError("k_steps must be >= 1")
    y, names, u = _as_arrays(y, inputs)
    keys = ["a", *names, "c"]
    starts = valid_starts(y, u, k_steps, stride)
    if starts.size < len(keys):
        raise ValueError(f"only {starts.size} complete {k_steps}-step windows in the history")

    lo = np.full(len(keys), -np.inf)
    hi = np.full(len(keys), np.inf)
    lo[0], hi[0] = A_BOUNDS
    for name, (lb, ub) in (bounds or {}).items():
        i = keys.index(name)
        lo[i], hi[i] = max(lo[i], lb), min(hi[i], ub)
    start = dict(x0) if x0 is not None else arx_one_step(y, inputs)
    theta0 = np.array([start.get(kk, 0.0) for kk in keys], dtype=float)
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    theta0 = np.clip(theta0, lo + 1e-3 * span, hi - 1e-3 * span)
    theta0[0] = np.clip(theta0[0], 0.01, 0.9999)

    targets = _targets(y, starts, k_steps)
    sel = slice(None) if criterion == "all_horizons" else slice(k_steps - 1, k_steps)

    def resid(theta):
        pred, _ = _simulate(theta, y, u, starts, k_steps, with_jac=False)
        return (pred[sel] - targets[sel]).ravel()

    def jac(theta):
        _, jm = _simulate(theta, y, u, starts, k_steps, with_jac=True)
        return jm[sel].reshape(-1, theta.size)

    loss = "linear" if delta is None else "huber"
    sol = least_squares(resid, theta0, jac=jac, bounds=(lo, hi), loss=loss,
                        f_scale=1.0 if delta is None else float(delta), x_scale="jac",
                        method="trf", max_nfev=max_nfev)
    coefficients = dict(zip(keys, map(float, sol.x), strict=True))
    pred, _ = _simulate(sol.x, y, u, starts, k_steps, with_jac=False)
    errors = pred - targets
    rk, rmean, r1 = rmse_summary(errors)
    return FitResult(coefficients=coefficients, k_steps=k_steps, rmse_k_step=rk,
                     rmse_mean_1_to_k=rmean, rmse_1_step=r1, n_windows=int(starts.size),
                     cost=float(sol.cost) / max(sol.fun.size, 1), success=bool(sol.success),
                     message=str(sol.message))
