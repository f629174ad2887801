"""EMHASS (PyPI ``emhass``) as a controller of this project's virtual testbed: a peer benchmark.

Only ``benchmarks/`` imports this module, and only in a venv that has the optional extra
``peer`` (``make peer-bench``); EMHASS is never a runtime dependency.

``EmhassController(site).make_step(state, forecasts) -> Plan`` has the controller interface of
``MpcController``: the production ``runtime.Cycle`` calls it every 15 min. Each call builds
EMHASS's inputs for a 96 × 15-min horizon from the same state and forecasts our MPC gets, runs
``emhass.optimization.Optimization.perform_naive_mpc_optim`` (EMHASS's own receding-horizon
entry point; the problem is built once and re-solved with new Parameters, as EMHASS caches it)
and maps the first step of its result onto our setpoints.

The mapping (documented in ``benchmarks/peer/README.md`` too):

- **Cost** = Σ grid import × carbon intensity: EMHASS's ``unit_load_cost`` is the carbon
  intensity in g/kWh, ``unit_prod_price`` is 0 and ``costfun="cost"`` (import only; with a zero
  production price EMHASS's ``profit`` is the same objective).
- **Rooms**: one EMHASS ``thermal_config`` deferrable load per room, continuous power (the SH
  heat pump is PWM). EMHASS's model is T⁺ = T + heating_rate·Δt·P/P_nom − cooling_constant·Δt·
  (T − T_out); ours (identified, eqn:sh_model) is T⁺ = a·T + b·φ + e_amb·T_amb + e_irr·G + c with
  φ = COP·P. Exact match: cooling_constant = (1 − a)/Δt [1/h], heating_rate = b·COP·P_nom/Δt
  [K/h at nominal power], and per room a driving temperature T_out = (e_amb·T_amb + e_irr·G +
  c)/(1 − a) that folds solar and internal gains in. EMHASS reads one outdoor-temperature
  column for every load, so ``PeerOptimization`` (below) feeds each thermal load its own
  column; nothing else of EMHASS is changed. The heat pump's 1.5 kW (electric) is split equally:
  P_nom = P_max/3 per room (EMHASS has no shared limit across deferrable loads; 0.5 kW el =
  2 kW thermal is each room's own φ_max for rooms 272/273, room 274 gets 2 of its 6 kW).
- **DHW tank**: an EMHASS ``thermal_battery`` in hot-water mode (``draw_off_demand``), on/off
  (semi-continuous, a binary on every step), ``efficiency`` = COP_DHW, nominal power
  P_max. conversion = 3600/(ρ·c·V) with ρ = 1000, c = 3.6, V = C = Δt/b [kWh/K], so
  conversion = 1/C; the draws, the constant c and the standing loss (1 − a)·T, linearised at the
  measured tank temperature, are the per-step ``draw_off_demand`` (kWh thermal), thermal_loss 0.
- **Bands** are EMHASS's hard ``min_temperatures`` / ``max_temperatures`` (state at each step
  boundary; EMHASS skips index 0). ``plan_band="true"`` (default): the comfort bands as an
  EMHASS user would enter them; ``"ours"``: our MPC's planning bands (with its back-off). A bound
  the plant cannot reach from the measured state even at full power (or cannot avoid passing
  with the heat pump off) is moved to that trajectory, so EMHASS always has a feasible plan.
- **Battery**: EMHASS's battery with our capacity, power limits, η_ch/η_ds, SOC 10–100 %, initial
  SOC measured; the terminal SOC is EMHASS's default for naive MPC (soc_final = soc_init).
- **EV**: no discharge to the house (EMHASS's EV model is a deferrable load): two continuous
  deferrable loads (the current or next session, and the one after), each with its connection
  window as start/end timesteps and, when its departure is inside the horizon, the energy to
  reach the departure target (no margin) from the SOC at its arrival, capped at what the window
  allows at full power. A session departing beyond the horizon gets no energy requirement.
- **Solver**: HiGHS through cvxpy as EMHASS configures it (1 % MIP gap, its 45-s time limit),
  one thread (two cores are shared). When EMHASS finds no integer solution it re-solves the
  continuous relaxation and marks the status ``Optimal (Relaxed)``; we count those solves
  (``SolveReport.status = "relaxed"``) and switch the DHW heater on for z ≥ 0.5.
"""

