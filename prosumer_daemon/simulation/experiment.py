"""The virtual experiment: controllers in closed loop with the digital twin in accelerated time.

Flow (issue 3, DESIGN §7):
1. history — the twin runs from ``history_start`` to ``start`` under the rule-based controller (the
   building's existing controller), recording what a historian would hold;
2. identification — the controller's room and tank models, COPs and DHW power are fitted on that
   history (never copied from the twin); a fit that fails keeps the site file's values, reported;
3. test period — every controller starts from a copy of the same twin at ``start`` and runs one
   15-min cycle after the other: measure → forecast → ``make_step`` → setpoints → twin step.
   ``mpc`` gets realistic forecasts (weather issued every 12 h with growing error, load and DHW
   persistence, PV regression), ``perfect`` the same MPC with the true future of every input,
   ``baseline`` the paper's rule-based benchmark.

A failed MPC solve falls back to the previous plan's step (while it covers t0), then to the
rule-based controller, and the level is recorded. Reads only shipped data and the given configs.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import datetime, timedelta

import numpy as np
import pandas as pd

from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.domain.bands import bands_at
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan, Setpoints
from prosumer_daemon.domain.signals import EvSession, Forecasts, PlantState
from prosumer_daemon.errors import SolveError
from prosumer_daemon.forecasting.builder import (
    ForecastBuilder,
    ForecastSettings,
    History,
    forecasts_from,
)
from prosumer_daemon.identification.thermal import identify_room, identify_tank
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.simulation.flex_experiment import FlexAgent, flex_kpis, flex_summary
from prosumer_daemon.simulation.kpis import EvDeparture, kpis
from prosumer_daemon.simulation.reference_data import (
    DATA_START_UTC,
    load_ev_sessions,
    load_inputs,
)
from prosumer_daemon.simulation.scenario_config import Scenario
from prosumer_daemon.simulation.twin import DigitalTwin, StepRecord, TwinCommand, TwinParams

STEP = timedelta(minutes=15)
CONTROLLERS = ("mpc", "baseline", "perfect")


@dataclass
class RunResult:
    controller: str
    timeseries: pd.DataFrame
    kpis: dict
    departures: list[EvDeparture]
    wall_s: float
    flex: list[dict] | None = None


@dataclass
class Identified:
    site: SiteParams
    report: dict


class PerfectForecasts:
    """The true future of every input (the ``perfect`` controller): weather, load and draws
    from the inputs table, PV from the twin, EV sessions with their real trips."""

    def __init__(self, site: SiteParams, settings: ForecastSettings, seed: int,
                 inputs: pd.DataFrame, sessions: list[EvSession], twin: DigitalTwin):
        self.fb = ForecastBuilder(site, settings, seed, inputs, sessions)
        self.site, self.inputs, self.twin = site, inputs, twin
        self.target = self.fb.target

    def _truth(self, t0: datetime, col: str) -> np.ndarray:
        i = self.inputs.index.get_loc(pd.Timestamp(t0))
        return self.inputs[col].to_numpy(float)[i: i + self.fb.n]

    def build(self, t0: datetime, hist: History | None = None) -> Forecasts:
        n = self.fb.n
        ci = self.fb.carbon.forecast(t0, self.inputs["ci_g_per_kwh"], n)
        return forecasts_from(self.site, t0, self._truth(t0, "t_amb_c"),
                              self._truth(t0, "ghi_w_per_m2"), ci, self._truth(t0, "p_fix_kw"),
                              -self.twin.pv_available_kw(t0, n), self._truth(t0, "dhw_draw_l"),
                              self.fb.ev(t0, trip_kwh=lambda s: s.trip_kwh))


def forecaster(name: str, site: SiteParams, scn: Scenario, inputs: pd.DataFrame,
               sessions: list[EvSession], twin: DigitalTwin):
    """The forecast builder of controller ``name`` (``perfect``: the truth)."""
    if name == "perfect":
        return PerfectForecasts(site, scn.forecasts, scn.seed, inputs, sessions, twin)
    return ForecastBuilder(site, scn.forecasts, scn.seed, inputs, sessions)


def state_from(meas) -> PlantState:
    return PlantState(t_room_c=dict(meas.t_room_c), t_dhw_c=meas.t_dhw_avg_c,
                      soc_bat_pct=meas.soc_bat_pct, soc_ev_pct=meas.soc_ev_pct,
                      ev_connected=bool(meas.ev_connected))


def command_from(sp: Setpoints, grid_target_mode: bool = True) -> TwinCommand:
    """The twin's command; ``grid_target_mode`` False: the battery follows its 15-min setpoint
    during DSO windows too (no local grid-target loop)."""
    return TwinCommand(phi_sh_kw=dict(sp.phi_sh_kw), dhw_on=sp.dhw_on, p_bat_kw=sp.p_bat_kw,
                       p_ev_kw=sp.p_ev_kw, p_pv_limit_kw=sp.p_pv_limit_kw,
                       p_flex_target_kw=sp.p_flex_target_kw if grid_target_mode else None)


class LoopController:
    """A controller with the fallback ladder: its own plan → previous plan's step → rules."""

    def __init__(self, name: str, site: SiteParams, flex_requests=(), random_dso=None):
        self.name = name
        self.rules = RuleBasedController(site)
        self.main = self.rules if name == "baseline" else MpcController(site)
        self.last_plan: Plan | None = None
        wants = bool(flex_requests) or random_dso is not None
        self.flex = (FlexAgent(site, self.main, list(flex_requests), random_dso=random_dso,
                               check_rejections=random_dso is not None)
                     if wants and self.main is not self.rules else None)

    def decide(self, state: PlantState, fc: Forecasts) -> tuple[Setpoints, str, float, str]:
        t = time.perf_counter()
        if self.main is self.rules:
            plan = self.rules.make_step(state, fc)
            return plan.setpoints, "baseline", time.perf_counter() - t, plan.report.status
        try:
            plan = self.main.make_step(state, fc)
            if self.flex is not None:
                plan = self.flex.after_plan(state, fc, plan)
            self.last_plan = plan
            return plan.setpoints, "mpc", plan.report.wall_s, plan.report.status
        except SolveError as err:
            status = f"failed: {err}"
            if self.flex is not None:
                self.flex.service.abort(fc.t0_utc, f"MPC failed: {err}")
        if self.last_plan is not None:
            sp = self.last_plan.step_at(fc.t0_utc)
            if sp is not None:
                return sp, "previous_plan", time.perf_counter() - t, status
        plan = self.rules.make_step(state, fc)
        return plan.setpoints, "baseline", time.perf_counter() - t, status


