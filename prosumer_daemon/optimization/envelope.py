"""Energy bounds E↑, E↓ of the flexible assets (paper "Flexibility envelope", DESIGN §5).

Two more solves with the MPC's constraints and objectives
J↑ = Σ L_t − κ·e^{−t/ρ}·1ᵀU_t·Δτ_t (consume as early and as much as possible, PV fully curtailed)
J↓ = Σ L_t + κ·e^{−t/ρ}·1ᵀU_t·Δτ_t (as late and little as possible, batteries discharging early,
PV not curtailed), where L_t are the comfort and SOC penalties (exact; the continuous relaxation
on Clarabel, as the paper), U_t the controllable powers (SH, DHW, battery and EV charge and
discharge), t the step's start in hours from now and κ small next to w₁, w₂. Both start from the
same measured state as the MPC (Clarabel takes no warm start, so "initialised from the optimal
state trajectories" is the shared initial state). Built once with Parameters, like the MPC.

The aggregate P is the power of all assets except uncontrolled loads: P↑ = 1ᵀU↑ (PV curtailed to
0), P↓ = 1ᵀU↓ + P̂_pv. The relaxation may let the battery charge and discharge at once, which can
overstate E↑ slightly (DESIGN §4). A bound that crosses the baseline's cumulative energy (possible
with soft constraints) is clamped to the baseline and reported.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import cvxpy as cp
import numpy as np

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan
from prosumer_daemon.domain.timegrid import TimeGrid
from prosumer_daemon.errors import SolverFailed
from prosumer_daemon.optimization.inputs import OcpInputs
from prosumer_daemon.optimization.mpc import set_parameters
from prosumer_daemon.optimization.problem import OcpProblem

CLAMP_TOL_KWH = 1e-6


@dataclass(frozen=True, eq=False)
class SolvedBounds:
    """Cumulative energies at the N+1 boundaries of the MPC grid (first 0) and per-step limits."""

    boundary_h: np.ndarray
    upper_kwh: np.ndarray
    lower_kwh: np.ndarray
    committed_cum_kwh: np.ndarray  # the plan's cumulative energy (what is committed)
    p_up_kw: np.ndarray
    p_down_kw: np.ndarray
    p_min_kw: np.ndarray
    p_max_kw: np.ndarray
    clamped_upper: tuple[int, ...]
    clamped_lower: tuple[int, ...]
    solve_s: float
    raw_upper_kwh: np.ndarray | None = None  # before the clamp to the baseline
    raw_lower_kwh: np.ndarray | None = None

    @property
    def clamped(self) -> bool:
        return bool(self.clamped_upper or self.clamped_lower)


class _Bound:
    """One bound problem on an OCP of its own, so the two can be solved at once."""

    def __init__(self, site: SiteParams, grid: TimeGrid, name: str, sign: float):
        self.name = name
        self.ocp = ocp = OcpProblem(site, grid, "relaxed", reserve_all=True)
        # comfort: no room (nor the tank) below its planning bound by more K·h than the plan
        # plus the acceptance policy's allowance (``EnvelopeProblems.comfort_allowance_kh``)
        self.cap_rooms = cp.Parameter(len(site.rooms), nonneg=True, name="deficit_cap_rooms")
        self.cap_tank = cp.Parameter(nonneg=True, name="deficit_cap_tank")
        dtw = np.broadcast_to(grid.dt_h, (len(site.rooms), grid.n))
        comfort = [cp.sum(cp.multiply(ocp.rooms.pen_lo.slack, dtw), axis=1) <= self.cap_rooms,
                   cp.sum(cp.multiply(ocp.dhw.pen_lo.slack, grid.dt_h)) <= self.cap_tank]
        self.u = (ocp.rooms.p_sh + ocp.dhw.p + ocp.bat.p_ch + ocp.bat.p_ds + ocp.ev.p_ch
                  + ocp.ev.p_ds)
        t_h = grid.boundary_h[:-1]
        f = site.flex
        w = f.reward_g_per_kwh * np.exp(-t_h / f.rho_h) * grid.dt_h
        penalties = (sum(p.cost for p in ocp.costs.penalties.values())
                     + ocp.costs.ev_departure_g + ocp.costs.ev_unserved_g)
        pv = ocp.p_pv == (0.0 if sign < 0 else ocp.p_pv_hat)  # E↑: PV fully curtailed
        self.problem = cp.Problem(cp.Minimize(penalties + sign * (w @ self.u)),
                                  ocp.constraints + [pv, *comfort])

    def solve(self, x: OcpInputs, time_limit_s: float) -> tuple[np.ndarray, dict]:
        """U on the grid and the SOC trajectories of this bound."""
        set_parameters(self.ocp, x)
        prob = self.problem
        try:
            prob.solve(solver=cp.CLARABEL, time_limit=float(time_limit_s))
        except cp.error.SolverError as err:
            raise SolverFailed(f"energy bound {self.name}: Clarabel failed: {err}") from err
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.u.value is None:
            raise SolverFailed(f"energy bound {self.name}: Clarabel returned {prob.status}")
        return np.asarray(self.u.value, float), {"bat": self.ocp.bat.soc.value.copy(),
                                                 "ev": self.ocp.ev.soc.value.copy()}


class EnvelopeProblems:
    """The two bound problems for one site and grid (relaxed, Clarabel), each on its own OCP so
    both are solved at once in two threads (Clarabel releases the GIL; `benchmarks/bench_cycle.py`,
    30 rooms: bounds + envelope 0.44 → 0.28 s on 2 cores)."""

    def __init__(self, site: SiteParams, grid: TimeGrid,
                 comfort_allowance_kh: tuple[float, float] = (np.inf, np.inf)):
        s = replace(site, pv=replace(site.pv, curtailment=True))
        self.site, self.grid = site, grid
        self.comfort_allowance_kh = comfort_allowance_kh  # (per room, tank) beyond the plan
        self.up_bound = _Bound(s, grid, "E_up", -1.0)
        self.down_bound = _Bound(s, grid, "E_down", 1.0)
        self.up, self.down = self.up_bound.problem, self.down_bound.problem
        self.soc_pct: dict[str, np.ndarray] = {}
        # one worker thread for E↓, kept (not a new thread, stack and arena every cycle)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="envelope")

    def is_dpp(self) -> bool:
        return self.up.is_dcp(dpp=True) and self.down.is_dcp(dpp=True)

    def bounds(self, x: OcpInputs, plan: Plan) -> SolvedBounds:
        """E↑/E↓ for the cycle's inputs ``x`` around the MPC's ``plan`` (same grid)."""
        if plan.n != self.grid.n:
            raise ValueError(f"plan has {plan.n} steps, the envelope grid {self.grid.n}")
        t = time.perf_counter()
        deficit = plan.deficit_kh()
        room_kh, tank_kh = self.comfort_allowance_kh
        caps = np.array([deficit[r.name] for r in self.site.rooms]) + min(room_kh, 1e6)
        for b in (self.up_bound, self.down_bound):
            b.cap_rooms.value = caps
            b.cap_tank.value = deficit["dhw"] + min(tank_kh, 1e6)
        limit = self.site.solver.time_limit_s
        later = self._pool.submit(self.down_bound.solve, x, limit)  # E↓ beside E↑
        try:
            u_up, soc_up = self.up_bound.solve(x, limit)
        finally:
            u_down, soc_down = later.result()  # never leave a solve running on return
        self.soc_pct = {"bat_up": soc_up["bat"], "ev_up": soc_up["ev"],
                        "bat_down": soc_down["bat"], "ev_down": soc_down["ev"]}
        dt = self.grid.dt_h
        p_up = u_up  # PV fully curtailed
        p_down = u_down + x.p_pv_hat_kw
        zero = np.zeros(1)
        upper = np.concatenate([zero, np.cumsum(p_up * dt)])
        lower = np.concatenate([zero, np.cumsum(p_down * dt)])
        base = np.concatenate([zero, np.cumsum(plan.p_flex_kw * dt)])
        up_bad = tuple(int(k) for k in np.flatnonzero(upper < base - CLAMP_TOL_KWH))
        lo_bad = tuple(int(k) for k in np.flatnonzero(lower > base + CLAMP_TOL_KWH))
        raw_upper, raw_lower = upper, lower
        upper, lower = np.maximum(upper, base), np.minimum(lower, base)
        s, ev = self.site, self.site.ev
        p_max = (s.space_heating.p_max_kw + s.dhw.p_max_kw + s.battery.p_ch_max_kw
                 + ev.p_ch_max_kw * x.ev_avail)
        p_min = -s.battery.p_ds_max_kw - ev.p_ds_max_kw * x.ev_avail + x.p_pv_hat_kw
        return SolvedBounds(
            boundary_h=self.grid.boundary_h, upper_kwh=upper, lower_kwh=lower,
            committed_cum_kwh=base, p_up_kw=p_up, p_down_kw=p_down, p_min_kw=p_min,
            p_max_kw=p_max, clamped_upper=up_bad, clamped_lower=lo_bad,
            solve_s=time.perf_counter() - t, raw_upper_kwh=raw_upper, raw_lower_kwh=raw_lower)