from __future__ import annotations

import asyncio
import copy
import json
import logging
import pathlib
import time
from dataclasses import dataclass
from datetime import timedelta

import numpy as np
import pandas as pd

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan, Setpoints, SolveReport
from prosumer_daemon.domain.signals import Forecasts, PlantState
from prosumer_daemon.domain.timegrid import TimeGrid
from prosumer_daemon.errors import SolverFailed
from prosumer_daemon.optimization.inputs import OcpInputs, prepare_inputs

N_STEPS = 96
DT_H = 0.25
LEASE_GRACE = timedelta(minutes=5)
EV_SESSIONS = 2  # deferrable loads for EV sessions inside one 24-h horizon


def emhass_version() -> str:
    from importlib.metadata import version

    return version("emhass")


def _optimization_class():
    from emhass.optimization import Optimization

    class PeerOptimization(Optimization):
        """EMHASS's Optimization with one outdoor-temperature column per thermal load: the
        column ``outdoor_temperature_forecast_<k>`` when ``data_opt`` has it (else EMHASS's
        shared ``outdoor_temperature_forecast``). Nothing else differs."""

        _peer_k: int | None = None

        def _get_clean_outdoor_temp(self, data_opt, n):
            k = self._peer_k
            col = f"outdoor_temperature_forecast_{k}"
            if k is not None and col in data_opt.columns:
                v = np.asarray(data_opt[col].to_numpy(float)[:n])
                return v
            return super()._get_clean_outdoor_temp(data_opt, n)

        def _add_thermal_load_constraints(self, constraints, k, data_opt, def_init_temp):
            self._peer_k = k
            try:
                return super()._add_thermal_load_constraints(constraints, k, data_opt,
                                                              def_init_temp)
            finally:
                self._peer_k = None

        def update_thermal_params(self, optim_conf, data_opt, p_load):
            super().update_thermal_params(optim_conf, data_opt, p_load)
            for k, params in self.param_thermal.items():
                col = f"outdoor_temperature_forecast_{k}"
                if params["type"] == "thermal_config" and col in data_opt.columns:
                    params["outdoor_temp"].value = data_opt[col].to_numpy(float)[
                        : self.num_timesteps]

    return PeerOptimization


def _emhass_confs(site: SiteParams, logger: logging.Logger, n_loads: int,
                  overrides: dict) -> tuple[dict, dict, dict, dict]:
    """EMHASS's three config dicts from its own defaults (config_defaults.json) and our site."""
    import emhass
    import pytz
    from emhass import utils

    root = pathlib.Path(emhass.__file__).parent
    emhass_conf = {"root_path": root, "data_path": pathlib.Path("/tmp/emhass-peer-data"),
                   "defaults_path": root / "data" / "config_defaults.json",
                   "associations_path": root / "data" / "associations.csv"}
    emhass_conf["data_path"].mkdir(parents=True, exist_ok=True)
    config = json.loads(emhass_conf["defaults_path"].read_text())
    b = site.battery
    config.update({
        "optimization_time_step": 15,
        "delta_forecast_daily": 1,
        "costfun": "cost",
        "num_threads": 1,
        "lp_solver_mip_rel_gap": 0.01,
        "set_use_pv": False,  # PV enters as the given forecast (no pvlib model chain here)
        "compute_curtailment": False,
        "inverter_is_hybrid": False,
        "set_total_pv_sell": False,
        "set_nocharge_from_grid": False,
        "set_nodischarge_to_grid": True,
        "maximum_power_from_grid": site.grid.big_m_kw * 1000.0,
        "maximum_power_to_grid": site.grid.big_m_kw * 1000.0,
        "set_use_battery": True,
        "number_of_batteries": 1,
        "battery_nominal_energy_capacity": b.capacity_kwh * 1000.0,
        "battery_charge_power_max": b.p_ch_max_kw * 1000.0,
        "battery_discharge_power_max": b.p_ds_max_kw * 1000.0,
        "battery_charge_efficiency": b.eta_ch,
        "battery_discharge_efficiency": b.eta_ds,
        "battery_minimum_state_of_charge": b.soc_min_pct / 100.0,
        "battery_maximum_state_of_charge": 1.0,
        "battery_target_state_of_charge": 0.5,
        "weight_battery_charge": 0.0,
        "weight_battery_discharge": 0.0,
        "number_of_deferrable_loads": n_loads,
        "time_zone": site.timezone,
    })
    config.update(overrides)
    params = asyncio.run(utils.build_params(emhass_conf, {}, config, logger))
    retrieve, optim, plant = utils.get_yaml_parse(copy.deepcopy(params), logger)
    retrieve["time_zone"] = pytz.timezone(site.timezone)
    return retrieve, optim, plant, emhass_conf


