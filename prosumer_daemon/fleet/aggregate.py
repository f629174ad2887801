"""The fleet's aggregate flexibility at one instant, and how a DSO's request is split.

``aggregate(envelopes)`` sums the buildings' envelopes of the same instant into one
``FlexEnvelope`` for the fleet (site id = the fleet, sender an AGGREGATOR):

* ``energy_bounds`` (E↑, E↓ at every boundary), ``power_limits_kw`` (per-step min and max) and
  ``baseline_kw`` are the element-wise sums;
* ``bands[i][j]`` is the sum of the buildings' bands [lo, hi] for the same start and hold
  length, kept only as far as **every** building has one: exactly the constant aggregate powers
  that can be split into constant per-building powers each inside its own band (pro rata, below).
  The band that the summed bounds would give on their own is wider: it assumes energy can move
  between buildings within the window, which constant shares cannot do;
* the grid form is recomputed from those bands; ``valid_until`` is the earliest of the
  buildings', ``min_lead_time`` the longest, ``bounds_clamped`` the union.

Summing bounds assumes the buildings are independent (no shared feeder limit, no common
constraint couples them) and that each building still re-verifies its own share: the bounds of
one building are trajectory-dependent (DESIGN §5), and so is their sum.

``disaggregate(members, i, n_steps, p_kw)`` splits a constant aggregate power held from boundary
``i`` for ``n_steps`` pro rata to each building's band: with Σlo ≤ P ≤ Σhi and
α = (P − Σlo) / (Σhi − Σlo), building b gets lo_b + α·(hi_b − lo_b) — inside its band, the
shares summing to P. Each building then receives its own ``FlexRequest`` and verifies it (its
envelope check and the MPC verification solve); a refusal returns that share to the aggregator.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np

from prosumer_daemon.flex.bands import Bands, grid_form
from prosumer_daemon.flex.messages import FlexEnvelope
from prosumer_daemon.flex.wire import parse_message

MAX_LEVELS = 200  # power levels of the grid form (the message allows 1000)


@dataclass(frozen=True)
class Aggregate:
    """The fleet's envelope at one instant and the buildings it sums (``members``: building
    id → that building's FlexEnvelope)."""

    envelope: FlexEnvelope
    members: dict[str, FlexEnvelope]

    def message(self) -> dict:
        return self.envelope.model_dump(mode="json")


def _as_envelope(e) -> FlexEnvelope:
    if isinstance(e, FlexEnvelope):
        return e
    msg = parse_message(e)
    if not isinstance(msg, FlexEnvelope):
        raise ValueError(f"not a FlexEnvelope: {type(msg).__name__}")
    return msg


def level_step_kw(p_min: float, p_max: float) -> float:
    """A round step (1, 2, 5 × 10^k kW, at least 1 kW) giving at most ``MAX_LEVELS`` levels."""
    span = max(p_max - p_min, 1.0)
    raw = span / (MAX_LEVELS - 2)
    mag = 10 ** np.floor(np.log10(raw)) if raw > 0 else 1.0
    for m in (1, 2, 5, 10):
        if m * mag >= raw:
            return float(max(1.0, m * mag))
    return float(max(1.0, 10 * mag))


def summed_bands(members: list[FlexEnvelope], n: int) -> list[list[tuple[float, float]]]:
    """Σ of the buildings' bands per (start, hold length) while every building has one."""
    rows = []
    for i in range(n):
        length = min(len(m.bands[i]) for m in members)
        rows.append([(float(sum(m.bands[i][j][0] for m in members)),
                      float(sum(m.bands[i][j][1] for m in members))) for j in range(length)])
    return rows


