"""The virtual experiment: controllers in closed loop with the digital twin in accelerated time.

Flow (issue 3, DESIGN §7):
1. history — the twin runs from ``history_start`` to ``start`` under the rule-based controller (the
   building's existing controller), recording what a historian would hold;
2. identification — the controller's room and tank models, COPs and DHW power are fitted on that
   history (never copied from the twin); a fit that fails keeps the site file's values, reported;
3. test period — every controller starts from a copy of the same twin at ``start`` and runs the
   production ``runtime.Cycle`` once per quarter hour in ``testbed.ClosedLoop`` (read → estimate
   → forecast → solve → envelope → guard → write → record, through the twin's historian and
   field devices; the PLC programs fall back to local control when the lease runs out).
   ``mpc`` gets realistic forecasts (``forecasting.builder``: weather issued every 12 h with
   growing error, load and DHW persistence, PV regression), ``perfect`` the same MPC with the
   true future of every input, ``baseline`` the paper's rule-based benchmark and
   ``selfconsumption`` the same rules with the battery in the inverter's self-consumption mode,
   each as the cycle's controller. The fallback ladder is the cycle's. Reads only shipped data
   and the given configs.
"""

from __future__ import annotations

import asyncio
import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import datetime, timedelta

import numpy as np
import pandas as pd

from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Setpoints
from prosumer_daemon.domain.signals import EvSession, Forecasts
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.forecasting.builder import (
    ForecastBuilder,
    ForecastSettings,
    History,
    forecasts_from,
)
from prosumer_daemon.identification.thermal import identify_room, identify_tank
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.runtime.cycle import Cycle, CycleOptions
from prosumer_daemon.runtime.envelope_stage import FlexStage
from prosumer_daemon.simulation.flex_experiment import EmulatedDso, flex_kpis, flex_summary
from prosumer_daemon.simulation.kpis import (
    EvDeparture,
    kpis,
    storage_corrected,
    stored_change_kwh,
)
from prosumer_daemon.simulation.reference_data import (
    DATA_START_UTC,
    load_ev_sessions,
    load_inputs,
)
from prosumer_daemon.simulation.scenario_config import Scenario
from prosumer_daemon.simulation.scenario_data import (
    load_scenario_inputs,
    needed_range,
    read_sessions,
)
from prosumer_daemon.simulation.testbed import (
    ClosedLoop,
    FieldFactory,
    NullLog,
    TwinHistorian,
    state_from,
)
from prosumer_daemon.simulation.twin import DigitalTwin, TwinCommand, TwinParams

CONTROLLERS = ("mpc", "baseline", "selfconsumption", "perfect")
BASELINES = ("baseline", "selfconsumption")  # the two fixed rule-based baselines (DESIGN §7)


@dataclass
class RunResult:
    controller: str
    timeseries: pd.DataFrame
    kpis: dict
    departures: list[EvDeparture]
    wall_s: float
    flex: list[dict] | None = None
    stage: FlexStage | None = None  # the envelope phase, when the run had DSO requests


@dataclass
class Identified:
    site: SiteParams
    report: dict


@dataclass
class ControllerRun:
    """One controller's closed-loop run: the per-step table, the EV departures and the
    envelope stage (None without a DSO)."""

    table: pd.DataFrame
    departures: list[EvDeparture]
    stage: FlexStage | None = None
    stored: dict | None = None  # the change in stored energy (``kpis.stored_change_kwh``)


@dataclass
class Prepared:
    """What every controller of an experiment starts from (``prepare``)."""

    inputs: pd.DataFrame
    sessions: list[EvSession]
    twin: DigitalTwin
    hist: History
    history: pd.DataFrame
    identified: Identified
    history_wall_s: float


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


class OracleForecasts:
    """The realistic forecasts with the parts in ``oracle`` replaced by the truth (the
    scenario's ``oracle:``, an ablation: what each forecast's error costs)."""

    FIELDS = {"weather": ("t_amb_c", "ghi_w_per_m2"), "pv": ("p_pv_kw",),
              "load": ("p_fix_kw",), "dhw": ("dhw_draw_l",),
              "ev": ("ev_connected", "ev_drive_kwh", "ev_departure_soc_pct")}

    def __init__(self, realistic: ForecastBuilder, perfect: PerfectForecasts,
                 oracle: tuple[str, ...]):
        self.realistic, self.perfect, self.oracle = realistic, perfect, oracle

    def build(self, t0: datetime, hist: History) -> Forecasts:
        fc = self.realistic.build(t0, hist)
        truth = self.perfect.build(t0, hist)
        return replace(fc, **{f: getattr(truth, f) for part in self.oracle
                              for f in self.FIELDS[part]})


