"""Test factories: a paper-like site built in Python (independent of the YAML schema) and simple
synthetic forecasts (used by the model, optimisation and control tests); a flex envelope, DSO
request/revocation bodies and a FlexService (used by the flex and DSO channel tests)."""

from __future__ import annotations

import uuid
from dataclasses import replace
from datetime import UTC, datetime, timedelta

import numpy as np

from prosumer_daemon.domain.params import (
    BandRule,
    BandSchedule,
    BatteryParams,
    DhwParams,
    FlexParams,
    GridParams,
    GridSpec,
    PvParams,
    RoomParams,
    SiteParams,
    SolverOptions,
    SpaceHeatingParams,
    Weights,
)
from prosumer_daemon.domain.signals import Forecasts, PlantState
from prosumer_daemon.domain.timegrid import DEFAULT_STEPS_MIN
from prosumer_daemon.flex.bands import compute_bands
from prosumer_daemon.flex.envelope import Envelope
from prosumer_daemon.flex.messages import FlexEnvelope
from prosumer_daemon.flex.service import FlexService

ALL_DAYS = (0, 1, 2, 3, 4, 5, 6)
ROOM_BAND = BandSchedule(22.0, 23.0, (BandRule(ALL_DAYS, 8 * 60, 20 * 60, 21.0, 25.0),))
TANK_BAND = BandSchedule(45.0, 60.0, (BandRule((6,), 4 * 60, 6 * 60, 59.0, 60.0),))


def room(name: str, ua_kw_per_k: float = 0.025, c_kwh_per_k: float = 2.5) -> RoomParams:
    dt = 0.25
    a = 1.0 - dt * ua_kw_per_k / c_kwh_per_k
    b = dt / c_kwh_per_k
    return RoomParams(name=name, a=a, b_k_per_kw=b, e_amb=1.0 - a, e_irr_k_per_w_m2=0.002 * b,
                      c_k=0.0, band=ROOM_BAND, phi_max_kw=None)


def site(n_rooms: int = 3, steps=DEFAULT_STEPS_MIN, **solver) -> SiteParams:
    names = ["272", "273", "274"] if n_rooms == 3 else [f"r{i:02d}" for i in range(n_rooms)]
    c_tank = 300 * 4.186 / 3600.0
    a_tank = 1.0 - 0.25 * 0.002 / c_tank
    return SiteParams(
        name="test",
        timezone="Europe/Zurich",
        model_dt_min=15,
        rooms=tuple(room(n, 0.025 + 0.003 * (i % 3)) for i, n in enumerate(names)),
        space_heating=SpaceHeatingParams(cop=4.0, p_max_kw=1.5 * max(1.0, n_rooms / 3)),
        dhw=DhwParams(a=a_tank, b_k_per_kw=0.25 / c_tank, e_k_per_l=-0.1,
                      c_k=(1 - a_tank) * 20.0, cop=2.5, p_max_kw=1.2, band=TANK_BAND),
        battery=BatteryParams(17.5, 5.0, 5.0, 0.95, 0.95, 0.004, 10.0),
        ev=BatteryParams(50.0, 7.0, 7.0, 0.92, 0.92, 0.0, 20.0, departure_soc_pct=80.0),
        pv=PvParams(0.0, -0.0085, 0.0),
        grid=GridParams(big_m_kw=50.0 * max(1.0, n_rooms / 3)),
        weights=Weights(w1=100.0, w2=1000.0, w3=10.0, w4=1000.0, w_ev_departure=2000.0,
                        huber_delta_k=0.5),
        horizon=GridSpec(tuple(steps)),
        solver=replace(SolverOptions(), **solver),
    )


def forecasts(t0: datetime, n: int = 96, *, ci=None, t_amb=5.0, ghi=None, p_fix=0.4, draws=None,
              connected=None, drive=None, targets=None, pv_scale: float = -0.0085) -> Forecasts:
    """Synthetic 15-min forecasts: a day-shaped carbon curve and irradiance unless given."""
    h = np.array([(t0 + timedelta(minutes=15 * i)).hour + (t0.minute / 60.0) for i in range(n)])
    if ci is None:
        ci = 140.0 + 80.0 * np.sin((h - 6.0) / 24.0 * 2 * np.pi)
    if ghi is None:
        ghi = np.clip(300.0 * np.sin((h - 7.5) / 9.0 * np.pi), 0.0, None) * ((h > 7.5) & (h < 16.5))
    ghi = np.broadcast_to(np.asarray(ghi, float), (n,)).copy()
    conn = np.zeros(n) if connected is None else np.asarray(connected, float)
    return Forecasts(
        t0_utc=t0, dt_base_min=15,
        t_amb_c=np.broadcast_to(np.asarray(t_amb, float), (n,)).copy(),
        ghi_w_per_m2=ghi,
        ci_g_per_kwh=np.broadcast_to(np.asarray(ci, float), (n,)).copy(),
        p_fix_kw=np.broadcast_to(np.asarray(p_fix, float), (n,)).copy(),
        p_pv_kw=np.minimum(pv_scale * ghi, 0.0),
        dhw_draw_l=np.zeros(n) if draws is None else np.asarray(draws, float),
        ev_connected=conn,
        ev_drive_kwh=np.zeros(n) if drive is None else np.asarray(drive, float),
        ev_departure_soc_pct=np.full(n + 1, np.nan) if targets is None else np.asarray(targets,
                                                                                       float),
    )


