"""Exact constant-power bands of the flexibility envelope (pure numpy; DESIGN §5).

All arrays live on one grid of ``N`` steps (the DSO's 15-min grid; steps may have different
lengths ``dt_h``). Cumulative energies ``upper_kwh``, ``lower_kwh`` and ``baseline_cum_kwh`` [kWh]
are given at the ``N + 1`` step boundaries and start at 0 at t₀; the power limits ``p_min_kw``,
``p_max_kw`` [kW] are per step (``N``).

Before a start boundary ``i`` the building follows its plan, so a request holding the constant
aggregate power ``P`` [kW] for ``j + 1`` steps is feasible for the envelope iff for every
``m = 1 … j + 1``::

    lower[i+m] ≤ B[i] + P·(t[i+m] − t[i]) ≤ upper[i+m]   and   p_min[i+m−1] ≤ P ≤ p_max[i+m−1]

Each condition is an interval in ``P``, so the feasible powers form the band
``[lo_ij, hi_ij]`` (``lo`` = running maximum, ``hi`` = running minimum over ``m``), which shrinks
with ``j``; once empty it stays empty. ``f(τ_i, P)`` is the largest ``k`` with ``P`` in band
``[i][k−1]`` — exact with two numbers per (start, length), no power grid needed.

Representation: ``Bands.bands[i]`` lists the non-empty bands for start ``i`` in order of ``j`` and
ends at the last non-empty one (an empty list: no constant power is feasible even for one step).
A band is *empty* when ``lo > hi + tol_kw``; a band with ``hi < lo ≤ hi + tol_kw`` (rounding) is
collapsed to the point ``(lo + hi) / 2`` so that every reported band has ``lo ≤ hi``. The dense
arrays ``Bands.lo_kw`` / ``Bands.hi_kw`` (shape ``(N, N)``, column ``j`` = hold ``j + 1`` steps)
hold NaN where a band is empty or would run past the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from prosumer_daemon.errors import InputError

TOL_KW = 1e-9
"""Default tolerance [kW] for emptiness of a band and for membership of a power in a band."""

_ZERO_TOL_KWH = 1e-9


@dataclass(frozen=True)
class Bands:
    """Constant-power bands for every start boundary and hold length.

    ``bands[i][j] = (lo_kw, hi_kw)``: the powers [kW] feasible from boundary ``i`` for ``j + 1``
    steps. ``dt_h`` [h] are the step lengths, ``t_h`` [h] the ``N + 1`` boundaries from t₀.
    ``lo_kw``/``hi_kw`` are the same bands as dense ``(N, N)`` arrays, NaN where empty.
    """

    bands: list[list[tuple[float, float]]]
    dt_h: tuple[float, ...]
    t_h: tuple[float, ...]
    lo_kw: np.ndarray = field(repr=False, compare=False)
    hi_kw: np.ndarray = field(repr=False, compare=False)

    @property
    def n_steps(self) -> int:
        return len(self.dt_h)

    @classmethod
    def from_lists(cls, bands: list[list[tuple[float, float]]], dt_h) -> Bands:
        """Rebuild from the message form ``bands[i][j] = [lo_kw, hi_kw]`` and step lengths [h]."""
        dt = _vector("dt_h", dt_h)
        n = dt.size
        if len(bands) != n:
            raise InputError(f"bands has {len(bands)} rows, expected one per step ({n})")
        lo = np.full((n, n), np.nan)
        hi = np.full((n, n), np.nan)
        rows: list[list[tuple[float, float]]] = []
        for i, row in enumerate(bands):
            if len(row) > n - i:
                raise InputError(f"bands[{i}] has {len(row)} entries, at most {n - i} fit")
            if row:
                arr = np.asarray(row, dtype=float).reshape(len(row), 2)
                lo[i, : len(row)] = arr[:, 0]
                hi[i, : len(row)] = arr[:, 1]
            rows.append([(float(a), float(b)) for a, b in row])
        t = np.concatenate([[0.0], np.cumsum(dt)])
        return cls(rows, tuple(dt.tolist()), tuple(t.tolist()), lo, hi)


def cumulative_kwh(p_kw, dt_h) -> np.ndarray:
    """Cumulative energy [kWh] at the ``N + 1`` boundaries of per-step powers ``p_kw`` [kW]."""
    p = _vector("p_kw", p_kw)
    dt = _vector("dt_h", dt_h, n=p.size)
    return np.concatenate([[0.0], np.cumsum(p * dt)])


def compute_bands(
    upper_kwh,
    lower_kwh,
    baseline_cum_kwh,
    p_min_kw,
    p_max_kw,
    dt_h,
    *,
    tol_kw: float = TOL_KW,
) -> Bands:
    """Every exact constant-power band ``[lo, hi]`` [kW] for start ``i`` held ``j + 1`` steps.

    ``upper_kwh``, ``lower_kwh``, ``baseline_cum_kwh``: cumulative energies [kWh] at the N + 1
    boundaries, first entry 0. ``p_min_kw``, ``p_max_kw``: per-step power limits [kW] (N).
    ``dt_h``: step lengths [h] (N, > 0). Raises ``InputError`` on inconsistent input.
    """
    dt = _vector("dt_h", dt_h)
    n = dt.size
    if n == 0:
        raise InputError("dt_h is empty: the envelope needs at least one step")
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        raise InputError(f"dt_h[{k}] = {dt[k]} is not positive")
    up = _vector("upper_kwh", upper_kwh, n=n + 1)
    low = _vector("lower_kwh", lower_kwh, n=n + 1)
    base = _vector("baseline_cum_kwh", baseline_cum_kwh, n=n + 1)
    pmin = _vector("p_min_kw", p_min_kw, n=n)
    pmax = _vector("p_max_kw", p_max_kw, n=n)
    for name, arr in (("upper_kwh", up), ("lower_kwh", low), ("baseline_cum_kwh", base)):
        if abs(arr[0]) > _ZERO_TOL_KWH:
            raise InputError(f"{name}[0] = {arr[0]} must be 0 (cumulative energy from t0)")

    t = np.concatenate([[0.0], np.cumsum(dt)])
    i = np.arange(n)[:, None]  # start boundary
    m = np.arange(1, n + 1)[None, :]  # steps held (m = j + 1)
    end = i + m  # end boundary
    valid = end <= n
    end_c = np.minimum(end, n)
    span_h = np.where(valid, t[end_c] - t[i], 1.0)
    lo_e = (low[end_c] - base[i]) / span_h
    hi_e = (up[end_c] - base[i]) / span_h
    step = end_c - 1
    lo = np.where(valid, np.maximum(lo_e, pmin[step]), np.inf)
    hi = np.where(valid, np.minimum(hi_e, pmax[step]), -np.inf)
    lo = np.maximum.accumulate(lo, axis=1)
    hi = np.minimum.accumulate(hi, axis=1)

    empty = lo > hi + tol_kw  # monotone along each row: lo rises, hi falls
    crossed = (lo > hi) & ~empty
    with np.errstate(invalid="ignore"):  # inf + -inf past the horizon; masked below
        mid = 0.5 * (lo + hi)
    lo = np.where(crossed, mid, lo)
    hi = np.where(crossed, mid, hi)
    lo[empty] = np.nan
    hi[empty] = np.nan

    lengths = (~empty).sum(axis=1)
    lo_list = lo.tolist()
    hi_list = hi.tolist()
    rows = [
        list(zip(lo_list[r][: lengths[r]], hi_list[r][: lengths[r]], strict=True))
        for r in range(n)
    ]
    return Bands(rows, tuple(dt.tolist()), tuple(t.tolist()), lo, hi)


def band(bands: Bands, i: int, n_steps: int) -> tuple[float, float] | None:
    """The band [kW] for a start at boundary ``i`` held ``n_steps`` steps; None when empty."""
    _check_start(bands, i)
    if n_steps < 1:
        raise InputError(f"n_steps = {n_steps} must be at least 1")
    row = bands.bands[i]
    return row[n_steps - 1] if n_steps <= len(row) else None


def duration_steps(bands: Bands, i: int, p_kw: float, *, tol_kw: float = TOL_KW) -> int:
    """``f(τ_i, P)`` in steps: the largest ``k`` with ``p_kw`` in band ``[i][k−1]``; 0 if none."""
    _check_start(bands, i)
    p = float(p_kw)
    if not np.isfinite(p):
        raise InputError(f"p_kw = {p_kw!r} is not a finite number")
    row = bands.bands[i]
    if not row:
        return 0
    arr = np.asarray(row, dtype=float)
    inside = (arr[:, 0] - tol_kw <= p) & (p <= arr[:, 1] + tol_kw)
    return int(np.logical_and.accumulate(inside).sum())


def duration_h(bands: Bands, i: int, p_kw: float, *, tol_kw: float = TOL_KW) -> float:
    """``f(τ_i, P)`` in hours [h] (the steps of :func:`duration_steps` summed)."""
    k = duration_steps(bands, i, p_kw, tol_kw=tol_kw)
    return bands.t_h[i + k] - bands.t_h[i]


def grid_form(bands: Bands, power_levels_kw, *, tol_kw: float = TOL_KW) -> np.ndarray:
    """Classic grid form: ``out[i, l]`` = ``f(τ_i, power_levels_kw[l])`` in steps (int)."""
    levels = _vector("power_levels_kw", power_levels_kw)
    lo = bands.lo_kw[:, :, None]
    hi = bands.hi_kw[:, :, None]
    with np.errstate(invalid="ignore"):
        inside = (lo - tol_kw <= levels) & (levels <= hi + tol_kw)  # NaN compares False
    return np.logical_and.accumulate(inside, axis=1).sum(axis=1).astype(int)


def interpolate_cumulative(boundary_h_coarse, cum_coarse, boundary_h_fine) -> np.ndarray:
    """Cumulative energy [kWh] at fine boundaries [h] from its values at coarse boundaries [h].

    Power is constant within a coarse step, so cumulative energy is piecewise linear between
    coarse boundaries and linear interpolation gives its exact value at any fine boundary. (The
    fine steps then have constant power too iff every coarse boundary is also a fine one, as on
    the default grid.) Fine boundaries must lie within the coarse range.
    """
    tc = _vector("boundary_h_coarse", boundary_h_coarse)
    ec = _vector("cum_coarse", cum_coarse, n=tc.size)
    tf = _vector("boundary_h_fine", boundary_h_fine)
    for name, arr in (("boundary_h_coarse", tc), ("boundary_h_fine", tf)):
        if arr.size < 1 or np.any(np.diff(arr) <= 0):
            raise InputError(f"{name} must be non-empty and strictly increasing")
    eps = 1e-9 * max(1.0, abs(tc[-1]))
    if tf[0] < tc[0] - eps or tf[-1] > tc[-1] + eps:
        raise InputError(
            f"boundary_h_fine [{tf[0]}, {tf[-1]}] h leaves the coarse range [{tc[0]}, {tc[-1]}] h"
        )
    return np.interp(tf, tc, ec)


def clamp_to_baseline(
    upper_kwh, lower_kwh, baseline_cum_kwh, *, tol_kwh: float = 1e-9
) -> tuple[np.ndarray, np.ndarray, bool, list[int]]:
    """Clamp bounds [kWh] that cross the baseline's cumulative energy [kWh] to it (DESIGN §5).

    Returns ``(upper, lower, clamped, where)``: ``upper = max(upper, B)``, ``lower = min(lower,
    B)``; ``where`` lists the boundaries where a bound crossed by more than ``tol_kwh`` (rounding
    noise below it is clamped silently), ``clamped = bool(where)``.
    """
    up = _vector("upper_kwh", upper_kwh)
    low = _vector("lower_kwh", lower_kwh, n=up.size)
    base = _vector("baseline_cum_kwh", baseline_cum_kwh, n=up.size)
    crossed = (up < base - tol_kwh) | (low > base + tol_kwh)
    where = np.flatnonzero(crossed).tolist()
    return np.maximum(up, base), np.minimum(low, base), bool(where), where


def _vector(name: str, values, n: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"{name} is not a numeric array: {err}") from err
    if arr.ndim != 1:
        raise InputError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if n is not None and arr.size != n:
        raise InputError(f"{name} has {arr.size} entries, expected {n}")
    if not np.all(np.isfinite(arr)):
        k = int(np.argmax(~np.isfinite(arr)))
        raise InputError(f"{name}[{k}] = {arr[k]} is not finite")
    return arr


def _check_start(bands: Bands, i: int) -> None:
    if not 0 <= i < bands.n_steps:
        raise InputError(f"start index i = {i} is outside 0..{bands.n_steps - 1}")