@dataclass(frozen=True)
class ThermalMap:
    """The EMHASS thermal parameters identified from one of our room models."""

    name: str
    cooling_constant_per_h: float
    heating_rate_k_per_h: float
    nominal_w: float
    cop: float


def room_maps(site: SiteParams) -> list[ThermalMap]:
    """Room → EMHASS ``thermal_config`` (module doc)."""
    sh = site.space_heating
    p_nom_kw = sh.p_max_kw / len(site.rooms)
    out = []
    for rm in site.rooms:
        p_kw = p_nom_kw if rm.phi_max_kw is None else min(p_nom_kw, rm.phi_max_kw / sh.cop)
        out.append(ThermalMap(name=rm.name, cooling_constant_per_h=(1.0 - rm.a) / DT_H,
                              heating_rate_k_per_h=rm.b_k_per_kw * sh.cop * p_kw / DT_H,
                              nominal_w=p_kw * 1000.0, cop=sh.cop))
    return out


def tank_capacity_kwh_per_k(site: SiteParams) -> float:
    return DT_H / site.dhw.b_k_per_kw


@dataclass
class EvLoad:
    start: int = 0
    end: int = 0
    hours: float = 0.0  # at nominal power


def ev_loads(site: SiteParams, x: OcpInputs, target_pct: np.ndarray) -> list[EvLoad]:
    """The EV sessions in the horizon as deferrable loads (module doc). ``target_pct`` on the
    97 boundaries (NaN where no departure), without our MPC's margin."""
    ev = site.ev
    conn = x.ev_avail >= 0.5
    loads: list[EvLoad] = []
    soc = x.soc_ev0_pct
    k = 0
    while k < N_STEPS and len(loads) < EV_SESSIONS:
        if not conn[k]:
            soc -= x.ev_drive_pct[k]
            k += 1
            continue
        start = k
        while k < N_STEPS and conn[k]:
            k += 1
        end = k  # window [start, end)
        tgt = target_pct[end] if end <= N_STEPS else np.nan
        load = EvLoad(start=start, end=end)
        if np.isfinite(tgt) and tgt > soc:
            e_kwh = (tgt - soc) / 100.0 * ev.capacity_kwh / ev.eta_ch
            e_kwh = min(e_kwh, ev.p_ch_max_kw * DT_H * (end - start) * 0.999)
            load.hours = e_kwh / ev.p_ch_max_kw
            soc = tgt
        loads.append(load)
    while len(loads) < EV_SESSIONS:
        loads.append(EvLoad())
    return loads


def _free_and_full(a: float, gain: float, w: np.ndarray, t0: float) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    """States on the boundaries 0..N-1 with the source off and at full power: T⁺ = aT + u + w."""
    free = np.empty(N_STEPS)
    full = np.empty(N_STEPS)
    free[0] = full[0] = t0
    for k in range(N_STEPS - 1):
        free[k + 1] = a * free[k] + w[k]
        full[k + 1] = a * full[k] + gain + w[k]
    return free, full