def aggregate(envelopes: dict[str, dict | FlexEnvelope], *, fleet_id: str,
              sent_at: datetime | None = None, sequence: int = 1) -> Aggregate:
    """One FlexEnvelope for the fleet from the buildings' envelopes of one instant (module
    doc). Every envelope must start at the same time on the same 15-min grid; a longer one is
    cut to the shortest horizon."""
    if not envelopes:
        raise ValueError("no envelope to aggregate")
    members = {b: _as_envelope(e) for b, e in sorted(envelopes.items())}
    envs = list(members.values())
    t0 = envs[0].valid_from
    for b, e in members.items():
        if e.valid_from != t0:
            raise ValueError(f"building {b}: envelope from {e.valid_from.isoformat()}, not "
                             f"{t0.isoformat()}")
        if e.resolution != envs[0].resolution:
            raise ValueError(f"building {b}: resolution {e.resolution}, not "
                             f"{envs[0].resolution}")
    n = min(len(e.steps) for e in envs)
    steps = envs[0].steps[:n]
    for b, e in members.items():
        if [(s.start, s.dt_h) for s in e.steps[:n]] != [(s.start, s.dt_h) for s in steps]:
            raise ValueError(f"building {b}: its steps differ from the others'")

    def total(get, length):
        return np.sum([np.asarray(get(e), float)[:length] for e in envs], axis=0)

    upper = total(lambda e: e.energy_bounds.upper_kwh, n + 1)
    lower = total(lambda e: e.energy_bounds.lower_kwh, n + 1)
    p_min = total(lambda e: e.power_limits_kw.min, n)
    p_max = total(lambda e: e.power_limits_kw.max, n)
    baseline = total(lambda e: e.baseline_kw, n)
    bands = summed_bands(envs, n)
    dt = [s.dt_h for s in steps]
    step = level_step_kw(float(p_min.min()), float(p_max.max()))
    levels = np.arange(np.floor(p_min.min() / step) * step,
                       np.ceil(p_max.max() / step) * step + step / 2, step)
    grid = grid_form(Bands.from_lists(bands, dt), levels)
    clamped = sorted({k for e in envs for k in e.bounds_clamped.boundaries if k <= n})
    leads = [e.min_lead_time for e in envs if e.min_lead_time is not None]
    msg = FlexEnvelope(
        sent_at=sent_at or t0, site_id=fleet_id, sender={"role": "AGGREGATOR", "id": fleet_id},
        envelope_id=uuid.uuid4(), sequence=sequence, valid_from=t0,
        valid_until=min(e.valid_until for e in envs), resolution=envs[0].resolution,
        min_lead_time=max(leads) if leads else None, trajectory_independent=False,
        steps=[{"start": s.start, "dt_h": s.dt_h} for s in steps],
        baseline_kw=[float(v) for v in baseline],
        energy_bounds={"upper_kwh": [float(v) for v in upper],
                       "lower_kwh": [float(v) for v in lower]},
        power_limits_kw={"min": [float(v) for v in p_min], "max": [float(v) for v in p_max]},
        bands=bands,
        grid={"power_levels_kw": [float(v) for v in levels],
              "max_duration_steps": grid.astype(int).tolist()},
        bounds_clamped={"clamped": bool(clamped), "boundaries": clamped},
    )
    return Aggregate(msg, members)


def disaggregate(members: dict[str, dict | FlexEnvelope], i: int, n_steps: int, p_kw: float
                 ) -> dict[str, float]:
    """Each building's constant power for an aggregate ``p_kw`` held from boundary ``i`` for
    ``n_steps`` steps, pro rata to its band (module doc); ``ValueError`` when ``p_kw`` lies
    outside the summed band (the fleet's envelope rejects it)."""
    envs = {b: _as_envelope(e) for b, e in sorted(members.items())}
    lo, hi = {}, {}
    for b, e in envs.items():
        row = e.bands[i]
        if n_steps < 1 or n_steps > len(row):
            raise ValueError(f"building {b} has no band for {n_steps} steps from boundary {i}")
        lo[b], hi[b] = row[n_steps - 1]
    s_lo, s_hi = sum(lo.values()), sum(hi.values())
    tol = 1e-6 * max(1.0, abs(s_lo), abs(s_hi))
    if not s_lo - tol <= p_kw <= s_hi + tol:
        raise ValueError(f"{p_kw:g} kW is outside the fleet's band [{s_lo:.3f}, {s_hi:.3f}] kW "
                         f"for {n_steps} steps from boundary {i}")
    alpha = 0.0 if s_hi - s_lo <= tol else float(np.clip((p_kw - s_lo) / (s_hi - s_lo), 0, 1))
    return {b: lo[b] + alpha * (hi[b] - lo[b]) for b in envs}


def share_requests(members: dict[str, dict | FlexEnvelope], start: datetime, end: datetime,
                   p_kw: float, *, sent_at: datetime, request_id: uuid.UUID | None = None
                   ) -> dict[str, dict]:
    """The FlexRequest each building receives for the fleet's request (its pro-rata share,
    referencing its own envelope); every building re-verifies its share."""
    envs = {b: _as_envelope(e) for b, e in sorted(members.items())}
    t0 = next(iter(envs.values())).valid_from
    i = int(round((start - t0) / timedelta(minutes=15)))
    k = int(round((end - start) / timedelta(minutes=15)))
    shares = disaggregate(envs, i, k, p_kw)
    rid = request_id or uuid.uuid4()
    return {b: {"type": "FlexRequest", "schema_version": "1.0", "sent_at": sent_at.isoformat(),
                "site_id": e.site_id, "request_id": str(uuid.uuid5(rid, b)), "revision": 1,
                "envelope_id": str(e.envelope_id), "window_start": start.isoformat(),
                "window_end": end.isoformat(), "power_kw": float(shares[b])}
            for b, e in envs.items()}
