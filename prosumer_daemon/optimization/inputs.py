"""Turn a plant state and base-grid forecasts into the OCP's per-step Parameter values. Pure.

Forecast powers and carbon intensity are averaged over each grid step (exact for energy, since a
grid step's power is held constant); model disturbances are resampled exactly from the base grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime

import numpy as np

from prosumer_daemon.domain.bands import bands_at
from prosumer_daemon.domain.params import BandSchedule, SiteParams
from prosumer_daemon.domain.signals import Forecasts, PlantState
from prosumer_daemon.domain.timegrid import TimeGrid
from prosumer_daemon.errors import InputError
from prosumer_daemon.models.assets import dhw_disturbance_k, resample, room_disturbance_k


@dataclass(frozen=True, eq=False)
class OcpInputs:
    """Per-step values for the OCP's Parameters, plus the bounds on every boundary for reports."""

    t0_utc: datetime
    t_room0_c: np.ndarray  # (R,)
    w_room: np.ndarray  # (R, N)
    t_room_lo_c: np.ndarray  # (R, N+1)
    t_room_hi_c: np.ndarray
    t_dhw0_c: float
    w_dhw: np.ndarray  # (N,)
    t_dhw_lo_c: np.ndarray  # (N+1,)
    t_dhw_hi_c: np.ndarray
    soc_bat0_pct: float
    soc_ev0_pct: float
    ev_avail: np.ndarray  # (N,) fraction of the step plugged in (measured plug state wins at t0)
    ev_drive_pct: np.ndarray  # (N,)
    ev_target_pct: np.ndarray  # (N+1,), NaN where none
    ci_g_per_kwh: np.ndarray  # (N,)
    p_fix_kw: np.ndarray
    p_pv_hat_kw: np.ndarray
    inv_cop_sh: np.ndarray
    big_m_kw: float
    clamped: tuple[str, ...] = ()


MIN_PLAN_WIDTH_K = 0.5


def planning_band(schedule: BandSchedule, times, tz: str) -> tuple[np.ndarray, np.ndarray]:
    """The band the MPC plans in, a back-off against forecast and model errors: the upper bound
    lowered by ``plan_margin_hi_k`` (not below the band's middle), then the lower bound raised by
    ``plan_margin_k`` but kept ``MIN_PLAN_WIDTH_K`` below that (and never below the true lower
    bound). The plant is judged against the true band."""
    lo, hi = bands_at(schedule, times, tz)
    if schedule.plan_margin_k <= 0 and schedule.plan_margin_hi_k <= 0:
        return lo, hi
    hi_p = np.maximum(hi - schedule.plan_margin_hi_k, 0.5 * (lo + hi))
    lo_p = np.maximum(np.minimum(lo + schedule.plan_margin_k, hi_p - MIN_PLAN_WIDTH_K), lo)
    return lo_p, hi_p


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"state.{name} is not a finite number: {value!r}")
    return v


def prepare_inputs(site: SiteParams, grid: TimeGrid, state: PlantState,
                   fc: Forecasts) -> OcpInputs:
    """Validate the state against the site and map forecasts onto the grid."""
    if fc.dt_base_min != grid.base_min:
        raise InputError(f"forecasts use a {fc.dt_base_min}-min step; the grid needs "
                         f"{grid.base_min} min")
    if fc.n < grid.n_base:
        raise InputError(f"forecasts cover {fc.n} base steps; the horizon needs {grid.n_base}")
    missing = [r.name for r in site.rooms if r.name not in state.t_room_c]
    if missing:
        raise InputError(f"state.t_room_c has no value for room(s) {missing}")
    clamped: list[str] = []

    def soc(name: str, v: float) -> float:
        v = _finite(name, v)
        if v < 0.0 or v > 100.0:
            clamped.append(f"{name}={v:g}")
        return min(max(v, 0.0), 100.0)

    nb = grid.n_base
    t_amb, ghi = fc.t_amb_c[:nb], fc.ghi_w_per_m2[:nb]
    times = grid.boundaries(fc.t0_utc)
    r_lo, r_hi = [], []
    for rm in site.rooms:
        lo, hi = planning_band(rm.band, times, site.timezone)
        r_lo.append(lo)
        r_hi.append(hi)
    d_lo, d_hi = planning_band(site.dhw.band, times, site.timezone)
    w_room = np.array([resample(rm.a, room_disturbance_k(rm, t_amb, ghi), grid).w
                       for rm in site.rooms])
    w_dhw = resample(site.dhw.a, dhw_disturbance_k(site.dhw, fc.dhw_draw_l[:nb], t_amb), grid).w
    # EV: availability fraction, drive energy in % and departure targets moved to the grid boundary
    # that closes the step holding the base boundary (fractional availability stays consistent)
    conn = np.clip(np.asarray(fc.ev_connected[:nb], float), 0.0, 1.0)
    if not state.ev_connected and conn[0] > 0:
        # measured unplugged: the forecast window holding t0 did not happen (or ended early)
        run = int(np.argmax(conn <= 0)) if np.any(conn <= 0) else nb
        conn = conn.copy()
        conn[:run] = 0.0
    # measured plugged in while the forecast says away: the departure is unknown, so the plan
    # stays conservative and does not count on the EV (it cannot promise a target it cannot see)
    avail = grid.mean_over_steps(conn)
    drive_pct = grid.sum_over_steps(fc.ev_drive_kwh[:nb]) * 100.0 / site.ev.capacity_kwh
    target = np.full(grid.n + 1, np.nan)
    off = grid.base_offsets
    base_tgt = np.asarray(fc.ev_departure_soc_pct[: nb + 1], float)
    for j in np.flatnonzero(np.isfinite(base_tgt)):
        if j == 0:
            continue
        k = int(np.searchsorted(off, j))  # first grid boundary at or after base boundary j
        target[k] = np.nanmax([target[k],
                               min(base_tgt[j] + site.ev.departure_margin_pct, 100.0)])
    p_fix = grid.mean_over_steps(fc.p_fix_kw[:nb])
    p_pv = np.minimum(grid.mean_over_steps(fc.p_pv_kw[:nb]), 0.0)
    dev_in = (site.space_heating.p_max_kw + site.dhw.p_max_kw + site.battery.p_ch_max_kw
              + site.ev.p_ch_max_kw)
    dev_out = site.battery.p_ds_max_kw + site.ev.p_ds_max_kw
    need = max(float(np.max(p_fix)) + dev_in, float(-np.min(p_pv)) + dev_out)
    return OcpInputs(
        t0_utc=fc.t0_utc,
        t_room0_c=np.array([_finite(f"t_room_c[{r.name}]", state.t_room_c[r.name])
                            for r in site.rooms]),
        w_room=w_room,
        t_room_lo_c=np.array(r_lo), t_room_hi_c=np.array(r_hi),
        t_dhw0_c=_finite("t_dhw_c", state.t_dhw_c), w_dhw=w_dhw,
        t_dhw_lo_c=d_lo, t_dhw_hi_c=d_hi,
        soc_bat0_pct=soc("soc_bat_pct", state.soc_bat_pct),
        soc_ev0_pct=soc("soc_ev_pct", state.soc_ev_pct),
        ev_avail=avail, ev_drive_pct=drive_pct, ev_target_pct=target,
        ci_g_per_kwh=grid.mean_over_steps(fc.ci_g_per_kwh[:nb]),
        p_fix_kw=p_fix, p_pv_hat_kw=p_pv,
        inv_cop_sh=np.full(grid.n, 1.0 / site.space_heating.cop),
        big_m_kw=max(site.grid.big_m_kw, 1.1 * need),
        clamped=tuple(clamped),
    )