def _bounds(lo: np.ndarray, hi: np.ndarray, free: np.ndarray, full: np.ndarray
            ) -> tuple[list[float], list[float], int]:
    """EMHASS's hard bounds on boundaries 0..N-1, moved where no plan can keep them; returns
    also how many bounds were moved."""
    lo_e = np.minimum(lo[:N_STEPS], full - 1e-3)
    hi_e = np.maximum(hi[:N_STEPS], free + 1e-3)
    hi_e = np.maximum(hi_e, lo_e + 1e-3)
    moved = int(np.sum(lo_e < lo[:N_STEPS] - 1e-9) + np.sum(hi_e > hi[:N_STEPS] + 1e-9))
    return [float(v) for v in lo_e], [float(v) for v in hi_e], moved


class EmhassController:
    """EMHASS as the cycle's controller (module doc)."""

    name = "emhass"

    def __init__(self, site: SiteParams, *, plan_band: str = "true",
                 emhass_overrides: dict | None = None, log_level: int = logging.ERROR):
        if plan_band not in ("true", "ours"):
            raise ValueError("plan_band must be 'true' or 'ours'")
        self.site, self.plan_band = site, plan_band
        self.grid = TimeGrid((15,) * N_STEPS, base_min=site.model_dt_min)
        self.rooms = room_maps(site)
        self.n_rooms = len(self.rooms)
        self.k_dhw = self.n_rooms
        self.k_ev = [self.n_rooms + 1 + i for i in range(EV_SESSIONS)]
        n_loads = self.n_rooms + 1 + EV_SESSIONS
        self.logger = logging.getLogger("emhass-peer")
        self.logger.setLevel(log_level)
        if not self.logger.handlers:
            self.logger.addHandler(logging.NullHandler())
        self.logger.propagate = False
        retrieve, optim, plant, emhass_conf = _emhass_confs(site, self.logger, n_loads,
                                                            emhass_overrides or {})
        d = site.dhw
        c_tank = tank_capacity_kwh_per_k(site)
        noms = [m.nominal_w for m in self.rooms] + [d.p_max_kw * 1000.0] + \
            [site.ev.p_ch_max_kw * 1000.0] * EV_SESSIONS
        optim.update({
            "nominal_power_of_deferrable_loads": noms,
            "minimum_power_of_deferrable_loads": [0.0] * n_loads,
            "operating_hours_of_each_deferrable_load": [0.0] * n_loads,
            "start_timesteps_of_each_deferrable_load": [0] * n_loads,
            "end_timesteps_of_each_deferrable_load": [0] * n_loads,
            "treat_deferrable_load_as_semi_cont": [False] * self.n_rooms + [True]
            + [False] * EV_SESSIONS,
            "set_deferrable_load_single_constant": [False] * n_loads,
            "set_deferrable_startup_penalty": [0.0] * n_loads,
            "deferrable_load_max_cost": [0.0] * n_loads,
            "set_deferrable_max_startups": [0] * n_loads,
            "def_minimum_on_time": [0] * n_loads,
            "def_minimum_off_time": [0] * n_loads,
            "is_electric_load": [True] * n_loads,
            "cost_forecast_per_deferrable_load": [None] * n_loads,
        })
        cfg = []
        for m in self.rooms:
            cfg.append({"thermal_config": {
                "heating_rate": m.heating_rate_k_per_h,
                "cooling_constant": m.cooling_constant_per_h,
                "start_temperature": 21.0, "min_temperatures": [], "max_temperatures": [],
                "sense": "heat"}})
        cfg.append({"thermal_battery": {
            "volume": c_tank, "density": 1000.0, "heat_capacity": 3.6, "efficiency": d.cop,
            "thermal_loss": 0.0, "start_temperature": 50.0, "draw_off_demand": [0.0] * N_STEPS,
            "min_temperatures": [45.0] * N_STEPS, "max_temperatures": [60.0] * N_STEPS,
            "sense": "heat"}})
        cfg += [{} for _ in range(EV_SESSIONS)]
        optim["def_load_config"] = cfg
        self.optim_conf = optim
        # built at the first step, once the configs hold that step's start temperatures
        # (EMHASS reads them into its Parameters when it builds the problem)
        self._make_opt = lambda: _optimization_class()(
            retrieve, optim, plant, "unit_load_cost", "unit_prod_price", "cost", emhass_conf,
            self.logger, num_timesteps=N_STEPS)
        self.opt = None
        self.var_pv = retrieve["sensor_power_photovoltaics"]
        self.var_load = retrieve["sensor_power_load_no_var_loads"]
        self.tz = retrieve["time_zone"]
        self.stats: dict = {"solves": 0, "relaxed": 0, "incumbent": 0, "failed": 0,
                            "bounds_moved": 0, "solve_s": []}

    # --- inputs ------------------------------------------------------------------------------

    def _bands(self, x: OcpInputs, fc: Forecasts):
        """Room and tank bands on the 97 boundaries: the true bands or our planning bands."""
        if self.plan_band == "ours":
            return x.t_room_lo_c, x.t_room_hi_c, x.t_dhw_lo_c, x.t_dhw_hi_c
        from prosumer_daemon.domain.bands import bands_at

        times = self.grid.boundaries(fc.t0_utc)
        rl, rh = zip(*(bands_at(rm.band, times, self.site.timezone) for rm in self.site.rooms),
                     strict=True)
        dl, dh = bands_at(self.site.dhw.band, times, self.site.timezone)
        return np.array(rl), np.array(rh), np.asarray(dl), np.asarray(dh)

    def _configure(self, state: PlantState, fc: Forecasts):
        site, x = self.site, prepare_inputs(self.site, self.grid, state, fc)
        r_lo, r_hi, d_lo, d_hi = self._bands(x, fc)
        index = pd.DatetimeIndex(self.grid.starts(fc.t0_utc)).tz_convert(self.tz)
        data = pd.DataFrame(index=index)
        data.index.freq = pd.Timedelta(minutes=15)
        data["unit_load_cost"] = x.ci_g_per_kwh
        data["unit_prod_price"] = 0.0
        data["outdoor_temperature_forecast"] = np.asarray(fc.t_amb_c[:N_STEPS], float)
        p_pv = pd.Series(-x.p_pv_hat_kw * 1000.0, index=index)
        p_load = pd.Series(x.p_fix_kw * 1000.0, index=index)
        data[self.var_pv] = p_pv.to_numpy()
        data[self.var_load + "_positive"] = p_load.to_numpy()
        cfg = self.optim_conf["def_load_config"]
        moved = 0
        for i, (rm, m) in enumerate(zip(site.rooms, self.rooms, strict=True)):
            w = x.w_room[i]
            data[f"outdoor_temperature_forecast_{i}"] = w / (1.0 - rm.a)
            free, full = _free_and_full(rm.a, rm.b_k_per_kw * m.cop * m.nominal_w / 1000.0, w,
                                        float(x.t_room0_c[i]))
            lo, hi, mv = _bounds(r_lo[i], r_hi[i], free, full)
            moved += mv
            hc = cfg[i]["thermal_config"]
            hc.update(start_temperature=float(x.t_room0_c[i]), min_temperatures=lo,
                      max_temperatures=hi)
        d = site.dhw
        c_tank = tank_capacity_kwh_per_k(site)
        t0 = float(x.t_dhw0_c)
        demand = c_tank * ((1.0 - d.a) * t0 - x.w_dhw)
        # the tank as EMHASS will predict it (linear loss at t0), for the reachability check
        w_lin = (d.a - 1.0) * t0 + x.w_dhw
        free, full = _free_and_full(1.0, d.b_k_per_kw * d.cop * d.p_max_kw, w_lin, t0)
        lo, hi, mv = _bounds(d_lo, d_hi, free, full)
        moved += mv
        cfg[self.k_dhw]["thermal_battery"].update(
            start_temperature=t0, draw_off_demand=[float(v) for v in demand],
            min_temperatures=lo, max_temperatures=hi)
        tgt = np.full(N_STEPS + 1, np.nan)
        base_tgt = np.asarray(fc.ev_departure_soc_pct[: N_STEPS + 1], float)
        tgt[1:] = base_tgt[1:]
        evs = ev_loads(site, x, tgt)
        n_loads = len(cfg)
        hours = [0.0] * n_loads
        start = [0] * n_loads
        end = [0] * n_loads
        for k, ev in zip(self.k_ev, evs, strict=True):
            hours[k], start[k], end[k] = ev.hours, ev.start, ev.end
        self.stats["bounds_moved"] += moved
        return x, data, p_pv, p_load, hours, start, end

    # --- the controller interface ------------------------------------------------------------

    def make_step(self, state: PlantState, forecasts: Forecasts) -> Plan:
        t_start = time.perf_counter()
        x, data, p_pv, p_load, hours, start, end = self._configure(state, forecasts)
        if self.opt is None:
            self.opt = self._make_opt()
        t_solve = time.perf_counter()
        res = self.opt.perform_naive_mpc_optim(
            data, p_pv, p_load, N_STEPS, soc_init=x.soc_bat0_pct / 100.0, soc_final=None,
            def_total_hours=hours, def_start_timestep=start, def_end_timestep=end)
        wall = time.perf_counter() - t_start
        solver_s = time.perf_counter() - t_solve
        status = str(self.opt.optim_status)
        self.stats["solves"] += 1
        self.stats["solve_s"].append(wall)
        if "P_grid_pos" not in res.columns and "P_grid" not in res.columns:
            self.stats["failed"] += 1
            raise SolverFailed(f"EMHASS returned status {status}",
                               SolveReport(status="failed", solver="EMHASS/HiGHS", wall_s=wall,
                                           solver_s=solver_s, update_s=0.0,
                                           emissions_kg=float("nan"), penalties_g={},
                                           ev_departure_penalty_g=0.0,
                                           objective_exact_g=float("nan"),
                                           objective_solver_g=None, mip_gap=None,
                                           message=status))
        if "Relaxed" in status:
            self.stats["relaxed"] += 1
            ours = "relaxed"
        elif "Incumbent" in status:
            self.stats["incumbent"] += 1
            ours = "time_limit"
        else:
            ours = "optimal"
        return self._plan(x, res, wall, solver_s, ours, status)

    def _plan(self, x: OcpInputs, res: pd.DataFrame, wall: float, solver_s: float,
              status: str, raw_status: str) -> Plan:
        site, grid = self.site, self.grid
        n = N_STEPS
        names = site.room_names

        def col(name: str, default: float = 0.0) -> np.ndarray:
            return (res[name].to_numpy(float) if name in res.columns
                    else np.full(n, default))

        p_def = [col(f"P_deferrable{k}") / 1000.0 for k in range(len(self.optim_conf[
            "def_load_config"]))]
        phi = np.array([p_def[i] * self.rooms[i].cop for i in range(self.n_rooms)])
        z = np.clip(p_def[self.k_dhw] / site.dhw.p_max_kw, 0.0, 1.0)
        p_ev = sum(p_def[k] for k in self.k_ev)
        p_batt = -col("P_batt") / 1000.0  # EMHASS: discharge > 0; ours: charge > 0
        p_bat_ch, p_bat_ds = np.maximum(p_batt, 0.0), np.minimum(p_batt, 0.0)
        p_gtb = col("P_grid_pos") / 1000.0
        p_btg = col("P_grid_neg") / 1000.0

        def states(prefix: str, k: int, x0: float) -> np.ndarray:
            v = col(f"{prefix}{k}", np.nan)
            out = np.empty(n + 1)
            out[:n] = v
            out[n] = v[-1]
            out[0] = x0
            return out

        t_room = {r: states("predicted_temp_heater", i, float(x.t_room0_c[i]))
                  for i, r in enumerate(names)}
        t_dhw = states("predicted_temp_heater", self.k_dhw, float(x.t_dhw0_c))
        soc = col("SOC_opt", np.nan) * 100.0
        soc_b = np.empty(n + 1)
        soc_b[0] = x.soc_bat0_pct
        soc_b[1:] = soc
        soc_e = np.full(n + 1, x.soc_ev0_pct)
        dhw_on = bool(z[0] >= 0.5)
        t0 = x.t0_utc
        sp = Setpoints(
            phi_sh_kw={r: float(phi[i, 0]) for i, r in enumerate(names)},
            p_sh_kw=float(phi[:, 0].sum() / site.space_heating.cop), dhw_on=dhw_on,
            p_dhw_kw=float(site.dhw.p_max_kw if dhw_on else 0.0),
            p_bat_kw=float(p_batt[0]), p_ev_kw=float(p_ev[0]) if x.ev_avail[0] >= 0.5 else 0.0,
            p_pv_limit_kw=None, valid_from_utc=t0,
            valid_until_utc=t0 + timedelta(hours=DT_H) + LEASE_GRACE)
        emis = float(np.sum(x.ci_g_per_kwh * p_gtb * DT_H)) / 1000.0
        report = SolveReport(status=status, solver="EMHASS/HiGHS", wall_s=wall,
                             solver_s=solver_s, update_s=max(wall - solver_s, 0.0),
                             emissions_kg=emis, penalties_g={}, ev_departure_penalty_g=0.0,
                             objective_exact_g=emis * 1000.0, objective_solver_g=None,
                             mip_gap=None, message=raw_status)
        return Plan(
            controller=self.name, t0_utc=t0, starts_utc=tuple(grid.starts(t0)),
            dt_h=grid.dt_h, t_room_c=t_room, phi_sh_kw={r: phi[i] for i, r in enumerate(names)},
            p_sh_kw=phi.sum(axis=0) / site.space_heating.cop, t_dhw_c=t_dhw, z_dhw=z,
            p_dhw_kw=site.dhw.p_max_kw * z, soc_bat_pct=soc_b, p_bat_ch_kw=p_bat_ch,
            p_bat_ds_kw=p_bat_ds, soc_ev_pct=soc_e, p_ev_ch_kw=p_ev, p_ev_ds_kw=np.zeros(n),
            ev_connected=x.ev_avail, p_pv_kw=x.p_pv_hat_kw, p_pv_forecast_kw=x.p_pv_hat_kw,
            p_fix_kw=x.p_fix_kw, p_gtb_kw=p_gtb, p_btg_kw=p_btg, ci_g_per_kwh=x.ci_g_per_kwh,
            t_room_lo_c={r: x.t_room_lo_c[i] for i, r in enumerate(names)},
            t_room_hi_c={r: x.t_room_hi_c[i] for i, r in enumerate(names)},
            t_dhw_lo_c=x.t_dhw_lo_c, t_dhw_hi_c=x.t_dhw_hi_c,
            soc_bat_min_pct=site.battery.soc_min_pct, soc_ev_min_pct=site.ev.soc_min_pct,
            ev_target_soc_pct=x.ev_target_pct, setpoints=sp, report=report)


