"""The emission-aware MPC: set Parameters, solve with the solver policy, return a Plan.

``MpcController.make_step(state, forecasts)`` is the controller interface (the rule-based baseline
has the same). A solve either returns a plan — optimal, or the best incumbent when HiGHS hits its
time limit — or raises ``SolverTimeout`` / ``SolverFailed`` (both ``SolveError``) so the caller can
fall back. The problem is built once per (site, grid, mode) and re-solved with new Parameters.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from datetime import datetime, timedelta

import cvxpy as cp
import numpy as np

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan, Setpoints, SolveReport
from prosumer_daemon.domain.signals import Forecasts, PlantState
from prosumer_daemon.domain.timegrid import TimeGrid
from prosumer_daemon.errors import SolverFailed, SolverTimeout
from prosumer_daemon.optimization.inputs import OcpInputs, prepare_inputs
from prosumer_daemon.optimization.problem import OcpProblem, TrackingSpec, stored_kwh

# grace added to a setpoint's lease beyond its step, so the next cycle can rewrite it in time
LEASE_GRACE = timedelta(minutes=5)
#: planned import (export) at or below this counts as "balanced by the battery" [kW]
BALANCED_IMPORT_KW = 0.05
FLEX_MARGIN_WIDTH_K = 0.1  # the band a window's comfort margin leaves below the planning bound


def _quiet_highs_banner() -> None:
    """HiGHS prints a licence banner on stdout when its first instance is made; make that first
    instance with stdout pointed at /dev/null so the CLI's output stays clean."""
    import os
    import sys

    try:
        import highspy
    except ImportError:  # the MILP solve reports the missing solver itself
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)


_quiet_highs_banner()


def grid_for(site: SiteParams) -> TimeGrid:
    return TimeGrid(site.horizon.step_minutes, base_min=site.model_dt_min)


@dataclass(frozen=True)
class TrackingWindow:
    """An accepted DSO request as the MPC sees it: hold the aggregate power of all assets except
    uncontrolled loads at ``power_kw`` from ``start_utc`` to ``end_utc`` (``kind`` POWER), or
    keep the grid import / export at most ``power_kw`` (IMPORT_LIMIT / EXPORT_LIMIT)."""

    start_utc: datetime
    end_utc: datetime
    power_kw: float
    request_id: str = ""
    kind: str = "POWER"  # or IMPORT_LIMIT / EXPORT_LIMIT: ``power_kw`` caps the grid import/export


def refine_grid(grid: TimeGrid, t0_utc: datetime, windows) -> TimeGrid:
    """The grid with extra boundaries at every window start and end inside the horizon, so a
    window is represented exactly (times on the base step; DESIGN §5)."""
    base = grid.base_min
    cuts = {int(round(h * 60)) for h in grid.boundary_h}
    horizon_min = max(cuts)
    for w in windows:
        for t in (w.start_utc, w.end_utc):
            m = (t - t0_utc).total_seconds() / 60.0
            if 0 < m < horizon_min:
                if abs(m / base - round(m / base)) > 1e-9:
                    raise ValueError(f"window time {t.isoformat()} is not on the {base}-min grid")
                cuts.add(int(round(m)))
    b = sorted(cuts)
    return TimeGrid(tuple(b[i + 1] - b[i] for i in range(len(b) - 1)), base_min=base)


def tracking_steps(grid: TimeGrid, t0_utc: datetime, windows, kind: str = "POWER"
                   ) -> tuple[tuple[int, ...], np.ndarray]:
    """Grid steps inside a window of ``kind`` and the requested power (or cap) on each."""
    steps, power = [], []
    for k, start in enumerate(grid.starts(t0_utc)):
        for w in windows:
            if w.kind == kind and w.start_utc <= start < w.end_utc:
                steps.append(k)
                power.append(w.power_kw)
                break
    return tuple(steps), np.array(power, dtype=float)


def window_structure(grid: TimeGrid, t0_utc: datetime, windows, hard_tol_kw: float | None
                     ) -> tuple[TrackingSpec | None, dict[str, np.ndarray]]:
    """The tracking structure of ``windows`` on ``grid`` and its Parameter values by name
    (``p_track``, ``p_import_cap``, ``p_export_cap``); (None, {}) when no window step is in."""
    steps, power = tracking_steps(grid, t0_utc, windows)
    imp, imp_cap = tracking_steps(grid, t0_utc, windows, "IMPORT_LIMIT")
    exp, exp_cap = tracking_steps(grid, t0_utc, windows, "EXPORT_LIMIT")
    spec = TrackingSpec(steps, hard_tol_kw, imp, exp)
    if not spec.any:
        return None, {}
    values = {"p_track": power, "p_import_cap": imp_cap, "p_export_cap": exp_cap}
    return spec, {k: v for k, v in values.items() if len(v)}


