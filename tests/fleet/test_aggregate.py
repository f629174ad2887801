"""The fleet's envelope is the sum of the buildings' (bounds, limits, plan, bands), a valid
FlexEnvelope, and a request inside it splits pro rata into shares inside each building's band."""

import uuid
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from prosumer_daemon.fleet.aggregate import aggregate, disaggregate, share_requests
from prosumer_daemon.flex.bands import Bands, compute_bands, duration_steps
from prosumer_daemon.flex.messages import FlexEnvelope
from prosumer_daemon.flex.wire import parse_message

T0 = datetime(2021, 11, 17, 17, 0, tzinfo=UTC)
N = 12


def envelope(rng, site_id: str, t0=T0, n=N) -> dict:
    """A building's envelope as ``flex.envelope.build_envelope`` forms it: bounds around a
    plan, per-step limits containing the plan, the exact bands of ``compute_bands``."""
    dt = np.full(n, 0.25)
    base_kw = rng.uniform(-1, 4, n)
    base = np.concatenate([[0.0], np.cumsum(base_kw * dt)])
    up = base + np.concatenate([[0.0], np.cumsum(rng.uniform(0, 3, n) * dt)])
    low = base - np.concatenate([[0.0], np.cumsum(rng.uniform(0, 3, n) * dt)])
    p_min, p_max = base_kw - rng.uniform(0, 4, n), base_kw + rng.uniform(0, 4, n)
    bands = compute_bands(up, low, base, p_min, p_max, dt)
    return FlexEnvelope(
        sent_at=t0, site_id=site_id, envelope_id=uuid.uuid4(), sequence=3, valid_from=t0,
        valid_until=t0 + timedelta(minutes=int(rng.integers(20, 40))),
        resolution=timedelta(minutes=15), min_lead_time=timedelta(minutes=15),
        steps=[{"start": t0 + k * timedelta(minutes=15), "dt_h": 0.25} for k in range(n)],
        baseline_kw=base_kw.tolist(),
        energy_bounds={"upper_kwh": up.tolist(), "lower_kwh": low.tolist()},
        power_limits_kw={"min": p_min.tolist(), "max": p_max.tolist()},
        bands=bands.bands).model_dump(mode="json")


@pytest.mark.parametrize("seed", range(6))
def test_aggregate_is_the_sum_and_a_valid_flex_envelope(seed):
    rng = np.random.default_rng(seed)
    members = {f"b{i}": envelope(rng, f"b{i}") for i in range(int(rng.integers(2, 6)))}
    agg = aggregate(members, fleet_id="fleet-x")
    msg = agg.message()
    assert isinstance(parse_message(msg), FlexEnvelope)  # schema and validators
    assert msg["site_id"] == "fleet-x" and msg["sender"]["role"] == "AGGREGATOR"
    envs = list(members.values())
    for key in ("upper_kwh", "lower_kwh"):
        assert msg["energy_bounds"][key] == pytest.approx(
            np.sum([e["energy_bounds"][key] for e in envs], axis=0).tolist())
    for key in ("min", "max"):
        assert msg["power_limits_kw"][key] == pytest.approx(
            np.sum([e["power_limits_kw"][key] for e in envs], axis=0).tolist())
    assert msg["baseline_kw"] == pytest.approx(np.sum([e["baseline_kw"] for e in envs], axis=0))
    assert msg["valid_until"] == min(e["valid_until"] for e in envs)
    for i in range(N):
        length = min(len(e["bands"][i]) for e in envs)
        assert len(msg["bands"][i]) == length
        for j in range(length):
            assert msg["bands"][i][j] == pytest.approx(
                [sum(e["bands"][i][j][0] for e in envs), sum(e["bands"][i][j][1] for e in envs)])
    # the grid form agrees with f(τ, P) of the bands
    bands = Bands.from_lists(msg["bands"], [0.25] * N)
    levels = msg["grid"]["power_levels_kw"]
    for i in range(N):
        for lvl, k in zip(levels, msg["grid"]["max_duration_steps"][i], strict=True):
            assert k == duration_steps(bands, i, lvl)


@pytest.mark.parametrize("seed", range(6))
def test_disaggregation_is_pro_rata_inside_each_band(seed):
    rng = np.random.default_rng(100 + seed)
    members = {f"b{i}": envelope(rng, f"b{i}") for i in range(4)}
    msg = aggregate(members, fleet_id="f").message()
    checked = 0
    for i in range(N):
        for j, (lo, hi) in enumerate(msg["bands"][i]):
            for p in (lo, hi, lo + rng.uniform() * (hi - lo)):
                shares = disaggregate(members, i, j + 1, p)
                assert sum(shares.values()) == pytest.approx(p, abs=1e-9)
                alphas = set()
                for b, e in members.items():
                    blo, bhi = e["bands"][i][j]
                    assert blo - 1e-9 <= shares[b] <= bhi + 1e-9
                    if bhi - blo > 1e-6:
                        alphas.add(round((shares[b] - blo) / (bhi - blo), 9))
                assert len(alphas) <= 1  # the same share of every band
                checked += 1
            with pytest.raises(ValueError, match="outside the fleet's band"):
                disaggregate(members, i, j + 1, hi + 0.5)
    assert checked > 0


def test_share_requests_reference_each_building_envelope():
    rng = np.random.default_rng(7)
    members = {f"b{i}": envelope(rng, f"b{i}") for i in range(3)}
    msg = aggregate(members, fleet_id="f").message()
    i = next(i for i in range(1, N) if len(msg["bands"][i]) >= 2)
    lo, hi = msg["bands"][i][1]
    start = T0 + i * timedelta(minutes=15)
    reqs = share_requests(members, start, start + timedelta(minutes=30), (lo + hi) / 2,
                          sent_at=T0)
    assert sum(r["power_kw"] for r in reqs.values()) == pytest.approx((lo + hi) / 2)
    for b, r in reqs.items():
        parsed = parse_message(r)
        assert parsed.site_id == b and str(parsed.envelope_id) == members[b]["envelope_id"]


def test_envelopes_of_different_instants_or_grids_are_refused():
    rng = np.random.default_rng(1)
    with pytest.raises(ValueError, match="envelope from"):
        aggregate({"a": envelope(rng, "a"), "b": envelope(rng, "b", t0=T0 + timedelta(
            minutes=15))}, fleet_id="f")
    short = aggregate({"a": envelope(rng, "a"), "b": envelope(rng, "b", n=8)}, fleet_id="f")
    assert len(short.envelope.steps) == 8
    with pytest.raises(ValueError, match="no envelope"):
        aggregate({}, fleet_id="f")
