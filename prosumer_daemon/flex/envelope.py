"""The flexibility envelope on the DSO's 15-min grid, from the MPC plan and the energy bounds.

The bounds come on the MPC's (inequidistant) grid; cumulative energy is piecewise-linear within a
coarse step (constant power), so interpolating it onto the quarter hours is exact (DESIGN §5).
The baseline per quarter hour is the plan's aggregate power of the coarse step holding it; the
per-step power limits come from the base-grid forecasts (EV presence, PV) and device maxima.
Pure: builds the ``FlexEnvelope`` message and the ``Bands`` the request validation uses.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan
from prosumer_daemon.domain.signals import Forecasts
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.flex.bands import Bands, compute_bands, grid_form, interpolate_cumulative
from prosumer_daemon.flex.messages import FlexEnvelope
from prosumer_daemon.optimization.envelope import SolvedBounds

POWER_LEVEL_STEP_KW = 1.0
#: how far past a power limit the committed power may lie and still widen it (rounding) [kW]
ROUNDING_KW = 0.05


@dataclass(frozen=True, eq=False)
class Envelope:
    """An envelope as the building keeps it: the message plus the arrays behind it."""

    message: FlexEnvelope
    bands: Bands
    t0_utc: datetime
    committed_kw: np.ndarray  # the message's ``baseline_kw``: the plan's power
    p_min_kw: np.ndarray
    p_max_kw: np.ndarray
    upper_kwh: np.ndarray
    lower_kwh: np.ndarray
    committed_cum_kwh: np.ndarray
    ci_g_per_kwh: np.ndarray | None = None  # the planned carbon intensity per quarter hour
    p_fix_kw: np.ndarray | None = None  # the forecast uncontrolled load per quarter hour

    def committed_grid_kw(self, i: int, j: int) -> np.ndarray:
        """The plan's grid power (import > 0) over quarter hours [i, j): the committed flexible
        power plus the forecast uncontrolled load (what a grid limit is measured against)."""
        fix = 0.0 if self.p_fix_kw is None else self.p_fix_kw[i:j]
        return self.committed_kw[i:j] + fix

    @property
    def id(self) -> uuid.UUID:
        return self.message.envelope_id

    @property
    def valid_until(self) -> datetime:
        return self.message.valid_until

    @property
    def n(self) -> int:
        return len(self.committed_kw)

    def index_of(self, t: datetime) -> int | None:
        """Boundary index of ``t`` on the 15-min grid, or None if not on it / outside."""
        k = (t - self.t0_utc) / QUARTER_HOUR
        if abs(k - round(k)) > 1e-9 or not 0 <= round(k) <= self.n:
            return None
        return int(round(k))


def quarter_hour_limits(site: SiteParams, fc: Forecasts, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-quarter-hour aggregate power limits [kW]: every flexible load at its maximum with PV
    curtailed to 0, and every store discharging at its maximum with PV producing; the battery
    less the reserve its grid-target loop keeps free (``SiteParams.battery_reserve_kw``)."""
    conn = np.clip(np.asarray(fc.ev_connected[:n], float), 0.0, 1.0)
    ev, bat, r = site.ev, site.battery, site.battery_reserve_kw
    p_max = (site.space_heating.p_max_kw + site.dhw.p_max_kw + bat.p_ch_max_kw - r
             + ev.p_ch_max_kw * conn)
    p_min = -bat.p_ds_max_kw + r - ev.p_ds_max_kw * conn + np.minimum(fc.p_pv_kw[:n], 0.0)
    return p_min, p_max


