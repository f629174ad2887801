"""The emission-aware OCP (eqn:gb1_optimization) built once as a DPP cvxpy problem.

One block per asset declares its variables, constraints, costs and Parameters. Model coefficients
and the grid are constants (a change rebuilds, ≈0.1 s); everything that changes each cycle (initial
states, disturbances from forecasts, comfort bands, carbon intensity, PV and load forecasts, EV
availability, drive energy and departure targets, big-M) is a Parameter, so a re-solve only maps
new Parameter values.

Two modes (DESIGN §4): ``milp`` — HiGHS, DHW on/off binary and the exclusivity binaries on the
first steps (configurable, "all" allowed), every convex penalty piecewise-linear; ``relaxed`` —
Clarabel, all binaries continuous in [0, 1], exact Huber and squared penalties.

Deviations from the paper, on purpose (DESIGN §4): the EV departure SOC is soft with a large
linear penalty, applied at each departure boundary inside the horizon; PV has an optional
curtailment variable P̂_pv ≤ P_pv ≤ 0 (``PvParams.curtailment``), otherwise P_pv = P̂_pv.

Physical bounds are hard in every solve (MPC, energy bounds, request verification):
0 ≤ SOC ≤ 100 % for battery and EV. Only SOC_min and the EV departure target are soft. A trip
that needs more energy than the EV holds is met by ``ev_unserved_trip_pct`` (at most the trip's
own energy, penalised ``UNSERVED_WEIGHT`` × the departure weight), never by a negative SOC.

Beyond the horizon (DESIGN §4 deviation 3): with ``Weights.terminal_share`` > 0 the objective
credits the energy stored at the horizon's end — battery and EV SOC·capacity·η_ds, the tank's
C·T/COP — at ``terminal_g_per_kwh`` (that share of the horizon's mean carbon intensity), so the
plan does not empty its stores in the last hours because nothing after them is seen. Energy
bought at a lower intensity than that value is kept, not burnt off. The solver's objective holds
the credit for the end state; the reported objectives count the change from the initial state
(the same correction as the experiment's ``emission_kg_corrected``).

Indexing: states on boundaries 0..N (0 = measured), inputs on steps 0..N-1; a slack on boundary
k+1 is weighted with the length of step k.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from prosumer_daemon.domain.params import BatteryParams, SiteParams
from prosumer_daemon.domain.timegrid import TimeGrid
from prosumer_daemon.models.assets import resample, storage_coefficients
from prosumer_daemon.optimization.penalties import SlackPenalty

#: an unserved % of trip energy costs this many times a missed % of departure SOC
UNSERVED_WEIGHT = 10.0
#: a kWh above an accepted grid cap (when it cannot be held hard) costs ≈ 10 kg: the Huber
#: penalty's slope beyond 0.1 kW is 2·0.1·LIMIT_WEIGHT g/kWh, more than any comfort slack
LIMIT_WEIGHT = 5.0e4


def binary_count(setting: int | None, n: int) -> int:
    """Number of leading steps with binaries (None = all)."""
    return n if setting is None else max(0, min(int(setting), n))


def _switch(name: str, n: int, n_bin: int, integer: bool):
    """A switch vector of length n: boolean on the first n_bin steps, continuous [0,1] after."""
    parts = []
    if integer and n_bin > 0:
        parts.append(cp.Variable(n_bin, boolean=True, name=f"{name}_bin"))
    rest = n - (n_bin if integer else 0)
    if rest > 0:
        parts.append(cp.Variable(rest, bounds=[0.0, 1.0], name=f"{name}_rel"))
    return parts[0] if len(parts) == 1 else cp.hstack(parts)


@dataclass
class Costs:
    """Objective terms as cvxpy expressions (solver's own form: PWL in milp)."""

    emissions_g: cp.Expression
    penalties: dict[str, SlackPenalty]
    ev_departure_g: cp.Expression
    ev_unserved_g: cp.Expression  # trip energy the EV cannot hold (SOC would go below 0 %)
    terminal_g: cp.Expression  # credit for the energy stored at the horizon's end (≥ 0 value)


class RoomsBlock:
    """eqn:sh_model, eqn:sh_cop, eqn:SH_temp_bound/soft, eqn:power_up_low_constr_SH."""

    def __init__(self, site: SiteParams, grid: TimeGrid, pwl: bool, inv_cop_sh: cp.Parameter):
        r, n = len(site.rooms), grid.n
        unit = np.zeros(grid.n_base)
        self.a = np.array([resample(rm.a, unit, grid).a for rm in site.rooms])
        self.gb = np.array([resample(rm.a, unit, grid).gain * rm.b_k_per_kw for rm in site.rooms])
        self.x0 = cp.Parameter(r, name="t_room0")
        self.w = cp.Parameter((r, n), name="w_room")
        self.lo = cp.Parameter((r, n), name="t_room_lo")
        self.hi = cp.Parameter((r, n), name="t_room_hi")
        phi_hi = np.array([[np.inf if rm.phi_max_kw is None else rm.phi_max_kw] * n
                           for rm in site.rooms])
        self.phi = cp.Variable((r, n), name="phi_sh", bounds=[np.zeros((r, n)), phi_hi])
        self.t = cp.Variable((r, n + 1), name="t_room")
        dtw = np.broadcast_to(grid.dt_h, (r, n))
        w = site.weights
        self.pen_hi = SlackPenalty("eps_sh_hi", (r, n), w.w1 * dtw, "huber", w.huber_delta_k,
                                   site.solver.huber_segments, pwl)
        self.pen_lo = SlackPenalty("eps_sh_lo", (r, n), w.w2 * dtw, "huber", w.huber_delta_k,
                                   site.solver.huber_segments, pwl)
        self.p_sh = cp.multiply(inv_cop_sh, cp.sum(self.phi, axis=0))
        self.constraints = [
            self.t[:, 0] == self.x0,
            self.t[:, 1:] == cp.multiply(self.a, self.t[:, :-1]) + cp.multiply(self.gb, self.phi)
            + self.w,
            self.t[:, 1:] >= self.lo - self.pen_lo.slack,
            self.t[:, 1:] <= self.hi + self.pen_hi.slack,
            self.p_sh <= site.space_heating.p_max_kw,
        ]


class DhwBlock:
    """eqn:dhw_model, eqn:dhw_cop, eqn:DHW_temp_bound/soft, eqn:power_up_low_constr_DHW."""

    def __init__(self, site: SiteParams, grid: TimeGrid, pwl: bool):
        n, d = grid.n, site.dhw
        rs = resample(d.a, np.zeros(grid.n_base), grid)
        self.a = rs.a
        self.gz = rs.gain * d.b_k_per_kw * d.cop * d.p_max_kw  # K per unit of switch over a step
        self.x0 = cp.Parameter(name="t_dhw0")
        self.w = cp.Parameter(n, name="w_dhw")
        self.lo = cp.Parameter(n, name="t_dhw_lo")
        self.hi = cp.Parameter(n, name="t_dhw_hi")
        self.n_bin = binary_count(site.solver.dhw_binary_steps, n)
        self.z = _switch("z_dhw", n, self.n_bin, pwl)
        self.t = cp.Variable(n + 1, name="t_dhw")
        self.p = d.p_max_kw * self.z
        w = site.weights
        self.pen_hi = SlackPenalty("eps_dhw_hi", (n,), w.w1 * grid.dt_h, "huber",
                                   w.huber_delta_k, site.solver.huber_segments, pwl)
        self.pen_lo = SlackPenalty("eps_dhw_lo", (n,), w.w2 * grid.dt_h, "huber",
                                   w.huber_delta_k, site.solver.huber_segments, pwl)
        self.constraints = [
            self.t[0] == self.x0,
            self.t[1:] == cp.multiply(self.a, self.t[:-1]) + cp.multiply(self.gz, self.z) + self.w,
            self.t[1:] >= self.lo - self.pen_lo.slack,
            self.t[1:] <= self.hi + self.pen_hi.slack,
        ]


class StorageBlock:
    """Battery (eqn:ebat_model … eqn:ebat_soft) or EV (eqn:ev_model … eqn:EV_soc_bound_dep).

    For the EV, ``avail`` (fraction of each step plugged in), ``drive`` (SOC % taken by driving)
    and ``target`` (departure SOC at boundaries 1..N, 0 where none) are Parameters.
    """

    def __init__(self, name: str, p: BatteryParams, grid: TimeGrid, site: SiteParams, pwl: bool,
                 n_bin_setting: int | None, ev: bool):
        n = grid.n
        self.name = name
        base = storage_coefficients(p, site.model_dt_min / 60.0)
        rs = resample(base.a, np.zeros(grid.n_base), grid)
        self.a = rs.a
        self.g_ch = rs.gain * base.b_ch_pct_per_kw
        self.g_ds = rs.gain * base.b_ds_pct_per_kw
        self.x0 = cp.Parameter(name=f"soc_{name}0")
        self.soc = cp.Variable(n + 1, name=f"soc_{name}")
        self.p_ch = cp.Variable(n, name=f"p_{name}_ch", bounds=[0.0, p.p_ch_max_kw])
        self.p_ds = cp.Variable(n, name=f"p_{name}_ds", bounds=[-p.p_ds_max_kw, 0.0])
        self.n_bin = binary_count(n_bin_setting, n) if pwl else 0
        w = site.weights
        span = max(p.soc_min_pct, 1.0)
        self.pen = SlackPenalty(f"eps_{name}", (n,), w.w3 * grid.dt_h, "square", span,
                                site.solver.soc_slack_segments, pwl)
        dyn = cp.multiply(self.a, self.soc[:-1]) + cp.multiply(self.g_ch, self.p_ch) + cp.multiply(
            self.g_ds, self.p_ds)
        self.constraints = [
            self.soc[0] == self.x0,
            self.soc[1:] <= 100.0,  # physical limits: hard, in every solve
            self.soc[1:] >= 0.0,
            self.soc[1:] >= p.soc_min_pct - self.pen.slack,  # SOC_min: soft
        ]
        if p.taper_band_pct > 0:  # CC-CV derating near full / empty, at the step's end SOC
            self.constraints += [
                self.p_ch <= p.p_ch_max_kw / p.taper_band_pct * (100.0 - self.soc[1:]),
                self.p_ds >= -p.p_ds_max_kw / p.taper_band_pct * self.soc[1:],
            ]
        if self.n_bin:
            z = cp.Variable(self.n_bin, boolean=True, name=f"z_{name}")
            self.constraints += [
                self.p_ch[: self.n_bin] <= p.p_ch_max_kw * z,
                self.p_ds[: self.n_bin] >= -p.p_ds_max_kw * (1 - z),
            ]
        self.avail = self.drive = self.target = self.dep_slack = self.unserved = None
        if ev:
            self.avail = cp.Parameter(n, name="ev_avail", nonneg=True)
            self.drive = cp.Parameter(n, name="ev_drive_pct", nonneg=True)
            self.target = cp.Parameter(n, name="ev_target_pct", nonneg=True)
            self.dep_slack = cp.Variable(n, name="ev_dep_slack", nonneg=True)
            # trip energy the EV cannot hold (a trip longer than the stored energy): a named,
            # heavily penalised slack instead of a negative SOC
            self.unserved = cp.Variable(n, name="ev_unserved_trip_pct", nonneg=True)
            dyn = dyn - self.drive + self.unserved
            self.constraints += [
                self.p_ch <= p.p_ch_max_kw * self.avail,
                self.p_ds >= -p.p_ds_max_kw * self.avail,
                self.dep_slack >= self.target - self.soc[1:],
                self.unserved <= self.drive,
            ]
        self.constraints.append(self.soc[1:] == dyn)
        self.params = p

    def reserve(self, site: SiteParams, idx: np.ndarray, with_taper: bool) -> list:
        """Keep ``FlexParams.battery_reserve_kw`` of power free in both directions on steps
        ``idx`` (grid-target mode only: the inverter's loop needs it to absorb what the other
        assets do off-plan). ``with_taper``: the free power is counted against the derated limit
        near full / empty too (window steps; the bounds keep the plain limits so they stay
        feasible from any SOC)."""
        p, r = self.params, site.battery_reserve_kw
        if r <= 0 or len(idx) == 0:
            return []
        net = (self.p_ch + self.p_ds)[idx]
        cons = [net <= p.p_ch_max_kw - r, net >= -p.p_ds_max_kw + r]
        if with_taper and p.taper_band_pct > 0:
            soc = self.soc[1:][idx]
            cons += [net <= p.p_ch_max_kw / p.taper_band_pct * (100.0 - soc) - r,
                     net >= -p.p_ds_max_kw / p.taper_band_pct * soc + r]
        return cons


def stored_kwh(site: SiteParams, soc_bat_pct, soc_ev_pct, t_dhw_c):
    """Energy held in battery, EV and tank as electricity [kWh] (SOC·capacity·η_ds, C·T/COP),
    up to a constant: what the terminal value credits (numbers or cvxpy expressions)."""
    d = site.dhw
    return (soc_bat_pct * site.battery.capacity_kwh / 100.0 * site.battery.eta_ds
            + soc_ev_pct * site.ev.capacity_kwh / 100.0 * site.ev.eta_ds
            + t_dhw_c * (site.model_dt_min / 60.0) / d.b_k_per_kw / d.cop)


@dataclass(frozen=True)
class TrackingSpec:
    """Steps of the grid inside accepted DSO windows (structural: a change rebuilds).

    ``steps``: grid step indices inside a power-target window; ``hard_tol_kw``: if set, the
    deviation is also bounded hard by it (used to re-verify a request before accepting it), and
    the grid caps below are hard too; ``import_steps`` / ``export_steps``: steps inside an
    import / export limit window, where the grid import / export stays at most the window's cap
    (hard with ``hard_tol_kw``, else above the cap is penalised heavily).
    """

    steps: tuple[int, ...]
    hard_tol_kw: float | None = None
    import_steps: tuple[int, ...] = ()
    export_steps: tuple[int, ...] = ()

    @property
    def any(self) -> bool:
        return bool(self.steps or self.import_steps or self.export_steps)

    @property
    def all_steps(self) -> np.ndarray:
        return np.array(sorted({*self.steps, *self.import_steps, *self.export_steps}), dtype=int)


class OcpProblem:
    """The whole-building OCP for one site and grid, in one mode ("milp" or "relaxed").

    With ``tracking``, the objective gains ω₄·Δτ·(P_gtb + P_btg − P̂_fix − P)² on the window steps
    (the paper's tracking term; piecewise-linear in the MILP) with the requested P a Parameter.
    """

    def __init__(self, site: SiteParams, grid: TimeGrid, mode: str = "milp",
                 tracking: TrackingSpec | None = None, reserve_all: bool = False):
        if mode not in ("milp", "relaxed"):
            raise ValueError(f"unknown OCP mode {mode!r}")
        self.site, self.grid, self.mode = site, grid, mode
        pwl = mode == "milp"
        n = grid.n
        self.inv_cop_sh = cp.Parameter(n, name="inv_cop_sh", nonneg=True)
        self.rooms = RoomsBlock(site, grid, pwl, self.inv_cop_sh)
        self.dhw = DhwBlock(site, grid, pwl)
        s = site.solver
        self.bat = StorageBlock("bat", site.battery, grid, site, pwl, s.battery_binary_steps, False)
        self.ev = StorageBlock("ev", site.ev, grid, site, pwl, s.ev_binary_steps, True)
        # PV (eqn:pv forecast as a Parameter; optional curtailment)
        self.p_pv_hat = cp.Parameter(n, name="p_pv_hat", nonpos=True)
        cons = []
        if site.pv.curtailment:
            self.p_pv = cp.Variable(n, name="p_pv", nonpos=True)
            cons.append(self.p_pv >= self.p_pv_hat)
        else:
            self.p_pv = self.p_pv_hat
        self.p_fix = cp.Parameter(n, name="p_fix", nonneg=True)
        # grid (eqn:SH_plus_DHW_power … eqn:net_exchange_min)
        self.big_m = cp.Parameter(name="big_m", nonneg=True)
        self.p_gtb = cp.Variable(n, name="p_gtb", nonneg=True)
        self.p_btg = cp.Variable(n, name="p_btg", nonpos=True)
        self.n_bin_grid = binary_count(s.grid_binary_steps, n) if pwl else 0
        if self.n_bin_grid:
            zg = cp.Variable(self.n_bin_grid, boolean=True, name="z_grid")
            cons += [self.p_gtb[: self.n_bin_grid] <= self.big_m * zg,
                     self.p_btg[: self.n_bin_grid] >= -self.big_m * (1 - zg)]
        self.p_load = (self.rooms.p_sh + self.dhw.p + self.bat.p_ch + self.bat.p_ds + self.ev.p_ch
                       + self.ev.p_ds + self.p_pv + self.p_fix)
        cons += [self.p_gtb + self.p_btg == self.p_load,
                 self.p_gtb <= self.big_m, self.p_btg >= -self.big_m]
        # objective eqn:cost_function
        self.ci_dt = cp.Parameter(n, name="ci_dt", nonneg=True)  # g/kWh · h
        penalties = {p.name: p for p in (self.rooms.pen_hi, self.rooms.pen_lo, self.dhw.pen_hi,
                                         self.dhw.pen_lo, self.bat.pen, self.ev.pen)}
        self.tracking = tracking
        self.p_track = None
        if tracking is not None and tracking.steps:
            idx = np.array(tracking.steps, dtype=int)
            self.p_track = cp.Parameter(len(idx), name="p_track")
            dev = (self.p_gtb + self.p_btg - self.p_fix)[idx] - self.p_track
            span = 2.0 * (tracking.hard_tol_kw or 2.5)
            wt = site.weights.w4 * grid.dt_h[idx]
            for sign in ("pos", "neg"):
                penalties[f"track_{sign}"] = SlackPenalty(
                    f"track_{sign}", (len(idx),), wt, "square", span,
                    site.solver.soc_slack_segments, pwl)
            cons.append(dev == penalties["track_pos"].slack - penalties["track_neg"].slack)
            if tracking.hard_tol_kw is not None:
                cons += [dev <= tracking.hard_tol_kw, dev >= -tracking.hard_tol_kw]
        self.p_import_cap = self.p_export_cap = None
        self.soc_caps: list = []  # (storage block, upper cap, lower cap or None): _soc_headroom
        if tracking is not None:
            hard = tracking.hard_tol_kw is not None
            for kind, steps in (("import", tracking.import_steps),
                                ("export", tracking.export_steps)):
                if not steps:
                    continue
                idx = np.array(steps, dtype=int)
                cap = cp.Parameter(len(idx), name=f"p_{kind}_cap", nonneg=True)
                setattr(self, f"p_{kind}_cap", cap)
                flow = self.p_gtb[idx] if kind == "import" else -self.p_btg[idx]
                if hard:
                    cons.append(flow <= cap)
                else:
                    over = SlackPenalty(f"{kind}_cap_over", (len(idx),),
                                        LIMIT_WEIGHT * grid.dt_h[idx], "huber", 0.1,
                                        site.solver.soc_slack_segments, pwl)
                    penalties[over.name] = over
                    cons.append(flow <= cap + over.slack)
            if hard and tracking.any:
                cons += self.bat.reserve(site, tracking.all_steps, with_taper=True)
                cons += self._soc_headroom(tracking.all_steps)
        if reserve_all:
            cons += self.bat.reserve(site, np.arange(n), with_taper=False)
            cons += self._soc_headroom(np.arange(n))
        self.terminal_g_per_kwh = cp.Parameter(name="terminal_g_per_kwh", nonneg=True)
        self.costs = Costs(
            emissions_g=self.ci_dt @ self.p_gtb,
            terminal_g=self.terminal_g_per_kwh * stored_kwh(site, self.bat.soc[n], self.ev.soc[n],
                                                            self.dhw.t[n]),
            penalties=penalties,
            ev_departure_g=site.weights.w_ev_departure * cp.sum(self.ev.dep_slack),
            ev_unserved_g=UNSERVED_WEIGHT * site.weights.w_ev_departure
            * cp.sum(self.ev.unserved),
        )
        objective = (self.costs.emissions_g + sum(p.cost for p in penalties.values())
                     + self.costs.ev_departure_g + self.costs.ev_unserved_g
                     - self.costs.terminal_g)
        self.constraints = (self.rooms.constraints + self.dhw.constraints + self.bat.constraints
                            + self.ev.constraints + cons
                            + [pen_c for p in penalties.values() for pen_c in p.constraints])
        self.problem = cp.Problem(cp.Minimize(objective), self.constraints)

    def _soc_headroom(self, idx: np.ndarray) -> list:
        """On steps ``idx`` (window steps; every step in the energy bounds) battery and EV keep
        ``FlexParams.soc_headroom_pct`` of charge free below 100 %, the battery as much above
        0 %: what a held power meets that the plan did not foresee (a taper that comes early,
        an asset off-plan) lands in that room instead of in the delivery. The caps are
        Parameters (``soc_caps``) set each solve so that a store already beyond one only has to
        not go further (``set_parameters``)."""
        if self.site.flex.soc_headroom_pct <= 0 or len(idx) == 0:
            return []
        cons = []
        for blk, floor in ((self.bat, True), (self.ev, False)):
            hi = cp.Parameter(name=f"{blk.name}_soc_cap_hi", nonneg=True)
            cons.append(blk.soc[1:][idx] <= hi)
            lo = None
            if floor:  # not the EV: a trip may take it lower whatever the plan does
                lo = cp.Parameter(name=f"{blk.name}_soc_cap_lo", nonneg=True)
                cons.append(blk.soc[1:][idx] >= lo)
            self.soc_caps.append((blk, hi, lo))
        return cons

    @property
    def parameters(self) -> dict[str, cp.Parameter]:
        return {p.name(): p for p in self.problem.parameters()}

    def is_dpp(self) -> bool:
        return self.problem.is_dcp(dpp=True)

    @property
    def n_binaries(self) -> int:
        return sum(int(np.prod(v.shape)) for v in self.problem.variables()
                   if v.attributes.get("boolean"))
