"""Envelope soundness at plan level (issue 11, item 5): on several starts of the shipped scenario,
requests on the envelope's edge — a band's edge power held exactly f(τ, P) — must be physically
feasible: the verification solve holds each within the site's plan tolerance with every SOC in
[0, 100] %. (Whether the acceptance policy then takes it — no more comfort lost than its
allowance — is the policy's call: a request at the power limit can need every heat pump at full
power, and a plan may pre-cool a room for it; such requests are answered LOCAL_CONSTRAINT, not
accepted and missed.) Without the margins and the battery reserve some edge requests are not
feasible: the test can fail. (Delivery on the twin, with the realistic inverter, is measured by
``benchmarks/dso_experiment.py --boundary``.)"""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from prosumer_daemon.app import load_site
from prosumer_daemon.errors import SolveError
from prosumer_daemon.flex.agent import FlexAgent
from prosumer_daemon.flex.bands import duration_steps
from prosumer_daemon.optimization.mpc import MpcController, TrackingWindow
from prosumer_daemon.simulation.scenario import default_state, reference_forecasts

STARTS = [datetime(2021, 11, 16, 6, tzinfo=UTC), datetime(2021, 11, 20, 14, 30, tzinfo=UTC)]
Q = timedelta(minutes=15)


@pytest.fixture(scope="module")
def site():
    return load_site("config/site.example.yaml")


def _edges(env, rng, count: int):
    """(start index, steps, power) on band edges, a few hours ahead."""
    out = []
    starts = [i for i in range(2, 40) if env.bands.bands[i]]
    for _ in range(count):
        i = int(rng.choice(starts))
        k = int(rng.integers(1, min(len(env.bands.bands[i]), 12) + 1))
        lo, hi = env.bands.bands[i][k - 1]
        p = hi if rng.random() < 0.5 else lo
        f = duration_steps(env.bands, i, p)
        if f >= 1:
            out.append((i, f, p))
    return out


@pytest.mark.parametrize("t0", STARTS, ids=lambda t: f"{t:%m%dT%H%M}")
def test_edge_requests_are_physically_feasible(site, t0):
    fc = reference_forecasts(site, t0)
    state = default_state(site, fc)
    mpc = MpcController(site)
    agent = FlexAgent(site, mpc, site_id="s")
    plan = mpc.make_step(state, fc)
    env = agent.publish_envelope(state, fc, plan)
    tol = site.flex.tolerance_kw * site.flex.plan_tolerance_share
    rng = np.random.default_rng(int(t0.timestamp()))
    edges = _edges(env, rng, 6)
    assert len(edges) >= 4
    for i, f, p in edges:
        start = env.t0_utc + i * Q
        try:
            held = mpc.verify(state, fc, TrackingWindow(start, start + f * Q, p), tol,
                              accepted=[])
        except SolveError as err:
            pytest.fail(f"{start:%H:%M} +{f} steps at {p:g} kW: {err}")
        inside = np.array([start <= s < start + f * Q for s in held.starts_utc])
        assert np.all(np.abs(held.p_flex_kw[inside] - p) <= tol + 1e-6)
        assert held.soc_bat_pct.min() >= -1e-6 and held.soc_ev_pct.max() <= 100 + 1e-6


def test_without_margins_the_edge_is_not_always_feasible(site):
    """The margins are what makes the edge feasible: with none, and without the battery reserve,
    some edge request of the same starts fails its verification (the test above can fail)."""
    bare = replace(site, flex=replace(site.flex, power_margin_kw=0.0, energy_margin_kwh=0.0,
                                      energy_margin_rel=0.0, battery_reserve_kw=0.0,
                                      plan_tolerance_share=0.02))
    failed = 0
    for t0 in STARTS:
        fc = reference_forecasts(bare, t0)
        state = default_state(bare, fc)
        mpc = MpcController(bare)
        agent = FlexAgent(bare, mpc, site_id="s")
        env = agent.publish_envelope(state, fc, mpc.make_step(state, fc))
        rng = np.random.default_rng(int(t0.timestamp()))
        for i, f, p in _edges(env, rng, 6):
            start = env.t0_utc + i * Q
            try:
                mpc.verify(state, fc, TrackingWindow(start, start + f * Q, p), 0.01, accepted=[])
            except SolveError:
                failed += 1
    assert failed >= 1