def forecaster(name: str, site: SiteParams, scn: Scenario, inputs: pd.DataFrame,
               sessions: list[EvSession], twin: DigitalTwin):
    """The forecast builder of controller ``name`` (``perfect``: the truth; the realistic one
    with the scenario's ``oracle`` parts from the truth)."""
    if name == "perfect":
        return PerfectForecasts(site, scn.forecasts, scn.seed, inputs, sessions, twin)
    realistic = ForecastBuilder(site, scn.forecasts, scn.seed, inputs, sessions)
    if scn.oracle and name == "mpc":
        return OracleForecasts(realistic, PerfectForecasts(site, scn.forecasts, scn.seed,
                                                           inputs, sessions, twin), scn.oracle)
    return realistic


def command_from(sp: Setpoints) -> TwinCommand:
    """The twin's command for the rule-based controller of the history (no DSO windows)."""
    return TwinCommand(phi_sh_kw=dict(sp.phi_sh_kw), dhw_on=sp.dhw_on, p_bat_kw=sp.p_bat_kw,
                       p_ev_kw=sp.p_ev_kw, p_pv_limit_kw=sp.p_pv_limit_kw)


async def run_controller(name: str, site: SiteParams, twin: DigitalTwin, scn: Scenario,
                         inputs: pd.DataFrame, sessions: list[EvSession], hist: History,
                         field: FieldFactory, t_start: datetime, t_end: datetime, *,
                         dso: EmulatedDso | None = None, check_rejections: bool = False,
                         envelope: Callable | None = None,
                         progress: Callable[[int], None] | None = None) -> ControllerRun:
    """One controller from ``t_start`` to ``t_end`` in the closed loop (``testbed``): the
    production ``Cycle`` over the twin's historian and the ``field`` devices; ``baseline`` is
    the rule-based controller as the cycle's controller; with ``dso``, the envelope phase
    (``FlexStage``) answers its requests; ``envelope(controller)`` builds another envelope phase
    (the fleet's envelopes at chosen instants). ``hist`` is filled as the historian would be."""
    historian = TwinHistorian(hist)
    fb = forecaster(name, site, scn, inputs, sessions, twin)
    baseline = name in BASELINES
    rules = RuleBasedController(site, self_consumption=name == "selfconsumption")
    controller = rules if baseline else MpcController(site)
    stage = None
    if dso is not None and not baseline:
        stage = FlexStage(site, controller, dso, site_id=dso.site_id, historian=historian,
                          logger=NullLog())
        dso.checker = stage.agent.feasible_hard if check_rejections else None
    elif envelope is not None and not baseline:
        stage = envelope(controller)
    ports = field(site)
    cycle = Cycle(site, historian=historian, forecasts=lambda t0: fb.build(t0, historian.hist),
                  controller=controller, rules=rules, guard=ports.guard, routes=ports.routes,
                  envelope=stage, options=CycleOptions(site_id="virtual-site"),
                  logger=NullLog())
    loop = ClosedLoop(site, twin, inputs, historian.write, ports.plant,
                      baseline=name if baseline else "")
    first = twin.state()
    t0 = t_start
    try:
        while t0 < t_end:
            await loop.slot(t0, cycle.run)
            if dso is not None and stage is not None:
                dso.timings(stage.response_s)
            t0 += QUARTER_HOUR
            if progress:
                progress(1)
    finally:
        await cycle.close()
    df = loop.table()
    return ControllerRun(df, loop.tracker.departures, stage,
                         stored_change_kwh(twin.params, first, twin.state(), df))


# --- identification from twin history --------------------------------------------------------


def run_history(site: SiteParams, twin: DigitalTwin, scn: Scenario, inputs: pd.DataFrame,
                sessions: list[EvSession], hist: History,
                progress: Callable[[int], None] | None = None) -> pd.DataFrame:
    """The twin under the building's own rule-based controller from history_start to start, as
    measured (what the identification fits on; not a run of the daemon)."""
    rules = RuleBasedController(site)
    fb = forecaster("perfect", site, scn, inputs, sessions, twin)
    rows = []
    t0 = scn.history_start_utc
    while t0 < scn.start_utc:
        meas = twin.measure()
        hist.put(t0, t_amb_c=float(inputs.at[pd.Timestamp(t0), "t_amb_c"]),
                 ghi_w_per_m2=float(inputs.at[pd.Timestamp(t0), "ghi_w_per_m2"]))
        sp = rules.make_step(state_from(meas), fb.build(t0, hist)).setpoints
        rec = twin.step(command_from(sp), 15)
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
        t0 += QUARTER_HOUR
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


