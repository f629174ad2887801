"""MPC re-solve benchmark (issue 2 §8): medians of whole re-solves after one warm-up.

Each case builds the OCP once, solves at one start time as warm-up, then re-solves at ``runs``
other start times of the reference scenario with ``warm_start=False`` (true solve times, no MIP
start). Reported per case: median/min/max of the whole re-solve (parameter update, cvxpy's
canonicalisation and the solver), the median split into update+canonicalisation and solver time,
and the first build (problem construction plus the first solve's compilation).
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from dataclasses import replace
from datetime import datetime, timedelta

from prosumer_daemon.domain.params import GridSpec, SiteParams
from prosumer_daemon.domain.timegrid import DEFAULT_STEPS_MIN, UNIFORM_STEPS_MIN
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.simulation.scenario import default_state, reference_forecasts


def scaled_site(site: SiteParams, n_rooms: int) -> SiteParams:
    """The site with ``n_rooms`` rooms (copies of its rooms, cycled) and SH power scaled along."""
    if n_rooms == len(site.rooms):
        return site
    rooms = tuple(replace(site.rooms[i % len(site.rooms)], name=f"room{i:02d}")
                  for i in range(n_rooms))
    scale = n_rooms / len(site.rooms)
    sh = replace(site.space_heating, p_max_kw=site.space_heating.p_max_kw * scale)
    grid = replace(site.grid, big_m_kw=site.grid.big_m_kw + sh.p_max_kw)
    return replace(site, rooms=rooms, space_heating=sh, grid=grid)


def run_case(site: SiteParams, name: str, rooms: int, grid: str, binaries: str,
             t0: datetime, runs: int = 5, spacing_h: float = 3.0) -> dict:
    s = scaled_site(site, rooms)
    steps = DEFAULT_STEPS_MIN if grid == "inequidistant" else UNIFORM_STEPS_MIN
    solver = s.solver if binaries == "default" else replace(s.solver, dhw_binary_steps=None)
    s = replace(s, horizon=GridSpec(steps), solver=solver)
    ctl = MpcController(s, mode="milp", warm_start=False)
    t = time.perf_counter()
    fc = reference_forecasts(s, t0)
    plan = ctl.make_step(default_state(s, fc), fc)
    first = time.perf_counter() - t
    build_s = ctl.build_s + max(first - ctl.build_s - plan.report.solver_s, 0.0)
    walls, solvers, updates, statuses, gaps = [], [], [], [], []
    for i in range(1, runs + 1):
        fc = reference_forecasts(s, t0 + timedelta(hours=spacing_h * i))
        st = default_state(s, fc)
        t = time.perf_counter()
        plan = ctl.make_step(st, fc)
        walls.append(time.perf_counter() - t)
        solvers.append(plan.report.solver_s)
        updates.append(walls[-1] - plan.report.solver_s)
        statuses.append(plan.report.status)
        gaps.append(plan.report.mip_gap)
    return {
        "name": name, "rooms": rooms, "grid": grid, "steps": len(steps), "binaries": binaries,
        "median_s": statistics.median(walls), "min_s": min(walls), "max_s": max(walls),
        "update_s": statistics.median(updates), "solver_s": statistics.median(solvers),
        "build_s": build_s, "runs": runs, "statuses": statuses,
        "max_mip_gap": max((g for g in gaps if g is not None), default=None),
        "n_binaries": plan.report.n_binaries,
    }


CASES = (
    ("3 rooms, inequidistant", 3, "inequidistant", "default"),
    ("3 rooms, uniform 96x15", 3, "uniform", "default"),
    ("10 rooms, inequidistant", 10, "inequidistant", "default"),
    ("30 rooms, inequidistant", 30, "inequidistant", "default"),
    ("3 rooms, inequidistant, DHW binary every step", 3, "inequidistant", "all"),
    ("30 rooms, inequidistant, DHW binary every step", 30, "inequidistant", "all"),
)


def run_benchmark(site: SiteParams, t0: datetime, runs: int = 5, cases=CASES,
                  progress=None) -> dict:
    out = []
    for name, rooms, grid, binaries in cases:
        out.append(run_case(site, name, rooms, grid, binaries, t0, runs))
        if progress:
            progress(out[-1])
    return {
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(),
                    "processor": platform.processor() or platform.machine()},
        "t0": t0.isoformat().replace("+00:00", "Z"),
        "time_limit_s": site.solver.time_limit_s,
        "cases": out,
    }
