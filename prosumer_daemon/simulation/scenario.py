"""Forecasts and a starting state from the shipped reference scenario (Nov–Dec 2021).

``reference_forecasts`` returns *perfect* forecasts (the recorded inputs themselves) for one MPC
step; the realistic forecasters (issue 3) replace them in the virtual experiment. PV comes from
the site's eqn:pv regression on the recorded irradiance and temperature. Reads only the shipped
data through ``reference_data``.
"""

from __future__ import annotations

from datetime import datetime, timedelta

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.signals import EvWindow, Forecasts, PlantState, ev_series
from prosumer_daemon.errors import InputError
from prosumer_daemon.models.assets import pv_forecast_kw
from prosumer_daemon.simulation.reference_data import load_ev_sessions, load_inputs


def reference_forecasts(site: SiteParams, t0_utc: datetime, n_base: int | None = None
                        ) -> Forecasts:
    """Perfect forecasts from the shipped scenario for the horizon starting at ``t0_utc``."""
    if t0_utc.tzinfo is None:
        raise InputError("t0 must be timezone-aware (UTC)")
    dt = site.model_dt_min
    if dt != 15:
        raise InputError(f"the reference scenario is on 15 min; the site's model step is {dt} min")
    if t0_utc.minute % 15 or t0_utc.second or t0_utc.microsecond:
        raise InputError(f"t0 {t0_utc.isoformat()} is not on a quarter hour")
    n = n_base or sum(site.horizon.step_minutes) // dt
    end = t0_utc + timedelta(minutes=dt * n)
    df = load_inputs(t0_utc, end)
    if df["dhw_draw_l"].isna().any():
        first = df.index[df["dhw_draw_l"].isna()][0]
        raise InputError(f"no hot-water draw data at {first.isoformat()} (draws start on "
                         "2021-11-01 local time)")
    # sessions that start up to two days before t0 give the trip energy of the next arrival
    sessions = load_ev_sessions(t0_utc - timedelta(days=2), end)
    target = site.ev.departure_soc_pct if site.ev.departure_soc_pct is not None else 80.0
    windows = [EvWindow(s.arrival_utc, s.departure_utc, None, s.trip_kwh) for s in sessions]
    connected, drive, tgt = ev_series(windows, t0_utc, n, dt, target)
    ghi = df["ghi_w_per_m2"].to_numpy(float)
    t_amb = df["t_amb_c"].to_numpy(float)
    return Forecasts(
        t0_utc=t0_utc, dt_base_min=dt, t_amb_c=t_amb, ghi_w_per_m2=ghi,
        ci_g_per_kwh=df["ci_g_per_kwh"].to_numpy(float), p_fix_kw=df["p_fix_kw"].to_numpy(float),
        p_pv_kw=pv_forecast_kw(site.pv, ghi, t_amb), dhw_draw_l=df["dhw_draw_l"].to_numpy(float),
        ev_connected=connected, ev_drive_kwh=drive, ev_departure_soc_pct=tgt,
    )


def default_state(site: SiteParams, forecasts: Forecasts, *, t_room_c: float | None = None,
                  t_dhw_c: float = 50.0, soc_bat_pct: float = 50.0,
                  soc_ev_pct: float = 50.0) -> PlantState:
    """A plausible starting state: rooms 0.5 K above their current lower band (or as given)."""
    from prosumer_daemon.domain.bands import bands_at

    rooms = {}
    for r in site.rooms:
        lo, _ = bands_at(r.band, [forecasts.t0_utc], site.timezone)
        rooms[r.name] = float(lo[0] + 0.5) if t_room_c is None else float(t_room_c)
    return PlantState(t_room_c=rooms, t_dhw_c=t_dhw_c, soc_bat_pct=soc_bat_pct,
                      soc_ev_pct=soc_ev_pct, ev_connected=bool(forecasts.ev_connected[0] > 0.5))