def describe(ctl: EmhassController) -> dict:
    """The EMHASS parameters identified from the site model (for the benchmark's JSON)."""
    site = ctl.site
    return {
        "rooms": {m.name: {"cooling_constant_per_h": m.cooling_constant_per_h,
                           "heating_rate_k_per_h": m.heating_rate_k_per_h,
                           "nominal_power_w": m.nominal_w, "cop": m.cop,
                           "outdoor_temperature": "(e_amb*T_amb + e_irr*G + c)/(1 - a) per room"}
                  for m in ctl.rooms},
        "dhw": {"type": "thermal_battery (draw_off_demand)",
                "volume_kwh_per_k": tank_capacity_kwh_per_k(site), "density": 1000.0,
                "heat_capacity": 3.6, "efficiency": site.dhw.cop,
                "nominal_power_w": site.dhw.p_max_kw * 1000.0, "semi_continuous": True},
        "ev": {"deferrable_loads": EV_SESSIONS, "nominal_power_w": site.ev.p_ch_max_kw * 1000.0,
               "discharge": False},
        "battery": {"capacity_wh": site.battery.capacity_kwh * 1000.0,
                    "soc_min": site.battery.soc_min_pct / 100.0, "soc_max": 1.0,
                    "soc_final": "soc_init (EMHASS naive-MPC default)"},
        "cost": "costfun=cost, unit_load_cost = carbon intensity g/kWh, unit_prod_price = 0",
        "bands": ctl.plan_band,
    }
