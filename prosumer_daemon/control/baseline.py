"""The paper's rule-based benchmark (DESIGN §7), with the same interface as the MPC.

Its parameters are fixed by the paper and DESIGN §7 and are not to be tuned:
- SH: the heat pump runs at full power for the rooms at or below their lower bound + 0.2 K and stops
  for a room at lower bound + 0.7 K (never heats a room at or above its upper bound); full thermal
  power COP·P_max is shared equally among the rooms calling for heat (capped by a room's φ_max);
- DHW: heats below 55 °C until 60 °C (the paper's benchmark band);
- EV: charges at full power from arrival until full, then a hysteresis keeps SOC ≥ SOC_min
  (charge below SOC_min, stop at SOC_min + 5 %);
- battery: charges with all PV production (up to its limits), at other times discharges only to
  cover the other loads, never charges from the grid. This follows DESIGN §7 word for word: while
  PV produces, the battery takes that production even when loads draw from the grid.

``RuleBasedController(site, self_consumption=True)`` is the second fixed baseline
(``selfconsumption``, DESIGN §7 as amended): the same SH/DHW/EV rules, the battery left to the
inverter's own self-consumption mode (``Setpoints.battery_self_consumption``: it charges from the
PV surplus and covers the net demand on the measured meter, never from the grid); its plan
predicts the battery that way on the forecasts.

``make_step`` predicts the rules over the horizon on the base grid with the controller models, so
the returned Plan is a real trajectory; only the first step's switching decisions are kept in the
controller's memory. It is also the daemon's fallback controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import timedelta

import numpy as np

from prosumer_daemon.domain.bands import bands_at
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan, Setpoints, SolveReport
from prosumer_daemon.domain.signals import Forecasts, PlantState
from prosumer_daemon.errors import InputError
from prosumer_daemon.models.assets import (
    dhw_disturbance_k,
    room_disturbance_k,
    storage_coefficients,
)

SH_ON_ABOVE_LO_K = 0.2
SH_OFF_ABOVE_LO_K = 0.7
DHW_ON_BELOW_C = 55.0
DHW_OFF_AT_C = 60.0
EV_HOLD_BAND_PCT = 5.0
FULL_PCT = 99.9


@dataclass(frozen=True)
class RuleMemory:
    """Hysteresis states carried from one cycle to the next."""

    sh_on: tuple[bool, ...]
    dhw_on: bool
    ev_mode: str  # "full" (to full after arrival), "hold", "hold_charging" or "away"
    ev_was_connected: bool


class RuleBasedController:
    """The paper's benchmark controller; ``make_step(state, forecasts) -> Plan``."""

    name = "baseline"

    def __init__(self, site: SiteParams, horizon_steps: int | None = None,
                 self_consumption: bool = False):
        self.site = site
        self.self_consumption = self_consumption
        self.name = "selfconsumption" if self_consumption else "baseline"
        self.horizon_steps = horizon_steps
        self.memory: RuleMemory | None = None

    def reset(self) -> None:
        self.memory = None

    def _initial_memory(self) -> RuleMemory:
        return RuleMemory(sh_on=tuple(False for _ in self.site.rooms), dhw_on=False,
                          ev_mode="away", ev_was_connected=False)

    def make_step(self, state: PlantState, forecasts: Forecasts) -> Plan:
        site = self.site
        missing = [r.name for r in site.rooms if r.name not in state.t_room_c]
        if missing:
            raise InputError(f"state.t_room_c has no value for room(s) {missing}")
        values = [state.t_room_c[r.name] for r in site.rooms]
        values += [state.t_dhw_c, state.soc_bat_pct, state.soc_ev_pct]
        if not all(np.isfinite(values)):
            raise InputError("state has a value that is not a finite number")
        if forecasts.dt_base_min != site.model_dt_min:
            raise InputError(f"forecasts use a {forecasts.dt_base_min}-min step; the site models "
                             f"need {site.model_dt_min} min")
        n = forecasts.n if self.horizon_steps is None else min(self.horizon_steps, forecasts.n)
        if n < 1:
            raise InputError("the rule-based controller needs at least one forecast step")
        dt_h = site.model_dt_min / 60.0
        step = timedelta(minutes=site.model_dt_min)
        t0 = forecasts.t0_utc
        times = [t0 + i * step for i in range(n + 1)]
        names = site.room_names
        r_lo = np.array([bands_at(r.band, times, site.timezone)[0] for r in site.rooms])
        r_hi = np.array([bands_at(r.band, times, site.timezone)[1] for r in site.rooms])
        d_lo, d_hi = bands_at(site.dhw.band, times, site.timezone)
        w_room = np.array([room_disturbance_k(r, forecasts.t_amb_c[:n], forecasts.ghi_w_per_m2[:n])
                           for r in site.rooms])
        w_dhw = dhw_disturbance_k(site.dhw, forecasts.dhw_draw_l[:n], forecasts.t_amb_c[:n])
        bat_c = storage_coefficients(site.battery, dt_h)
        ev_c = storage_coefficients(site.ev, dt_h)

        nr = len(site.rooms)
        t_room = np.zeros((nr, n + 1))
        t_room[:, 0] = [state.t_room_c[r] for r in names]
        phi = np.zeros((nr, n))
        t_dhw = np.zeros(n + 1)
        t_dhw[0] = state.t_dhw_c
        z = np.zeros(n)
        soc_b = np.zeros(n + 1)
        soc_b[0] = min(max(state.soc_bat_pct, 0.0), 100.0)
        soc_e = np.zeros(n + 1)
        soc_e[0] = min(max(state.soc_ev_pct, 0.0), 100.0)
        bat_ch, bat_ds, ev_ch, ev_ds = (np.zeros(n) for _ in range(4))
        conn = np.asarray(forecasts.ev_connected[:n], float) >= 0.5
        if n:
            conn[0] = state.ev_connected
        mem = self.memory or self._initial_memory()
        first_mem = mem
        phi_full = site.space_heating.cop * site.space_heating.p_max_kw
        for k in range(n):
            # space heating hysteresis per room
            sh = list(mem.sh_on)
            for i in range(nr):
                t, lo, hi = t_room[i, k], r_lo[i, k], r_hi[i, k]
                if t >= hi or t >= lo + SH_OFF_ABOVE_LO_K:
                    sh[i] = False
                elif t <= lo + SH_ON_ABOVE_LO_K:
                    sh[i] = True
            calling = [i for i in range(nr) if sh[i]]
            if calling:
                share = phi_full / len(calling)
                for i in calling:
                    cap = site.rooms[i].phi_max_kw
                    phi[i, k] = share if cap is None else min(share, cap)
            for i, rm in enumerate(site.rooms):
                t_room[i, k + 1] = rm.a * t_room[i, k] + rm.b_k_per_kw * phi[i, k] + w_room[i, k]
            # DHW hysteresis
            dhw_on = mem.dhw_on
            if t_dhw[k] >= DHW_OFF_AT_C:
                dhw_on = False
            elif t_dhw[k] < DHW_ON_BELOW_C:
                dhw_on = True
            z[k] = 1.0 if dhw_on else 0.0
            d = site.dhw
            t_dhw[k + 1] = d.a * t_dhw[k] + d.b_k_per_kw * d.cop * d.p_max_kw * z[k] + w_dhw[k]
            # EV: full power from arrival until full, then hold SOC_min with hysteresis
            ev_mode = mem.ev_mode
            if conn[k] and not mem.ev_was_connected:
                ev_mode = "full"
            if not conn[k]:
                ev_mode = "away"
            p_ev = 0.0
            if ev_mode == "full":
                if soc_e[k] >= FULL_PCT:
                    ev_mode = "hold"
                else:
                    p_ev = site.ev.p_ch_max_kw
            if ev_mode == "hold" and soc_e[k] < site.ev.soc_min_pct:
                ev_mode = "hold_charging"
            if ev_mode == "hold_charging":
                if soc_e[k] >= site.ev.soc_min_pct + EV_HOLD_BAND_PCT:
                    ev_mode = "hold"
                else:
                    p_ev = site.ev.p_ch_max_kw
            room_ev = max((100.0 - ev_c.a * soc_e[k]) / ev_c.b_ch_pct_per_kw, 0.0)
            ev_ch[k] = min(p_ev, room_ev)
            soc_e[k + 1] = (ev_c.a * soc_e[k] + ev_c.b_ch_pct_per_kw * ev_ch[k]
                            - 100.0 * forecasts.ev_drive_kwh[k] / site.ev.capacity_kwh)
            # battery: store all PV production; otherwise cover the other loads
            p_pv = float(forecasts.p_pv_kw[k])
            other = (phi[:, k].sum() / site.space_heating.cop + d.p_max_kw * z[k] + ev_ch[k]
                     + float(forecasts.p_fix_kw[k]))
            b = site.battery
            if self.self_consumption:  # the inverter's mode: surplus in, net demand out
                room_b = max((100.0 - bat_c.a * soc_b[k]) / bat_c.b_ch_pct_per_kw, 0.0)
                avail = max(bat_c.a * soc_b[k] / bat_c.b_ds_pct_per_kw, 0.0)
                rest = other + p_pv
                bat_ch[k] = min(max(-rest, 0.0), b.p_ch_max_kw, room_b)
                bat_ds[k] = -min(max(rest, 0.0), b.p_ds_max_kw, avail)
            elif p_pv < 0.0:
                room_b = max((100.0 - bat_c.a * soc_b[k]) / bat_c.b_ch_pct_per_kw, 0.0)
                bat_ch[k] = min(-p_pv, b.p_ch_max_kw, room_b)
            else:
                avail = max((bat_c.a * soc_b[k] - b.soc_min_pct) / bat_c.b_ds_pct_per_kw, 0.0)
                bat_ds[k] = -min(other, b.p_ds_max_kw, avail)
            soc_b[k + 1] = (bat_c.a * soc_b[k] + bat_c.b_ch_pct_per_kw * bat_ch[k]
                            + bat_c.b_ds_pct_per_kw * bat_ds[k])
            mem = RuleMemory(sh_on=tuple(sh), dhw_on=dhw_on, ev_mode=ev_mode,
                             ev_was_connected=bool(conn[k]))
            if k == 0:
                first_mem = mem
        self.memory = first_mem

        p_sh = phi.sum(axis=0) / site.space_heating.cop
        p_dhw = site.dhw.p_max_kw * z
        p_pv = np.asarray(forecasts.p_pv_kw[:n], float)
        p_fix = np.asarray(forecasts.p_fix_kw[:n], float)
        net = p_sh + p_dhw + bat_ch + bat_ds + ev_ch + ev_ds + p_pv + p_fix
        p_gtb, p_btg = np.maximum(net, 0.0), np.minimum(net, 0.0)
        ci = np.asarray(forecasts.ci_g_per_kwh[:n], float)
        emissions_kg = float(np.sum(ci * p_gtb * dt_h)) / 1000.0
        report = SolveReport(status="rule_based", solver="rules", wall_s=0.0, solver_s=0.0,
                             update_s=0.0, emissions_kg=emissions_kg, penalties_g={},
                             ev_departure_penalty_g=0.0, objective_exact_g=emissions_kg * 1000.0,
                             objective_solver_g=None, mip_gap=None)
        sp = Setpoints(
            phi_sh_kw={nm: float(phi[i, 0]) for i, nm in enumerate(names)},
            p_sh_kw=float(p_sh[0]), dhw_on=bool(z[0] > 0.5), p_dhw_kw=float(p_dhw[0]),
            p_bat_kw=float(bat_ch[0] + bat_ds[0]), p_ev_kw=float(ev_ch[0] + ev_ds[0]),
            p_pv_limit_kw=None, valid_from_utc=t0,
            valid_until_utc=t0 + step + timedelta(minutes=5),
            battery_self_consumption=self.self_consumption,
        )
        tgt = np.full(n + 1, np.nan)
        m = min(len(forecasts.ev_departure_soc_pct), n + 1)
        tgt[:m] = forecasts.ev_departure_soc_pct[:m]
        return Plan(
            controller=self.name, t0_utc=t0, starts_utc=tuple(times[:-1]),
            dt_h=np.full(n, dt_h),
            t_room_c={nm: t_room[i] for i, nm in enumerate(names)},
            phi_sh_kw={nm: phi[i] for i, nm in enumerate(names)},
            p_sh_kw=p_sh, t_dhw_c=t_dhw, z_dhw=z, p_dhw_kw=p_dhw,
            soc_bat_pct=soc_b, p_bat_ch_kw=bat_ch, p_bat_ds_kw=bat_ds,
            soc_ev_pct=soc_e, p_ev_ch_kw=ev_ch, p_ev_ds_kw=ev_ds,
            ev_connected=conn.astype(float), p_pv_kw=p_pv, p_pv_forecast_kw=p_pv, p_fix_kw=p_fix,
            p_gtb_kw=p_gtb, p_btg_kw=p_btg, ci_g_per_kwh=ci,
            t_room_lo_c={nm: r_lo[i] for i, nm in enumerate(names)},
            t_room_hi_c={nm: r_hi[i] for i, nm in enumerate(names)},
            t_dhw_lo_c=d_lo, t_dhw_hi_c=d_hi,
            soc_bat_min_pct=site.battery.soc_min_pct, soc_ev_min_pct=site.ev.soc_min_pct,
            ev_target_soc_pct=tgt, setpoints=sp, report=report,
        )