def _row(t0: datetime, rec: StepRecord, sp: Setpoints, inputs_row, fallback: str, solve_s: float,
         status: str, p_pv_fc: float) -> dict:
    row = {
        "start_utc": t0, "ci_g_per_kwh": float(inputs_row["ci_g_per_kwh"]),
        "t_amb_c": float(inputs_row["t_amb_c"]), "ghi_w_per_m2": float(inputs_row["ghi_w_per_m2"]),
        "p_sh_kw": rec.p_sh_kw, "p_dhw_kw": rec.p_dhw_kw, "phi_dhw_kw": rec.phi_dhw_kw,
        "dhw_on_cmd": float(sp.dhw_on), "t_dhw_c": rec.t_dhw_avg_c, "t_dhw_top_c": rec.t_dhw_top_c,
        "dhw_draw_l": rec.dhw_draw_l, "soc_bat_pct": rec.soc_bat_pct, "p_bat_kw": rec.p_bat_kw,
        "p_bat_cmd_kw": sp.p_bat_kw, "soc_ev_pct": rec.soc_ev_pct, "p_ev_kw": rec.p_ev_kw,
        "p_ev_cmd_kw": sp.p_ev_kw, "ev_connected": rec.ev_connected_frac,
        "p_pv_kw": rec.p_pv_kw, "p_pv_forecast_kw": p_pv_fc, "p_fix_kw": rec.p_fix_kw,
        "p_net_kw": rec.p_net_kw, "p_gtb_kw": rec.p_gtb_kw, "p_btg_kw": rec.p_btg_kw,
        "p_flex_kw": rec.p_net_kw - rec.p_fix_kw, "solve_s": solve_s, "status": status,
        "fallback": fallback,
    }
    for r, v in rec.t_room_c.items():
        row[f"t_room_c.{r}"] = v
        row[f"phi_sh_kw.{r}"] = rec.phi_sh_kw[r]
        row[f"phi_sh_plan_kw.{r}"] = float(sp.phi_sh_kw.get(r, 0.0))
    return row