def build_envelope(site: SiteParams, site_id: str, plan: Plan, bounds: SolvedBounds,
                   fc: Forecasts, sequence: int, *, accepted: tuple[uuid.UUID, ...] = (),
                   now_utc: datetime | None = None,
                   energy_margin_rel: float | None = None) -> Envelope:
    """The envelope of this cycle (``bounds`` computed around ``plan``, on the plan's grid).
    ``energy_margin_rel``: the share of the energy room kept back (default: the site's; the
    FlexService passes the one it learned from delivery shortfalls)."""
    t0 = plan.t0_utc
    n = int(round(float(np.sum(plan.dt_h)) / 0.25))
    fine_h = np.arange(n + 1) * 0.25
    upper = interpolate_cumulative(bounds.boundary_h, bounds.upper_kwh, fine_h)
    lower = interpolate_cumulative(bounds.boundary_h, bounds.lower_kwh, fine_h)
    base_cum = interpolate_cumulative(bounds.boundary_h, bounds.committed_cum_kwh, fine_h)
    upper[0] = lower[0] = base_cum[0] = 0.0
    dt = np.full(n, 0.25)
    baseline = np.diff(base_cum) / dt
    p_min, p_max = quarter_hour_limits(site, fc, n)
    # the safety margins (FlexParams): keep back headroom, never past the baseline
    m_p, m_e = site.flex.power_margin_kw, site.flex.energy_margin_kwh
    r = site.flex.energy_margin_rel if energy_margin_rel is None else energy_margin_rel
    p_min, p_max = p_min + m_p, p_max - m_p
    upper = base_cum + (upper - base_cum) * (1.0 - r)
    lower = base_cum - (base_cum - lower) * (1.0 - r)
    upper[1:], lower[1:] = upper[1:] - m_e, lower[1:] + m_e
    upper, lower = np.maximum(upper, base_cum), np.minimum(lower, base_cum)
    # widen a limit that a rounding error puts past the baseline — no further: a plan that uses
    # the battery's reserve (e.g. charging at full power) cannot be held in grid-target mode
    p_min = np.where(baseline >= p_min - ROUNDING_KW, np.minimum(p_min, baseline), p_min)
    p_max = np.where(baseline <= p_max + ROUNDING_KW, np.maximum(p_max, baseline), p_max)
    bands = compute_bands(upper, lower, base_cum, p_min, p_max, dt)
    levels = np.arange(np.floor(p_min.min()), np.ceil(p_max.max()) + POWER_LEVEL_STEP_KW / 2,
                       POWER_LEVEL_STEP_KW)
    grid = grid_form(bands, levels)
    clamped = sorted(set(bounds.clamped_upper) | set(bounds.clamped_lower))
    fine_clamped = sorted({int(round(bounds.boundary_h[k] / 0.25)) for k in clamped})
    msg = FlexEnvelope(
        sent_at=now_utc or t0, site_id=site_id, envelope_id=uuid.uuid4(), sequence=sequence,
        valid_from=t0, valid_until=t0 + timedelta(minutes=site.flex.envelope_validity_min),
        resolution=QUARTER_HOUR, min_lead_time=timedelta(minutes=site.flex.min_lead_time_min),
        trajectory_independent=False,
        steps=[{"start": t0 + k * QUARTER_HOUR, "dt_h": 0.25} for k in range(n)],
        baseline_kw=[float(v) for v in baseline],
        energy_bounds={"upper_kwh": [float(v) for v in upper],
                       "lower_kwh": [float(v) for v in lower]},
        power_limits_kw={"min": [float(v) for v in p_min], "max": [float(v) for v in p_max]},
        bands=[[(float(lo), float(hi)) for lo, hi in row] for row in bands.bands],
        grid={"power_levels_kw": [float(v) for v in levels],
              "max_duration_steps": grid.astype(int).tolist()},
        bounds_clamped={"clamped": bool(fine_clamped), "boundaries": fine_clamped},
        accepted_requests=list(accepted),
    )
    ci = _quarter_hours(np.asarray(fc.ci_g_per_kwh, float), fc.dt_base_min, n)
    fix = _quarter_hours(np.asarray(fc.p_fix_kw, float), fc.dt_base_min, n)
    return Envelope(message=msg, bands=bands, t0_utc=t0, committed_kw=baseline, p_min_kw=p_min,
                    p_max_kw=p_max, upper_kwh=upper, lower_kwh=lower, committed_cum_kwh=base_cum,
                    ci_g_per_kwh=ci, p_fix_kw=fix)


def _quarter_hours(values: np.ndarray, dt_base_min: int, n: int) -> np.ndarray:
    """Base-step values as n quarter-hour means (a 15-min base step: the first n)."""
    per = max(1, int(round(15 / dt_base_min)))
    v = values[: n * per]
    if len(v) < n * per:
        v = np.concatenate([v, np.full(n * per - len(v), v[-1] if len(v) else np.nan)])
    return v.reshape(n, per).mean(axis=1)