def _set_window_values(ocp: OcpProblem, values: dict[str, np.ndarray]) -> None:
    for name, v in values.items():
        getattr(ocp, name).value = v


def set_parameters(ocp: OcpProblem, x: OcpInputs) -> None:
    """Write one cycle's values into the problem's Parameters (no rebuild)."""
    r, d = ocp.rooms, ocp.dhw
    r.x0.value = x.t_room0_c
    r.w.value = x.w_room
    r.lo.value = x.t_room_lo_c[:, 1:]
    r.hi.value = x.t_room_hi_c[:, 1:]
    d.x0.value = x.t_dhw0_c
    d.w.value = x.w_dhw
    d.lo.value = x.t_dhw_lo_c[1:]
    d.hi.value = x.t_dhw_hi_c[1:]
    ocp.bat.x0.value = x.soc_bat0_pct
    ocp.ev.x0.value = x.soc_ev0_pct
    ocp.ev.avail.value = x.ev_avail
    ocp.ev.drive.value = x.ev_drive_pct
    ocp.ev.target.value = np.nan_to_num(x.ev_target_pct[1:], nan=0.0)
    ocp.ci_dt.value = x.ci_g_per_kwh * ocp.grid.dt_h
    ocp.terminal_g_per_kwh.value = (ocp.site.weights.terminal_share
                                    * float(np.average(x.ci_g_per_kwh, weights=ocp.grid.dt_h)))
    ocp.p_fix.value = x.p_fix_kw
    h = ocp.site.flex.soc_headroom_pct
    for blk, hi, lo in ocp.soc_caps:
        x0 = float(blk.x0.value)
        hi.value = max(100.0 - h, x0)
        if lo is not None:
            lo.value = min(h, x0)
    ocp.p_pv_hat.value = x.p_pv_hat_kw
    ocp.inv_cop_sh.value = x.inv_cop_sh
    ocp.big_m.value = x.big_m_kw


def with_flex_margin(site: SiteParams, grid: TimeGrid, x: OcpInputs, windows) -> OcpInputs:
    """The rooms' lower bounds raised by ``flex.comfort_margin_k`` from each window's start to
    its end plus the rebound horizon (kept ``FLEX_MARGIN_WIDTH_K`` below the planning upper
    bound, never below the bound itself; not ``MIN_PLAN_WIDTH_K``, which in a narrow night band
    with an upper back-off would leave no reserve at all): while the power is held, the rooms
    start from a reserve against what the plan does not see (an opened window). Soft like every
    comfort bound."""
    m = site.flex.comfort_margin_k
    if m <= 0 or not windows:
        return x
    rebound = timedelta(hours=site.flex.rebound_horizon_h)
    times = grid.boundaries(x.t0_utc)
    mask = np.array([any(w.start_utc <= t <= w.end_utc + rebound for w in windows)
                     for t in times])
    if not mask.any():
        return x
    lo = x.t_room_lo_c.copy()
    raised = np.minimum(lo[:, mask] + m, x.t_room_hi_c[:, mask] - FLEX_MARGIN_WIDTH_K)
    lo[:, mask] = np.maximum(raised, lo[:, mask])
    return replace(x, t_room_lo_c=lo)


def _val(expr, shape=None) -> np.ndarray:
    v = expr.value if hasattr(expr, "value") else expr
    if v is None:
        raise SolverFailed("solver returned no value for a variable")
    return np.asarray(v, dtype=float).reshape(shape) if shape else np.asarray(v, dtype=float)