def _add_bands(df: pd.DataFrame, site: SiteParams) -> pd.DataFrame:
    ends = pd.DatetimeIndex(df["start_utc"]) + STEP
    for rm in site.rooms:
        lo, hi = bands_at(rm.band, ends, site.timezone)
        df[f"t_room_lo_c.{rm.name}"], df[f"t_room_hi_c.{rm.name}"] = lo, hi
    lo, hi = bands_at(site.dhw.band, ends, site.timezone)
    df["t_dhw_lo_c"], df["t_dhw_hi_c"] = lo, hi
    return df


def run_loop(name: str, site: SiteParams, twin: DigitalTwin, scn: Scenario, inputs: pd.DataFrame,
             sessions: list[EvSession], hist: History, t_start: datetime, t_end: datetime,
             progress: Callable[[int], None] | None = None,
             controller: LoopController | None = None) -> tuple[pd.DataFrame, list[EvDeparture]]:
    """Run one controller from ``t_start`` to ``t_end``; returns the per-step table and the EV
    departures. ``hist`` is filled as the historian would be."""
    ctl = controller or LoopController("baseline" if name == "baseline" else "mpc", site)
    if ctl.flex is not None:
        ctl.flex.envelope_s.clear()
    fb = forecaster(name, site, scn, inputs, sessions, twin)
    rows, departures = [], []
    arrival: tuple[datetime, float] | None = None  # (time, true SOC) of the current plug-in
    ev, target = site.ev, fb.target
    t0 = t_start
    while t0 < t_end:
        meas = twin.measure()
        truth = meas.truth or meas
        if truth.ev_connected and arrival is None:
            arrival = (t0, float(truth.soc_ev_pct))
        hist.put(t0, t_amb_c=float(inputs.at[pd.Timestamp(t0), "t_amb_c"]),
                 ghi_w_per_m2=float(inputs.at[pd.Timestamp(t0), "ghi_w_per_m2"]))
        fc = fb.build(t0, hist)
        sp, level, solve_s, status = ctl.decide(state_from(meas), fc)
        rec = twin.step(command_from(sp, site.flex.grid_target_mode), 15)
        hist.put(t0, p_fix_kw=rec.p_fix_kw, dhw_draw_l=rec.dhw_draw_l, p_pv_kw=rec.p_pv_kw)
        if ctl.flex is not None:
            ctl.flex.after_step(t0, rec.p_net_kw - rec.p_fix_kw)
        for t_dep, soc in rec.ev_departures:
            reachable = True
            if arrival is not None:  # enough plugged-in time at full power from the arrival SOC
                hours = (t_dep - arrival[0]).total_seconds() / 3600.0
                need_kwh = max(target - arrival[1], 0.0) / 100.0 * ev.capacity_kwh / ev.eta_ch
                reachable = need_kwh <= ev.p_ch_max_kw * hours
            departures.append(EvDeparture(
                departure_utc=t_dep.isoformat().replace("+00:00", "Z"), soc_pct=float(soc),
                target_soc_pct=float(target), reachable=bool(reachable),
                shortfall_kwh=max(target - soc, 0.0) / 100.0 * ev.capacity_kwh))
            arrival = None
        rows.append(_row(t0, rec, sp, inputs.loc[pd.Timestamp(t0)], level, solve_s, status,
                         float(fc.p_pv_kw[0])))
        t0 += STEP
        if progress:
            progress(1)
    return _add_bands(pd.DataFrame(rows), site), departures


# --- identification from twin history --------------------------------------------------------


def run_history(site: SiteParams, twin: DigitalTwin, scn: Scenario, inputs: pd.DataFrame,
                sessions: list[EvSession], hist: History,
                progress: Callable[[int], None] | None = None) -> pd.DataFrame:
    """The twin under the rule-based controller from history_start to start, as measured."""
    ctl = LoopController("baseline", site)
    fb = forecaster("perfect", site, scn, inputs, sessions, twin)
    rows = []
    t0 = scn.history_start_utc
    while t0 < scn.start_utc:
        meas = twin.measure()
        hist.put(t0, t_amb_c=float(inputs.at[pd.Timestamp(t0), "t_amb_c"]),
                 ghi_w_per_m2=float(inputs.at[pd.Timestamp(t0), "ghi_w_per_m2"]))
        sp, _, _, _ = ctl.decide(state_from(meas), fb.build(t0, hist))
        rec = twin.step(command_from(sp, site.flex.grid_target_mode), 15)
        hist.put(t0, p_fix_kw=rec.p_fix_kw, dhw_draw_l=rec.dhw_draw_l, p_pv_kw=rec.p_pv_kw)
        row = {"t": t0, "t_dhw_c": meas.t_dhw_avg_c, "phi_dhw_kw": rec.phi_dhw_kw,
               "p_dhw_kw": rec.p_dhw_kw, "dhw_on": float(sp.dhw_on and not rec.dhw_cutout),
               "draw_l": rec.dhw_draw_l, "t_amb_c": float(inputs.at[pd.Timestamp(t0), "t_amb_c"]),
               "ghi_w_per_m2": float(inputs.at[pd.Timestamp(t0), "ghi_w_per_m2"]),
               "p_sh_kw": rec.p_sh_kw}
        for r in site.room_names:
            row[f"t_room_c.{r}"] = meas.t_room_c[r]
            row[f"phi_sh_kw.{r}"] = rec.phi_sh_kw[r]
        rows.append(row)
        t0 += STEP
        if progress:
            progress(1)
    return pd.DataFrame(rows).set_index("t")