def state(site_: SiteParams, t_room: float = 22.5, t_dhw: float = 52.0, soc_bat: float = 50.0,
          soc_ev: float = 50.0, ev_connected: bool = False) -> PlantState:
    return PlantState(t_room_c={r.name: t_room for r in site_.rooms}, t_dhw_c=t_dhw,
                      soc_bat_pct=soc_bat, soc_ev_pct=soc_ev, ev_connected=ev_connected)


T0 = datetime(2021, 11, 15, 12, 0, tzinfo=UTC)


# --- flexibility: envelope, DSO messages, service ----------------------------------------------

FLEX_T0 = datetime(2021, 11, 20, 14, 30, tzinfo=UTC)
FLEX_STEPS = 96
FLEX_SITE = "ch-umar"


def make_envelope(t0=FLEX_T0, p_min=-10.0, p_max=10.0, flex_kwh=6.0) -> Envelope:
    """Baseline 1 kW; the bounds allow ±flex_kwh around the baseline's cumulative energy."""
    n = FLEX_STEPS
    dt = np.full(n, 0.25)
    base = np.concatenate([[0.0], np.cumsum(np.ones(n) * dt)])
    ramp = np.minimum(np.arange(n + 1) * 0.25 * 20.0, flex_kwh)  # bounds open up quickly
    upper, lower = base + ramp, base - ramp
    pmin, pmax = np.full(n, p_min), np.full(n, p_max)
    bands = compute_bands(upper, lower, base, pmin, pmax, dt)
    msg = FlexEnvelope(
        sent_at=t0, site_id=FLEX_SITE, envelope_id=uuid.uuid4(), sequence=1, valid_from=t0,
        valid_until=t0 + timedelta(minutes=30), resolution=timedelta(minutes=15),
        steps=[{"start": t0 + k * timedelta(minutes=15), "dt_h": 0.25} for k in range(n)],
        baseline_kw=[1.0] * n, energy_bounds={"upper_kwh": list(upper), "lower_kwh": list(lower)},
        power_limits_kw={"min": list(pmin), "max": list(pmax)},
        bands=[[tuple(b) for b in row] for row in bands.bands])
    return Envelope(message=msg, bands=bands, t0_utc=t0, committed_kw=np.ones(n), p_min_kw=pmin,
                    p_max_kw=pmax, upper_kwh=upper, lower_kwh=lower, committed_cum_kwh=base)


def req(start_h=6.5, hours=2.0, power=0.0, rid=None, revision=1, **kw) -> dict:
    """A FlexRequest body (a dict) sent at FLEX_T0 for a window starting start_h later."""
    start = FLEX_T0 + timedelta(hours=start_h)
    d = {"type": "FlexRequest", "schema_version": "1.0", "sent_at": FLEX_T0.isoformat(),
         "site_id": FLEX_SITE, "request_id": str(rid or uuid.uuid4()), "revision": revision,
         "window_start": start.isoformat(), "window_end": (start + timedelta(hours=hours))
         .isoformat(), "power_kw": power}
    d.update(kw)
    return d


def revocation(rid, revision=1, reason="congestion gone") -> dict:
    """A FlexRequestRevocation body (a dict) sent at FLEX_T0."""
    return {"type": "FlexRequestRevocation", "schema_version": "1.0",
            "sent_at": FLEX_T0.isoformat(), "site_id": FLEX_SITE, "request_id": str(rid),
            "revision": revision, "reason": reason}


def make_service() -> FlexService:
    """A FlexService for FLEX_SITE (15 min lead time, 0.5 kW tolerance, 1 h rebound)."""
    return FlexService(FLEX_SITE, FlexParams(min_lead_time_min=15, tolerance_kw=0.5,
                                             rebound_horizon_h=1.0))
