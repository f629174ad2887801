"""What a controller returns: the plan over the horizon, its first-step setpoints and the
SolveReport. Plain frozen data with a JSON view; no IO."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from datetime import datetime, timedelta

import numpy as np

from prosumer_daemon.domain.timegrid import iso_utc


@dataclass(frozen=True)
class SolveReport:
    """How one solve went. Emissions in kg, penalties in g CO₂-eq (the objective's unit),
    scored with the *exact* penalties whatever the solver optimised."""

    status: str  # optimal | time_limit | failed | infeasible | rule_based
    solver: str
    wall_s: float
    solver_s: float
    update_s: float
    emissions_kg: float
    penalties_g: dict[str, float]
    ev_departure_penalty_g: float
    objective_exact_g: float
    objective_solver_g: float | None
    mip_gap: float | None
    n_binaries: int = 0
    message: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Setpoints:
    """First-step commands. Thermal SH per room; net battery/EV power (charge > 0);
    ``p_pv_limit_kw`` is the inverter's active-power limit as a positive number, None = no limit."""

    phi_sh_kw: dict[str, float]
    p_sh_kw: float
    dhw_on: bool
    p_dhw_kw: float
    p_bat_kw: float
    p_ev_kw: float
    p_pv_limit_kw: float | None
    valid_from_utc: datetime
    valid_until_utc: datetime
    p_flex_target_kw: float | None = None  # inside a DSO window: the aggregate to hold locally
    battery_self_consumption: bool = False  # the inverter runs its own self-consumption mode
    # inside an accepted grid-limit window: the metered grid import / export the battery
    # inverter keeps at most (its grid-limit mode; None: no cap)
    p_import_cap_kw: float | None = None
    p_export_cap_kw: float | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["valid_from_utc"] = self.valid_from_utc.isoformat().replace("+00:00", "Z")
        d["valid_until_utc"] = self.valid_until_utc.isoformat().replace("+00:00", "Z")
        return d




@dataclass(frozen=True, eq=False)
class Plan:
    """Trajectories per step (inputs, length N) and per boundary (states and bounds, N + 1)."""

    controller: str
    t0_utc: datetime
    starts_utc: tuple[datetime, ...]
    dt_h: np.ndarray
    t_room_c: dict[str, np.ndarray]
    phi_sh_kw: dict[str, np.ndarray]
    p_sh_kw: np.ndarray
    t_dhw_c: np.ndarray
    z_dhw: np.ndarray
    p_dhw_kw: np.ndarray
    soc_bat_pct: np.ndarray
    p_bat_ch_kw: np.ndarray
    p_bat_ds_kw: np.ndarray
    soc_ev_pct: np.ndarray
    p_ev_ch_kw: np.ndarray
    p_ev_ds_kw: np.ndarray
    ev_connected: np.ndarray
    p_pv_kw: np.ndarray
    p_pv_forecast_kw: np.ndarray
    p_fix_kw: np.ndarray
    p_gtb_kw: np.ndarray
    p_btg_kw: np.ndarray
    ci_g_per_kwh: np.ndarray
    t_room_lo_c: dict[str, np.ndarray]
    t_room_hi_c: dict[str, np.ndarray]
    t_dhw_lo_c: np.ndarray
    t_dhw_hi_c: np.ndarray
    soc_bat_min_pct: float
    soc_ev_min_pct: float
    ev_target_soc_pct: np.ndarray  # per boundary, NaN where no departure
    setpoints: Setpoints
    report: SolveReport
    extras: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.dt_h)

    @property
    def p_flex_kw(self) -> np.ndarray:
        """Aggregate power of every asset except uncontrolled loads (the DSO's P)."""
        return self.p_gtb_kw + self.p_btg_kw - self.p_fix_kw

    def deficit_kh(self) -> dict[str, float]:
        """Planned K·h below the planning lower bounds, per room and for the tank ("dhw")."""
        dt = self.dt_h
        out = {r: float(np.sum(np.maximum(self.t_room_lo_c[r][1:] - t[1:], 0.0) * dt))
               for r, t in self.t_room_c.items()}
        out["dhw"] = float(np.sum(np.maximum(self.t_dhw_lo_c[1:] - self.t_dhw_c[1:], 0.0) * dt))
        return out

    def step_covering(self, t: datetime) -> tuple[int, datetime, datetime] | None:
        """(index, start, end) of the step that covers ``t``; None outside the plan."""
        for k, start in enumerate(self.starts_utc):
            end = start + timedelta(hours=float(self.dt_h[k]))
            if start <= t < end:
                return k, start, end
        return None

    def step_at(self, t0: datetime) -> Setpoints | None:
        """The step covering ``t0`` as setpoints, valid to the step's end (the fallback
        ladder's "previous plan" level); None when the plan does not cover ``t0``."""
        hit = self.step_covering(t0)
        if hit is None:
            return None
        k, _, end = hit
        return Setpoints(
            phi_sh_kw={r: float(v[k]) for r, v in self.phi_sh_kw.items()},
            p_sh_kw=float(self.p_sh_kw[k]), dhw_on=bool(self.z_dhw[k] >= 0.5),
            p_dhw_kw=float(self.p_dhw_kw[k]),
            p_bat_kw=float(self.p_bat_ch_kw[k] + self.p_bat_ds_kw[k]),
            p_ev_kw=float(self.p_ev_ch_kw[k] + self.p_ev_ds_kw[k]),
            p_pv_limit_kw=None, valid_from_utc=t0, valid_until_utc=end)

    def to_json_dict(self) -> dict:
        """The JSON view of ``prosumer-daemon plan`` (keys fixed by issue 2)."""
        rooms = list(self.t_room_c)
        steps = []
        for k in range(self.n):
            steps.append({
                "start": iso_utc(self.starts_utc[k]),
                "dt_h": float(self.dt_h[k]),
                "t_room_c": {r: float(self.t_room_c[r][k]) for r in rooms},
                "phi_sh_kw": {r: float(self.phi_sh_kw[r][k]) for r in rooms},
                "p_sh_kw": float(self.p_sh_kw[k]),
                "t_dhw_c": float(self.t_dhw_c[k]),
                "z_dhw": float(self.z_dhw[k]),
                "p_dhw_kw": float(self.p_dhw_kw[k]),
                "soc_bat_pct": float(self.soc_bat_pct[k]),
                "p_bat_ch_kw": float(self.p_bat_ch_kw[k]),
                "p_bat_ds_kw": float(self.p_bat_ds_kw[k]),
                "soc_ev_pct": float(self.soc_ev_pct[k]),
                "p_ev_ch_kw": float(self.p_ev_ch_kw[k]),
                "p_ev_ds_kw": float(self.p_ev_ds_kw[k]),
                "ev_connected": float(self.ev_connected[k]),
                "p_pv_kw": float(self.p_pv_kw[k]),
                "p_pv_forecast_kw": float(self.p_pv_forecast_kw[k]),
                "p_fix_kw": float(self.p_fix_kw[k]),
                "p_gtb_kw": float(self.p_gtb_kw[k]),
                "p_btg_kw": float(self.p_btg_kw[k]),
                "ci_g_per_kwh": float(self.ci_g_per_kwh[k]),
                "bounds": {
                    "t_room_c": {r: [float(self.t_room_lo_c[r][k]), float(self.t_room_hi_c[r][k])]
                                 for r in rooms},
                    "t_dhw_c": [float(self.t_dhw_lo_c[k]), float(self.t_dhw_hi_c[k])],
                    "soc_bat_min_pct": self.soc_bat_min_pct,
                    "soc_ev_min_pct": self.soc_ev_min_pct,
                },
            })
        n = self.n
        tgt = self.ev_target_soc_pct[n]
        final = {
            "time": iso_utc(self.t0_utc + timedelta(hours=float(np.sum(self.dt_h)))),
            "t_room_c": {r: float(self.t_room_c[r][n]) for r in rooms},
            "t_dhw_c": float(self.t_dhw_c[n]),
            "soc_bat_pct": float(self.soc_bat_pct[n]),
            "soc_ev_pct": float(self.soc_ev_pct[n]),
            "bounds": {
                "t_room_c": {r: [float(self.t_room_lo_c[r][n]), float(self.t_room_hi_c[r][n])]
                             for r in rooms},
                "t_dhw_c": [float(self.t_dhw_lo_c[n]), float(self.t_dhw_hi_c[n])],
                "ev_departure_soc_pct": None if np.isnan(tgt) else float(tgt),
            },
        }
        departures = [
            {"boundary": int(k),
             "time": iso_utc(self.t0_utc + timedelta(hours=float(np.sum(self.dt_h[:k])))),
             "target_soc_pct": float(self.ev_target_soc_pct[k]),
             "planned_soc_pct": float(self.soc_ev_pct[k])}
            for k in range(1, n + 1) if not np.isnan(self.ev_target_soc_pct[k])]
        return {
            "controller": self.controller,
            "t0": iso_utc(self.t0_utc),
            "report": self.report.to_dict(),
            "setpoints": self.setpoints.to_dict(),
            "steps": steps,
            "final": final,
            "ev_departures": departures,
        }
