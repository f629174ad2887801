"""Plant state and forecasts the controller consumes: plain frozen data, no IO.

Forecasts are on the 15-min *base* grid starting at the cycle's t0 (UTC) and must cover the
horizon. Units in the names; signs as the paper (PV ≤ 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np

from prosumer_daemon.errors import InputError


@dataclass(frozen=True)
class PlantState:
    """Measured (or estimated) state at t0."""

    t_room_c: dict[str, float]
    t_dhw_c: float
    soc_bat_pct: float
    soc_ev_pct: float
    ev_connected: bool


@dataclass(frozen=True)
class EvWindow:
    """One EV connection window (driver input). ``target_soc_pct`` None = site default;
    ``trip_kwh``: energy driven before this arrival (0 = unknown)."""

    arrival_utc: datetime
    departure_utc: datetime
    target_soc_pct: float | None = None
    trip_kwh: float = 0.0


@dataclass(frozen=True)
class EvSession:
    """One EV connection window as it happened or as the driver plans it: plugged in from
    ``arrival_utc`` to ``departure_utc``; ``trip_kwh`` was driven since the previous departure
    (0: unknown)."""

    arrival_utc: datetime
    departure_utc: datetime
    trip_kwh: float


@dataclass(frozen=True, eq=False)
class Forecasts:
    """Forecasts on the base grid (``n`` steps of ``dt_base_min`` from ``t0_utc``).

    ``ev_connected``: 1.0 while plugged in during the base step, 0.0 otherwise;
    ``ev_drive_kwh``: energy taken from the EV battery by driving during the step (while away);
    ``ev_departure_soc_pct``: NaN except at the base *boundary* index (1..n) right after the last
    connected step before a departure, where it holds the target SOC. Length n + 1, index 0 unused.
    """

    t0_utc: datetime
    dt_base_min: int
    t_amb_c: np.ndarray
    ghi_w_per_m2: np.ndarray
    ci_g_per_kwh: np.ndarray
    p_fix_kw: np.ndarray
    p_pv_kw: np.ndarray
    dhw_draw_l: np.ndarray
    ev_connected: np.ndarray
    ev_drive_kwh: np.ndarray
    ev_departure_soc_pct: np.ndarray

    def __post_init__(self) -> None:
        if self.t0_utc.tzinfo is None:
            raise InputError("forecasts.t0_utc must be timezone-aware (UTC)")
        n = len(self.t_amb_c)
        for name in ("ghi_w_per_m2", "ci_g_per_kwh", "p_fix_kw", "p_pv_kw", "dhw_draw_l",
                     "ev_connected", "ev_drive_kwh"):
            arr = getattr(self, name)
            if len(arr) != n:
                raise InputError(f"forecasts.{name} has {len(arr)} values, expected {n}")
        if len(self.ev_departure_soc_pct) != n + 1:
            raise InputError(
                f"forecasts.ev_departure_soc_pct has {len(self.ev_departure_soc_pct)} values, "
                f"expected {n + 1}")
        for name in ("t_amb_c", "ghi_w_per_m2", "ci_g_per_kwh", "p_fix_kw", "p_pv_kw",
                     "dhw_draw_l", "ev_connected", "ev_drive_kwh"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(arr)):
                bad = int(np.flatnonzero(~np.isfinite(arr))[0])
                raise InputError(f"forecasts.{name}[{bad}] is not a finite number")
        if np.any(np.asarray(self.p_pv_kw) > 1e-9):
            raise InputError("forecasts.p_pv_kw must be <= 0 (PV output is negative)")
        if np.any(np.asarray(self.ci_g_per_kwh) < 0):
            raise InputError("forecasts.ci_g_per_kwh must be >= 0")
        if np.any(np.asarray(self.p_fix_kw) < 0):
            raise InputError("forecasts.p_fix_kw must be >= 0")

    @property
    def n(self) -> int:
        return len(self.t_amb_c)


def ev_series(windows, t0_utc: datetime, n: int, dt_base_min: int,
              default_target_soc_pct: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plug state, drive energy and departure targets on the base grid from connection windows.

    A base step is connected when the EV is plugged in for all of it; a window's ``trip_kwh`` (the
    energy driven before that arrival) is spread over the away steps since the previous departure;
    the target sits on the boundary after the last connected step of a window that departs inside
    the horizon.
    """
    step = timedelta(minutes=dt_base_min)
    starts = [t0_utc + i * step for i in range(n)]
    connected = np.zeros(n)
    drive = np.zeros(n)
    target = np.full(n + 1, np.nan)
    prev_departure: datetime | None = None
    for w in sorted(windows, key=lambda w: w.arrival_utc):
        if w.departure_utc <= w.arrival_utc:
            raise InputError(f"EV window at {w.arrival_utc.isoformat()}: departure before arrival")
        inside = [i for i, st in enumerate(starts)
                  if st >= w.arrival_utc and st + step <= w.departure_utc]
        connected[inside] = 1.0
        if inside and w.departure_utc <= t0_utc + n * step:
            target[inside[-1] + 1] = (default_target_soc_pct if w.target_soc_pct is None
                                      else w.target_soc_pct)
        if prev_departure is not None and w.trip_kwh > 0:
            away = [i for i, st in enumerate(starts) if prev_departure <= st < w.arrival_utc]
            if away:
                drive[away] += w.trip_kwh / len(away)
        prev_departure = w.departure_utc
    return connected, drive, target