def solve(ocp: OcpProblem, x: OcpInputs, *, time_limit_s: float | None = None,
          warm_start: bool = True) -> tuple[SolveReport, float]:
    """Solve once with the site's solver options. Returns the report and the wall time."""
    opts = ocp.site.solver
    limit = opts.time_limit_s if time_limit_s is None else time_limit_s
    t_start = time.perf_counter()
    set_parameters(ocp, x)
    if ocp.mode == "milp":
        solver, kw = cp.HIGHS, {"time_limit": float(limit), "mip_rel_gap": opts.mip_rel_gap,
                                "threads": opts.threads, "output_flag": False}
    else:
        solver, kw = cp.CLARABEL, {"time_limit": float(limit)}
    name = "HiGHS" if ocp.mode == "milp" else "Clarabel"
    try:
        ocp.problem.solve(solver=solver, warm_start=warm_start, **kw)
    except cp.error.SolverError as err:
        wall = time.perf_counter() - t_start
        raise SolverFailed(f"{name} failed: {err}", _failed_report(name, wall, str(err))) from err
    wall = time.perf_counter() - t_start
    stats = ocp.problem.solver_stats
    solver_s = float(stats.solve_time or 0.0)
    status = ocp.problem.status
    extra = getattr(stats, "extra_stats", None)
    gap = None
    if ocp.mode == "milp" and ocp.n_binaries and extra is not None:
        gap = float(getattr(extra, "mip_gap", np.nan))
        if not np.isfinite(gap) or gap > 1e29:
            gap = None
    if status == cp.USER_LIMIT:
        feasible = extra is not None and getattr(extra, "primal_solution_status", 0) == 2
        if not feasible or ocp.p_gtb.value is None:
            raise SolverTimeout(f"{name} reached its {limit:g} s limit without a plan",
                                _failed_report(name, wall, "time limit without incumbent"))
        status_txt = "time_limit"
    elif status == cp.OPTIMAL:
        status_txt = "optimal"
    elif status == cp.OPTIMAL_INACCURATE:
        status_txt = "optimal_inaccurate"
    else:
        raise SolverFailed(f"{name} returned status {status}",
                           _failed_report(name, wall, f"status {status}"))
    for v in ocp.problem.variables():
        if v.value is None or not np.all(np.isfinite(v.value)):
            raise SolverFailed(f"{name} returned a non-finite value for {v.name()}",
                               _failed_report(name, wall, "non-finite solution"))
    c = ocp.costs
    emissions_g = float(np.dot(ocp.ci_dt.value, np.maximum(_val(ocp.p_gtb), 0.0)))
    penalties = {k: p.exact_cost() for k, p in c.penalties.items()}
    penalties["ev_unserved_trip"] = float(_val(c.ev_unserved_g))
    dep_g = float(_val(c.ev_departure_g))
    # the credit for the change in stored energy (the solver's objective has the end state only)
    start_g = float(ocp.terminal_g_per_kwh.value) * stored_kwh(
        ocp.site, x.soc_bat0_pct, x.soc_ev0_pct, x.t_dhw0_c)
    terminal_g = float(_val(c.terminal_g)) - start_g
    report = SolveReport(
        status=status_txt, solver=name, wall_s=wall, solver_s=solver_s,
        update_s=max(wall - solver_s, 0.0), emissions_kg=emissions_g / 1000.0,
        penalties_g=penalties, ev_departure_penalty_g=dep_g,
        objective_exact_g=emissions_g + sum(penalties.values()) + dep_g - terminal_g,
        objective_solver_g=float(ocp.problem.value) + start_g, mip_gap=gap,
        n_binaries=ocp.n_binaries,
        message=("clamped " + ", ".join(x.clamped)) if x.clamped else "",
    )
    return report, wall


def _failed_report(solver: str, wall: float, message: str) -> SolveReport:
    return SolveReport(status="failed", solver=solver, wall_s=wall, solver_s=0.0, update_s=0.0,
                       emissions_kg=float("nan"), penalties_g={}, ev_departure_penalty_g=0.0,
                       objective_exact_g=float("nan"), objective_solver_g=None, mip_gap=None,
                       message=message)


