"""Band math of the flexibility envelope against a brute-force walk (DESIGN §5). Its speed is
measured by benchmarks/bench_flex_bands.py, never by a timed test."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prosumer_daemon.errors import InputError
from prosumer_daemon.flex.bands import (
    band,
    clamp_to_baseline,
    compute_bands,
    cumulative_kwh,
    duration_h,
    duration_steps,
    grid_form,
    interpolate_cumulative,
)

TOL = 1e-9


@st.composite
def envelopes(draw, constant_runs=False):
    """Random bounds around a random baseline, on a grid with mixed step lengths."""
    n = draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    dt = rng.choice([0.25, 0.5, 1.0], size=n) if rng.random() < 0.7 else rng.uniform(0.1, 2, n)
    if constant_runs:  # piecewise-constant baseline, as an MPC plan on coarse steps
        runs = np.repeat(rng.uniform(-3, 3, n), rng.integers(1, 4, n))[:n]
        p = runs
    else:
        p = rng.uniform(-3, 3, n)
    base = cumulative_kwh(p, dt)
    # monotone-ish bounds: drifting increments, occasionally negative
    up = base + np.concatenate([[0.0], np.abs(np.cumsum(rng.normal(0.5, 1.0, n)))])
    low = base - np.concatenate([[0.0], np.abs(np.cumsum(rng.normal(0.5, 1.0, n)))])
    if constant_runs:
        p_min = p - rng.uniform(0, 3, n)
        p_max = p + rng.uniform(0, 3, n)
    else:
        a, b = rng.uniform(-6, 6, n), rng.uniform(-6, 6, n)
        p_min, p_max = np.minimum(a, b), np.maximum(a, b)
    return dict(upper_kwh=up, lower_kwh=low, baseline_cum_kwh=base, p_min_kw=p_min,
                p_max_kw=p_max, dt_h=dt), p, rng


def brute_force_steps(env, i, p):
    """Walk forward from boundary i checking every constraint directly."""
    t = np.concatenate([[0.0], np.cumsum(env["dt_h"])])
    base, up, low = env["baseline_cum_kwh"], env["upper_kwh"], env["lower_kwh"]
    k = 0
    for m in range(1, len(env["dt_h"]) - i + 1):
        span = t[i + m] - t[i]
        e = base[i] + p * span
        ok_energy = low[i + m] - TOL * span <= e <= up[i + m] + TOL * span
        ok_power = env["p_min_kw"][i + m - 1] - TOL <= p <= env["p_max_kw"][i + m - 1] + TOL
        if not (ok_energy and ok_power):
            break
        k = m
    return k


@settings(max_examples=150, deadline=None)
@given(envelopes())
def test_bands_equal_brute_force(case):
    env, _, rng = case
    bands = compute_bands(**env)
    n = len(env["dt_h"])
    for i in range(n):
        row = bands.bands[i]
        near = rng.uniform(row[0][0] - 1, row[0][1] + 1, 40) if row else []
        for p in [*rng.uniform(-8, 8, 40), *near]:
            assert duration_steps(bands, i, p) == brute_force_steps(env, i, p), (i, p)
        if row:  # powers inside the band are feasible: the centre of the last band lasts
            lo, hi = row[-1]
            assert brute_force_steps(env, i, 0.5 * (lo + hi)) == len(row)


@settings(max_examples=100, deadline=None)
@given(envelopes())
def test_bands_shrink_and_stay_empty(case):
    env, _, _ = case
    bands = compute_bands(**env)
    n = len(env["dt_h"])
    assert len(bands.bands) == n
    for i, row in enumerate(bands.bands):
        assert len(row) <= n - i
        for j, (lo, hi) in enumerate(row):
            assert lo <= hi
            if j:
                assert lo >= row[j - 1][0] and hi <= row[j - 1][1]
        # beyond the listed bands every longer hold is empty (NaN in the dense form)
        assert np.all(np.isnan(bands.lo_kw[i, len(row):]))
        assert not np.any(np.isnan(bands.lo_kw[i, : len(row)]))


@settings(max_examples=100, deadline=None)
@given(envelopes(constant_runs=True))
def test_constant_baseline_lies_in_its_own_band(case):
    env, p, _ = case
    bands = compute_bands(**env)
    n = len(p)
    for i in range(n):
        run = 1
        while i + run < n and p[i + run] == p[i]:
            run += 1
        assert duration_steps(bands, i, p[i]) >= run
        lo, hi = band(bands, i, run)
        assert lo - TOL <= p[i] <= hi + TOL


@settings(max_examples=60, deadline=None)
@given(envelopes())
def test_grid_form_matches_duration_steps(case):
    env, _, _ = case
    bands = compute_bands(**env)
    levels = np.linspace(-7, 7, 15)
    grid = grid_form(bands, levels)
    assert grid.shape == (len(env["dt_h"]), len(levels))
    assert grid.dtype.kind == "i"
    for i in range(grid.shape[0]):
        for lvl, p in enumerate(levels):
            assert grid[i, lvl] == duration_steps(bands, i, p)


def test_duration_hours_on_unequal_steps():
    dt = np.array([0.25, 0.5, 1.0])
    base = np.zeros(4)
    env = dict(upper_kwh=[0, 1, 3, 10], lower_kwh=[0, -1, -3, -10], baseline_cum_kwh=base,
               p_min_kw=[-10] * 3, p_max_kw=[10] * 3, dt_h=dt)
    bands = compute_bands(**env)
    assert bands.bands[0][0] == pytest.approx((-4.0, 4.0))
    assert bands.bands[0][1] == pytest.approx((-4.0, 4.0))  # 3 kWh over 0.75 h
    assert duration_steps(bands, 0, 4.0) == 3 and duration_h(bands, 0, 4.0) == 1.75
    assert duration_steps(bands, 0, 4.5) == 0 and duration_h(bands, 0, 4.5) == 0.0
    assert duration_steps(bands, 1, 5.0) == 2 and duration_h(bands, 1, 5.0) == 1.5
    assert band(bands, 2, 1) == pytest.approx((-10.0, 10.0))  # the power limit binds


def test_empty_bands_are_omitted_and_baseline_outside_bounds_gives_nothing():
    # from boundary 1 the lower bound jumps above anything reachable within the power limit
    env = dict(upper_kwh=[0, 1, 20], lower_kwh=[0, 0, 19], baseline_cum_kwh=[0, 0.5, 1.0],
               p_min_kw=[-1, -1], p_max_kw=[2, 2], dt_h=[1.0, 1.0])
    bands = compute_bands(**env)
    assert len(bands.bands[0]) == 1 and bands.bands[1] == []
    assert duration_steps(bands, 1, 1.0) == 0
    assert band(bands, 1, 1) is None


def test_input_errors_name_the_array():
    env = dict(upper_kwh=[0, 1], lower_kwh=[0, -1], baseline_cum_kwh=[0, 0], p_min_kw=[-1],
               p_max_kw=[1], dt_h=[1.0])
    with pytest.raises(InputError, match="upper_kwh has 3 entries, expected 2"):
        compute_bands(**{**env, "upper_kwh": [0, 1, 2]})
    with pytest.raises(InputError, match=r"p_max_kw\[0\] = nan"):
        compute_bands(**{**env, "p_max_kw": [float("nan")]})
    with pytest.raises(InputError, match=r"dt_h\[0\] = 0.0 is not positive"):
        compute_bands(**{**env, "dt_h": [0.0]})
    with pytest.raises(InputError, match=r"lower_kwh\[0\] = -0.5 must be 0"):
        compute_bands(**{**env, "lower_kwh": [-0.5, -1]})
    bands = compute_bands(**env)
    with pytest.raises(InputError, match="start index i = 1"):
        duration_steps(bands, 1, 0.0)


def test_interpolation_onto_quarter_hours_is_exact():
    rng = np.random.default_rng(7)
    coarse_dt_h = np.array([0.25] * 4 + [0.5] * 12 + [1.0] * 17)
    assert coarse_dt_h.sum() == 24.0
    p_kw = rng.uniform(-4, 6, coarse_dt_h.size)
    coarse_t = np.concatenate([[0.0], np.cumsum(coarse_dt_h)])
    coarse_cum = cumulative_kwh(p_kw, coarse_dt_h)
    fine_t = np.arange(97) * 0.25
    # direct: each quarter hour carries the power of the coarse step containing it
    fine_p = np.repeat(p_kw, (coarse_dt_h / 0.25).astype(int))
    direct = cumulative_kwh(fine_p, np.full(96, 0.25))
    got = interpolate_cumulative(coarse_t, coarse_cum, fine_t)
    np.testing.assert_allclose(got, direct, rtol=0, atol=1e-12)
    with pytest.raises(InputError, match="leaves the coarse range"):
        interpolate_cumulative(coarse_t, coarse_cum, np.arange(98) * 0.25)


def test_clamp_reports_where_a_bound_crossed_the_baseline():
    base = np.array([0.0, 1.0, 2.0, 3.0])
    up = np.array([0.0, 2.0, 1.5, 3.0 - 1e-12])  # crosses at 2; rounding noise at 3
    low = np.array([0.0, 1.2, 1.0, 2.0])  # crosses at 1
    up2, low2, clamped, where = clamp_to_baseline(up, low, base)
    assert clamped and where == [1, 2]
    np.testing.assert_array_equal(up2, [0.0, 2.0, 2.0, 3.0])
    np.testing.assert_array_equal(low2, [0.0, 1.0, 1.0, 2.0])
    assert clamp_to_baseline(up2, low2, base)[2:] == (False, [])


def test_96_steps_give_a_band_per_start_and_duration():
    rng = np.random.default_rng(1)
    n = 96
    dt = np.full(n, 0.25)
    base = cumulative_kwh(rng.uniform(0, 3, n), dt)
    up = base + np.concatenate([[0.0], np.cumsum(rng.uniform(0, 2, n))])
    low = base - np.concatenate([[0.0], np.cumsum(rng.uniform(0, 1, n))])
    bands = compute_bands(up, low, base, np.full(n, -5.0), np.full(n, 11.0), dt)
    grid = grid_form(bands, np.arange(-6.0, 11.0))
    assert sum(len(r) for r in bands.bands) == n * (n + 1) // 2
    assert grid.shape == (n, 17) and grid.min() >= 0 and grid.max() <= n


def test_envelope_keeps_the_margins_back_and_never_passes_the_baseline():
    from dataclasses import replace as dreplace
    from datetime import UTC, datetime

    from prosumer_daemon.app import load_site
    from prosumer_daemon.flex.envelope import build_envelope
    from prosumer_daemon.optimization.envelope import EnvelopeProblems
    from prosumer_daemon.optimization.mpc import MpcController
    from prosumer_daemon.simulation.scenario import default_state, reference_forecasts

    site = load_site("config/site.example.yaml")
    t0 = datetime(2021, 11, 20, 14, 30, tzinfo=UTC)
    fc = reference_forecasts(site, t0)
    mpc = MpcController(site)
    plan = mpc.make_step(default_state(site, fc), fc)
    bounds = EnvelopeProblems(site, mpc.grid).bounds(mpc.last_inputs, plan)
    none = dreplace(site, flex=dreplace(site.flex, power_margin_kw=0.0, energy_margin_kwh=0.0,
                                        energy_margin_rel=0.0))
    raw = build_envelope(none, "s", plan, bounds, fc, 1)
    kept = build_envelope(site, "s", plan, bounds, fc, 1, energy_margin_rel=0.3)
    base = raw.committed_cum_kwh
    room_up, room_lo = raw.upper_kwh - base, base - raw.lower_kwh
    want_up = np.maximum(base + room_up * 0.7 - site.flex.energy_margin_kwh, base)
    want_up[0] = 0.0
    np.testing.assert_allclose(kept.upper_kwh, want_up, atol=1e-9)
    want_lo = np.minimum(base - room_lo * 0.7 + site.flex.energy_margin_kwh, base)
    want_lo[0] = 0.0
    np.testing.assert_allclose(kept.lower_kwh, want_lo, atol=1e-9)
    m = site.flex.power_margin_kw
    assert np.all(kept.p_max_kw <= np.maximum(raw.p_max_kw - m, raw.committed_kw) + 1e-9)
    assert np.all(kept.p_min_kw >= np.minimum(raw.p_min_kw + m, raw.committed_kw) - 1e-9)
    assert np.all(kept.lower_kwh <= base + 1e-9) and np.all(base <= kept.upper_kwh + 1e-9)
