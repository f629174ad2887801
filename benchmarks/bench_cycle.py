"""Full-cycle benchmark (issues 4, 11): MPC + both energy-bound solves + the 15-min envelope, and
the time from a valid DSO request to new setpoints (validation and the re-verification solve,
whose plan is executed). ``before``: the same with the MPC re-solved after the acceptance (the
behaviour before issue 11), measured in the same run for the ratio.

Medians over several start times of the reference scenario after one warm-up, for 3 and 30 rooms.
Goals (issue 11): request → setpoints ≤ 0.3 s / ≤ 0.5 s, full cycle ≤ 0.2 s / ≤ 0.5 s.
Usage: python benchmarks/bench_cycle.py [--runs 5] [--json FILE]
"""

import argparse
import json
import statistics
import time
from datetime import UTC, datetime, timedelta

from prosumer_daemon.bench import scaled_site
from prosumer_daemon.config import load_site_config
from prosumer_daemon.flex.bands import band
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.simulation.flex_experiment import FlexAgent, ScriptedRequest
from prosumer_daemon.simulation.scenario import default_state, reference_forecasts


def case(site, rooms: int, t0: datetime, runs: int, resolve: bool = False) -> dict:
    s = scaled_site(site, rooms)
    ctl = MpcController(s, warm_start=False)
    agent = FlexAgent(s, ctl, [], resolve_after_accept=resolve)  # built once, like the daemon's
    cycle, mpc_s, env_s, req_s, decisions = [], [], [], [], []
    for i in range(runs + 1):
        t = t0 + timedelta(hours=5 * i)
        fc = reference_forecasts(s, t)
        st = default_state(s, fc)
        ctl.set_windows([])
        agent.service.commitments.clear()
        a = time.perf_counter()
        plan = ctl.make_step(st, fc)
        b = time.perf_counter()
        env = agent.envelope(plan, fc)
        c = time.perf_counter()
        # a request inside the envelope: the middle of the 2-h band from +3 h
        lo, hi = band(env.bands, 12, 8)
        agent._pending = [ScriptedRequest(t + timedelta(hours=3), t + timedelta(hours=5),
                                          0.5 * (lo + hi), t)]
        agent.after_plan(st, fc, plan)
        if i == 0:
            continue  # warm-up
        cycle.append(c - a)
        mpc_s.append(b - a)
        env_s.append(c - b)
        log = agent.logs[-1]
        decisions.append(log.decision if log.decision == "ACCEPTED" else log.reason_code)
        if log.response_s is not None:
            req_s.append(log.response_s)
    return {"rooms": rooms, "runs": runs,
            "cycle_median_s": statistics.median(cycle), "cycle_max_s": max(cycle),
            "mpc_median_s": statistics.median(mpc_s),
            "bounds_and_envelope_median_s": statistics.median(env_s),
            "request_to_setpoints_median_s": statistics.median(req_s) if req_s else None,
            "request_to_setpoints_max_s": max(req_s) if req_s else None,
            "decisions": decisions}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="config/site.example.yaml")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    site = load_site_config(args.config)
    t0 = datetime(2021, 11, 15, 0, tzinfo=UTC)
    out = []
    for rooms in (3, 30):
        for label, resolve in (("before", True), ("after", False)):
            c = case(site, rooms, t0, args.runs, resolve)
            c["variant"] = label
            out.append(c)
            req = c["request_to_setpoints_median_s"]
            print(f"{rooms:>2} rooms, {label:<6}: full cycle median {c['cycle_median_s']:.3f} s "
                  f"(max {c['cycle_max_s']:.3f}; MPC {c['mpc_median_s']:.3f}, bounds+envelope "
                  f"{c['bounds_and_envelope_median_s']:.3f}); request -> setpoints median "
                  f"{'n/a' if req is None else f'{req:.3f}'} s (max "
                  f"{c['request_to_setpoints_max_s']:.3f}); decisions {c['decisions']}")
        b, a = out[-2]["request_to_setpoints_median_s"], out[-1]["request_to_setpoints_median_s"]
        if a and b:
            print(f"{rooms:>2} rooms: request -> setpoints after/before = {a / b:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