def extract_plan(ocp: OcpProblem, x: OcpInputs, report: SolveReport, controller: str,
                 bands: OcpInputs | None = None) -> Plan:
    """Read the solved trajectories into a Plan with its first-step setpoints; the plan's
    comfort bounds come from ``bands`` (default ``x``: the inputs solved with)."""
    site, grid = ocp.site, ocp.grid
    bands = bands or x
    names = site.room_names
    t_room = _val(ocp.rooms.t)
    phi = np.maximum(_val(ocp.rooms.phi), 0.0)
    z = np.clip(_val(ocp.dhw.z), 0.0, 1.0)
    p_pv = _val(ocp.p_pv) if site.pv.curtailment else x.p_pv_hat_kw
    p_bat_ch, p_bat_ds = _val(ocp.bat.p_ch), _val(ocp.bat.p_ds)
    p_ev_ch, p_ev_ds = _val(ocp.ev.p_ch), _val(ocp.ev.p_ds)
    p_sh = phi.sum(axis=0) * x.inv_cop_sh
    starts = tuple(grid.starts(x.t0_utc))
    dt0 = timedelta(hours=float(grid.dt_h[0]))
    limit = None
    if site.pv.curtailment and p_pv[0] > x.p_pv_hat_kw[0] + 1e-6:
        limit = float(-p_pv[0])
    target = None
    tr = ocp.tracking
    if tr is not None and tr.steps and tr.steps[0] == 0 and ocp.p_track is not None:
        target = float(ocp.p_track.value[0])
    # inside a limit window the inverter's grid-limit mode keeps the metered import (export)
    # at the cap whatever the quarter hour brings (with the site's grid-target helper only)
    caps = {}
    for kind, steps in (("import", tr.import_steps if tr else ()),
                        ("export", tr.export_steps if tr else ())):
        if site.flex.grid_target_mode and steps and steps[0] == 0:
            caps[kind] = float(getattr(ocp, f"p_{kind}_cap").value[0])
    p_bat0 = float(p_bat_ch[0] + p_bat_ds[0])
    # a step the plan balances with the battery (neither import nor export, the battery
    # working) is handed to the inverter's own self-consumption mode: it follows the meter within
    # seconds, so what the forecast missed inside the quarter hour is covered too (outside DSO
    # windows). A step that imports or exports keeps its setpoint: the mode would drive the
    # meter to zero, e.g. fill the battery the plan meant to keep for later.
    # Not while a DSO window is in the horizon: the mode would spend (or fill) the battery the
    # verified plan keeps for the window.
    self_consume = (site.battery.self_consumption_mode and tr is None
                    and float(_val(ocp.p_gtb)[0]) <= BALANCED_IMPORT_KW
                    and float(_val(ocp.p_btg)[0]) >= -BALANCED_IMPORT_KW
                    and abs(p_bat0) > BALANCED_IMPORT_KW)
    sp = Setpoints(
        phi_sh_kw={n: float(phi[i, 0]) for i, n in enumerate(names)},
        p_sh_kw=float(p_sh[0]),
        dhw_on=bool(z[0] >= 0.5),
        p_dhw_kw=float(site.dhw.p_max_kw if z[0] >= 0.5 else 0.0),
        p_bat_kw=p_bat0,
        p_ev_kw=float(p_ev_ch[0] + p_ev_ds[0]),
        p_pv_limit_kw=limit,
        valid_from_utc=x.t0_utc,
        valid_until_utc=x.t0_utc + dt0 + LEASE_GRACE,
        p_flex_target_kw=target,
        battery_self_consumption=self_consume,
        p_import_cap_kw=caps.get("import"),
        p_export_cap_kw=caps.get("export"),
    )
    return Plan(
        controller=controller, t0_utc=x.t0_utc, starts_utc=starts, dt_h=grid.dt_h,
        t_room_c={n: t_room[i] for i, n in enumerate(names)},
        phi_sh_kw={n: phi[i] for i, n in enumerate(names)},
        p_sh_kw=p_sh, t_dhw_c=_val(ocp.dhw.t), z_dhw=z, p_dhw_kw=site.dhw.p_max_kw * z,
        soc_bat_pct=_val(ocp.bat.soc), p_bat_ch_kw=p_bat_ch, p_bat_ds_kw=p_bat_ds,
        soc_ev_pct=_val(ocp.ev.soc), p_ev_ch_kw=p_ev_ch, p_ev_ds_kw=p_ev_ds,
        ev_connected=x.ev_avail, p_pv_kw=p_pv, p_pv_forecast_kw=x.p_pv_hat_kw,
        p_fix_kw=x.p_fix_kw, p_gtb_kw=np.maximum(_val(ocp.p_gtb), 0.0),
        p_btg_kw=np.minimum(_val(ocp.p_btg), 0.0), ci_g_per_kwh=x.ci_g_per_kwh,
        t_room_lo_c={n: bands.t_room_lo_c[i] for i, n in enumerate(names)},
        t_room_hi_c={n: bands.t_room_hi_c[i] for i, n in enumerate(names)},
        t_dhw_lo_c=x.t_dhw_lo_c, t_dhw_hi_c=x.t_dhw_hi_c,
        soc_bat_min_pct=site.battery.soc_min_pct, soc_ev_min_pct=site.ev.soc_min_pct,
        ev_target_soc_pct=x.ev_target_pct, setpoints=sp, report=report,
    )