def prepare(scn: Scenario, site: SiteParams, twin_params: TwinParams,
            progress: Callable[[int], None] | None = None) -> Prepared:
    """Inputs, sessions, the twin at ``scn.start_utc`` after its history under the building's
    rule-based controller, the historian's view, and the identified site."""
    horizon = timedelta(minutes=sum(site.horizon.step_minutes))
    if scn.data is not None:  # the scenario's own tables
        first, last = needed_range(scn.history_start_utc, scn.end_utc, horizon)
        inputs = load_scenario_inputs(scn.data, first, last)
        sessions = ([] if scn.data.ev_sessions is None
                    else read_sessions(scn.data.ev_sessions, scn.data.timezone))
    else:
        first = max(DATA_START_UTC, scn.history_start_utc
                    - timedelta(days=scn.forecasts.lookback_days))
        inputs = load_inputs(first, scn.end_utc + horizon + timedelta(days=1))
        sessions = load_ev_sessions(scn.history_start_utc - timedelta(days=2),
                                    scn.end_utc + horizon + timedelta(days=1))
    twin = DigitalTwin(twin_params, scn.history_start_utc, inputs, sessions, seed=scn.seed)
    index = pd.date_range(inputs.index[0], inputs.index[-1], freq=QUARTER_HOUR)
    hist = History(index)
    # the days before history_start are what the historian already holds (for persistence)
    pre = inputs.loc[: scn.history_start_utc - QUARTER_HOUR]
    for col in ("p_fix_kw", "dhw_draw_l", "t_amb_c", "ghi_w_per_m2"):
        hist.data[col][: len(pre)] = pre[col].to_numpy(float)
    hist.data["p_pv_kw"][: len(pre)] = -twin.pv_available_kw(pre.index[0].to_pydatetime(),
                                                                len(pre))
    t = time.perf_counter()
    history = run_history(site, twin, scn, inputs, sessions, hist, progress)
    wall = time.perf_counter() - t
    ident = identify_site(site, history) if scn.identify else Identified(site, {"skipped": True})
    return Prepared(inputs, sessions, twin, hist, history, ident, wall)


def run_experiment(scn: Scenario, site: SiteParams, twin_params: TwinParams,
                   controllers: tuple[str, ...] = ("mpc",), *, field: FieldFactory,
                   flex_requests: tuple = (), random_dso=None,
                   progress: Callable[[str, int, int], None] | None = None) -> Experiment:
    """History → identification → each controller on a copy of the same twin (identical inputs),
    each in the closed loop with the production cycle (``run_controller``); ``field`` builds the
    field devices for a site (the composition root's choice).

    ``progress(label, done, total)`` is called once per cycle.
    """
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"unknown controller {c!r} (choose from {', '.join(CONTROLLERS)})")
    n_hist = int((scn.start_utc - scn.history_start_utc) / QUARTER_HOUR)
    n_run = int((scn.end_utc - scn.start_utc) / QUARTER_HOUR)
    done = [0]

    def tick(label: str, total: int):
        def f(k: int) -> None:
            done[0] += k
            if progress:
                progress(label, done[0], total)
        return f

    prep = prepare(scn, site, twin_params, tick("history", n_hist))
    ident = prep.identified
    wants_flex = bool(flex_requests) or random_dso is not None
    rooms = list(site.room_names)

    def run(c: str, dso=None, label: str | None = None) -> ControllerRun:
        return asyncio.run(run_controller(
            c, ident.site, copy.deepcopy(prep.twin), scn, prep.inputs, prep.sessions,
            copy.deepcopy(prep.hist), field, scn.start_utc, scn.end_utc, dso=dso,
            check_rejections=random_dso is not None,
            progress=tick(label, n_run) if label else None))

    runs = {}
    for c in controllers:
        done[0] = 0
        t = time.perf_counter()
        dso = (EmulatedDso("virtual-site", flex_requests, random_dso)
               if wants_flex and c not in BASELINES else None)
        out = run(c, dso, c)
        df, deps = out.table, out.departures
        k = kpis(df, rooms, QUARTER_HOUR.total_seconds() / 3600, deps)
        k.update(storage_corrected(k, df, out.stored))
        flex = None
        if out.stage is not None:
            # the same controller without any request: what the requests cost and changed
            ref = run(c).table
            k["without_requests"] = {key: kpis(ref, rooms, 0.25)[key]
                                     for key in ("emission_kg", "comfort_kh", "import_kwh")}
            # what delivering the flexibility cost in emissions (the DSO sees it per request
            # in the delivery reports, against the committed baseline)
            k["flex_emission_cost_kg"] = k["emission_kg"] - k["without_requests"]["emission_kg"]
            flex = flex_kpis(dso, out.stage.agent.service, ident.site, df, rooms, reference=ref)
            k["flex"] = flex
            k["flex_summary"] = flex_summary(flex)
            env_s = out.stage.agent.envelope_s
            k["envelope_s_median"] = float(np.median(env_s)) if env_s else None
        runs[c] = RunResult(controller=c, timeseries=df, kpis=k, departures=deps,
                            wall_s=time.perf_counter() - t, flex=flex, stage=out.stage)
    return Experiment(scenario=scn, identification=ident.report, runs=runs,
                      history_wall_s=prep.history_wall_s)