def identify_site(site: SiteParams, history: pd.DataFrame) -> Identified:
    """Fit the controller's room and tank models, COPs and DHW power on twin history."""
    report: dict = {"rooms": {}, "kept_from_site_file": []}
    rooms = []
    for rm in site.rooms:
        mapping = {"t_room_c": f"t_room_c.{rm.name}", "phi_sh_kw": f"phi_sh_kw.{rm.name}",
                   "t_amb_c": "t_amb_c", "ghi_w_per_m2": "ghi_w_per_m2"}
        try:
            coef, fit = identify_room(history, mapping, rm.name, k_steps=96, delta=0.2, stride=4)
            ok = fit.success and 0.0 < coef["a"] < 1.0 and coef["b_k_per_kw"] > 0.0
        except (ValueError, KeyError) as err:
            ok, fit, coef = False, None, {"error": str(err)}
        report["rooms"][rm.name] = {
            "coefficients": {k: float(v) for k, v in coef.items() if k != "name"
                             and not isinstance(v, str)},
            "rmse_24h_k": None if fit is None else fit.rmse_k_step,
            "rmse_1step_k": None if fit is None else fit.rmse_1_step, "accepted": bool(ok)}
        if ok:
            rooms.append(replace(rm, a=coef["a"], b_k_per_kw=coef["b_k_per_kw"],
                                 e_amb=coef["e_amb"], e_irr_k_per_w_m2=coef["e_irr_k_per_w_m2"],
                                 c_k=coef["c_k"]))
        else:
            rooms.append(rm)
            report["kept_from_site_file"].append(f"room {rm.name}")
    # COPs and DHW electrical power from metered heat and electricity
    sh_el = history["p_sh_kw"].sum()
    sh_th = sum(history[f"phi_sh_kw.{r}"].sum() for r in site.room_names)
    sh = site.space_heating
    if sh_el > 0 and sh_th > 0:
        sh = replace(sh, cop=float(sh_th / sh_el))
    dhw = site.dhw
    on = history[(history["dhw_on"] > 0.5) & (history["p_dhw_kw"] > 0)]
    if len(on) >= 8:
        p_max = float(on["p_dhw_kw"].median())
        cop = float(on["phi_dhw_kw"].sum() / on["p_dhw_kw"].sum())
        dhw = replace(dhw, p_max_kw=p_max, cop=cop)
    try:
        coef, fit = identify_tank(history, {"t_dhw_c": "t_dhw_c", "phi_dhw_kw": "phi_dhw_kw",
                                            "draw_l": "draw_l", "t_amb_c": "t_amb_c"},
                                  k_steps=96, delta=0.5, stride=4)
        ok = fit.success and 0.0 < coef["a"] <= 1.0 and coef["b_k_per_kw"] > 0.0
    except (ValueError, KeyError):
        ok, fit, coef = False, None, {}
    report["tank"] = {"coefficients": {k: float(v) for k, v in coef.items()},
                      "rmse_24h_k": None if fit is None else fit.rmse_k_step,
                      "rmse_1step_k": None if fit is None else fit.rmse_1_step,
                      "accepted": bool(ok)}
    if ok:
        dhw = replace(dhw, a=coef["a"], b_k_per_kw=coef["b_k_per_kw"],
                      e_k_per_l=coef["e_k_per_l"], e_amb=coef["e_amb"], c_k=coef["c_k"])
    else:
        report["kept_from_site_file"].append("tank")
    report["cop_sh"], report["cop_dhw"], report["p_dhw_max_kw"] = sh.cop, dhw.cop, dhw.p_max_kw
    return Identified(site=replace(site, rooms=tuple(rooms), space_heating=sh, dhw=dhw),
                      report=report)