class MpcController:
    """The paper's emission-aware MPC with the DESIGN §4 solver policy.

    ``mode`` overrides the site's solver mode ("milp" or "relaxed"). Problems are cached per mode;
    ``rebuild()`` is needed only after a structural change (new SiteParams or grid).
    """

    name = "mpc"

    def __init__(self, site: SiteParams, mode: str | None = None, grid: TimeGrid | None = None,
                 warm_start: bool = True):
        self.site = site
        self.base_grid = self.grid = grid or grid_for(site)
        self.mode = mode or site.solver.mode
        self.warm_start = warm_start
        self._ocp: OcpProblem | None = None
        self._tracking: TrackingSpec | None = None
        self.windows: tuple[TrackingWindow, ...] = ()
        self.build_s = 0.0
        self.builds = 0
        self.last_inputs: OcpInputs | None = None

    @property
    def ocp(self) -> OcpProblem:
        if self._ocp is None:
            t = time.perf_counter()
            self._ocp = OcpProblem(self.site, self.grid, self.mode, self._tracking)
            self.build_s = time.perf_counter() - t
            self.builds += 1
        return self._ocp

    def rebuild(self, site: SiteParams | None = None, grid: TimeGrid | None = None) -> None:
        if site is not None:
            self.site = site
            self.base_grid = self.grid = grid or grid_for(site)
        elif grid is not None:
            self.base_grid = self.grid = grid
        self._ocp = None

    def set_windows(self, windows) -> None:
        """The accepted DSO windows to track from the next step on (empty: none)."""
        self.windows = tuple(windows)

    def _structure_for(self, t0: datetime, hard: bool = True) -> dict[str, np.ndarray]:
        """Refine the grid and the tracking steps for the windows in the horizon; rebuild the
        problem only when that structure changed. Returns the window Parameters' values
        (requested power, grid caps). ``hard``: the accepted windows are held within the
        site's tolerance (the caps kept) as a constraint, as they were verified, not only by
        the tracking penalty."""
        end = t0 + timedelta(hours=self.base_grid.horizon_h)
        active = [w for w in self.windows if w.end_utc > t0 and w.start_utc < end]
        spec, values = None, {}
        if not active:
            grid = self.base_grid
        else:
            grid = refine_grid(self.base_grid, t0, active)
            f = self.site.flex
            tol = f.tolerance_kw * f.plan_tolerance_share if hard else None
            spec, values = window_structure(grid, t0, active, tol)
        if grid != self.grid or spec != self._tracking:
            self.grid, self._tracking, self._ocp = grid, spec, None
        return values

    def make_step(self, state: PlantState, forecasts: Forecasts) -> Plan:
        """One MPC step. Inside accepted DSO windows the commitment is held hard within the
        tolerance while the building can; when it cannot (the plant left the verified path),
        the step is solved again with the tracking penalty alone, so it still plans."""
        values = self._structure_for(forecasts.t0_utc)
        try:
            return self._solve_step(state, forecasts, values)
        except SolverFailed:
            if self._tracking is None or self._tracking.hard_tol_kw is None:
                raise
        values = self._structure_for(forecasts.t0_utc, hard=False)
        return self._solve_step(state, forecasts, values)

    def _solve_step(self, state: PlantState, forecasts: Forecasts, values) -> Plan:
        x = prepare_inputs(self.site, self.grid, state, forecasts)
        self.last_inputs = x
        ocp = self.ocp
        xs = x
        if ocp.tracking is not None:
            _set_window_values(ocp, values)
            xs = with_flex_margin(self.site, self.grid, x, self.windows)
        report, _ = solve(ocp, xs, warm_start=self.warm_start)
        return extract_plan(ocp, xs, report, self.name, bands=x)

    def verify(self, state: PlantState, forecasts: Forecasts, window: TrackingWindow,
               tolerance_kw: float, accepted=None) -> Plan:
        """Solve once with ``window`` and the ``accepted`` ones (default: the windows set) as a
        hard constraint |P − P_req| ≤ tolerance (a limit window's cap kept hard): the
        re-verification of a request (DESIGN §5).
        Raises SolveError if the building cannot hold them all; the caller judges the plan's
        comfort."""
        t0 = forecasts.t0_utc
        windows = [*(self.windows if accepted is None else accepted), window]
        grid = refine_grid(self.base_grid, t0, windows)
        spec, values = window_structure(grid, t0, windows, tolerance_kw)
        if spec is None:
            raise ValueError("the window does not overlap the horizon")
        ocp = OcpProblem(self.site, grid, self.mode, spec)
        x = prepare_inputs(self.site, grid, state, forecasts)
        xs = with_flex_margin(self.site, grid, x, windows)
        _set_window_values(ocp, values)
        report, _ = solve(ocp, xs, warm_start=False)
        return extract_plan(ocp, xs, report, self.name, bands=x)
