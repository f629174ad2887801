"""Objective gap on the reference scenario: the default MILP, the MILP with the DHW binary on every
step, and the MILP with every binary on every step (as the paper), each scored with the exact
penalties, against the exact continuous relaxation (a lower bound of the true MIQP optimum).

Usage: python benchmarks/objective_gap.py [--config config/site.example.yaml] [--starts 8]
"""

import argparse
import statistics
from dataclasses import replace
from datetime import UTC, datetime, timedelta

from prosumer_daemon.config import load_site_config
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.simulation.scenario import default_state, reference_forecasts


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="config/site.example.yaml")
    ap.add_argument("--starts", type=int, default=8, help="start times, 3 h apart")
    ap.add_argument("--at", default="2021-11-15T00:00:00+00:00")
    args = ap.parse_args()
    s = load_site_config(args.config)
    dhw_all = replace(s, solver=replace(s.solver, dhw_binary_steps=None, time_limit_s=60))
    every = replace(s, solver=replace(s.solver, dhw_binary_steps=None, battery_binary_steps=None,
                                      ev_binary_steps=None, grid_binary_steps=None,
                                      time_limit_s=60))
    ctl = {"default MILP": MpcController(s, "milp"),
           "DHW binary every step": MpcController(dhw_all, "milp"),
           "all binaries every step": MpcController(every, "milp"),
           "relaxation": MpcController(s, "relaxed")}
    t0 = datetime.fromisoformat(args.at).astimezone(UTC)
    gaps = {k: [] for k in ctl if k != "relaxation"}
    times = {k: [] for k in ctl}
    print(f"{'start (UTC)':<22}" + "".join(f"{k:>26}" for k in ctl))
    for i in range(args.starts):
        t = t0 + timedelta(hours=3 * i)
        fc = reference_forecasts(s, t)
        st = default_state(s, fc)
        rep = {k: c.make_step(st, fc).report for k, c in ctl.items()}
        rel = rep["relaxation"].objective_exact_g
        cells = []
        for k, r in rep.items():
            times[k].append(r.wall_s)
            if k == "relaxation":
                cells.append(f"{rel:10.1f} g {r.wall_s:6.3f} s")
            else:
                g = r.objective_exact_g / rel - 1
                gaps[k].append(g)
                cells.append(f"{g:+7.2%} {r.status[:7]:>7} {r.wall_s:5.2f}s")
        print(f"{t.isoformat()[:19]:<22}" + "".join(f"{c:>26}" for c in cells))
    print("\nmedian gap to the relaxation (exact penalties) and median wall time:")
    for k in ctl:
        g = "" if k == "relaxation" else (f"gap median {statistics.median(gaps[k]):+.2%}, "
                                          f"max {max(gaps[k]):+.2%}; ")
        print(f"  {k:<26} {g}wall median {statistics.median(times[k]):.3f} s")


if __name__ == "__main__":
    main()