@dataclass
class Experiment:
    """Everything one ``simulate`` call produced."""

    scenario: Scenario
    identification: dict
    runs: dict[str, RunResult]
    history_wall_s: float


def run_experiment(scn: Scenario, site: SiteParams, twin_params: TwinParams,
                   controllers: tuple[str, ...] = ("mpc",),
                   flex_requests: tuple = (), random_dso=None,
                   progress: Callable[[str, int, int], None] | None = None) -> Experiment:
    """History → identification → each controller on a copy of the same twin (identical inputs).

    ``progress(label, done, total)`` is called once per cycle.
    """
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"unknown controller {c!r} (choose from {', '.join(CONTROLLERS)})")
    horizon = timedelta(minutes=sum(site.horizon.step_minutes))
    first = max(DATA_START_UTC, scn.history_start_utc - timedelta(days=8))
    inputs = load_inputs(first, scn.end_utc + horizon + timedelta(days=1))
    sessions = load_ev_sessions(scn.history_start_utc - timedelta(days=2),
                                scn.end_utc + horizon + timedelta(days=1))
    twin = DigitalTwin(twin_params, scn.history_start_utc, inputs, sessions, seed=scn.seed)
    index = pd.date_range(inputs.index[0], inputs.index[-1], freq=STEP)
    hist = History(index)
    # the days before history_start are what the historian already holds (for persistence)
    pre = inputs.loc[: scn.history_start_utc - STEP]
    for col in ("p_fix_kw", "dhw_draw_l", "t_amb_c", "ghi_w_per_m2"):
        hist.data[col][: len(pre)] = pre[col].to_numpy(float)
    hist.data["p_pv_kw"][: len(pre)] = -twin.pv_available_kw(pre.index[0].to_pydatetime(),
                                                                len(pre))
    n_hist = int((scn.start_utc - scn.history_start_utc) / STEP)
    n_run = int((scn.end_utc - scn.start_utc) / STEP)
    t = time.perf_counter()
    done = [0]

    def tick(label: str, total: int):
        def f(k: int) -> None:
            done[0] += k
            if progress:
                progress(label, done[0], total)
        return f

    history = run_history(site, twin, scn, inputs, sessions, hist, tick("history", n_hist))
    history_wall = time.perf_counter() - t
    ident = identify_site(site, history) if scn.identify else Identified(site, {"skipped": True})
    runs = {}
    for c in controllers:
        done[0] = 0
        t = time.perf_counter()
        loop = LoopController("baseline" if c == "baseline" else "mpc", ident.site,
                              flex_requests, random_dso)
        df, deps = run_loop(c, ident.site, copy.deepcopy(twin), scn, inputs, sessions,
                            copy.deepcopy(hist), scn.start_utc, scn.end_utc, tick(c, n_run),
                            controller=loop)
        k = kpis(df, list(site.room_names), STEP.total_seconds() / 3600, deps)
        flex = None
        if loop.flex is not None:
            # the same controller without any request: what the requests cost and changed
            ref, _ = run_loop(c, ident.site, copy.deepcopy(twin), scn, inputs, sessions,
                              copy.deepcopy(hist), scn.start_utc, scn.end_utc)
            k["without_requests"] = {key: kpis(ref, list(site.room_names), 0.25)[key]
                                     for key in ("emission_kg", "comfort_kh", "import_kwh")}
            # what delivering the flexibility cost in emissions (the DSO sees it per request
            # in the delivery reports, against the committed baseline)
            k["flex_emission_cost_kg"] = k["emission_kg"] - k["without_requests"]["emission_kg"]
            flex = flex_kpis(loop.flex, df, list(site.room_names), reference=ref)
            k["flex"] = flex
            k["flex_summary"] = flex_summary(flex)
            k["envelope_s_median"] = (float(np.median(loop.flex.envelope_s))
                                      if loop.flex.envelope_s else None)
        runs[c] = RunResult(controller=c, timeseries=df, kpis=k, departures=deps,
                            wall_s=time.perf_counter() - t, flex=flex)
    return Experiment(scenario=scn, identification=ident.report, runs=runs,
                      history_wall_s=history_wall)
