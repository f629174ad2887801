"""Full-cycle benchmark (issues 4, 11): MPC + both energy-bound solves + the 15-min envelope, and
the time from a valid DSO request to new setpoints (validation and the re-verification solve,
whose plan is executed), through the production envelope phase (``FlexStage`` and its pump).

Medians over several start times of the reference scenario after one warm-up, for 3 and 30 rooms.
Goals (issue 11): request → setpoints ≤ 0.3 s / ≤ 0.5 s, full cycle ≤ 0.2 s / ≤ 0.5 s. (The
"before" variant of issue 11 — the MPC re-solved after an acceptance — is gone with the code
path; its figures are in that issue's closing note.)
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
from prosumer_daemon.ports import Incoming
from prosumer_daemon.runtime.envelope_stage import FlexStage
from prosumer_daemon.simulation.scenario import default_state, reference_forecasts


class OneRequest:
    """A FlexChannel that holds one request until it is received, and keeps the answers."""

    def __init__(self):
        self.inbox: list[Incoming] = []
        self.answers: list[dict] = []

    def receive(self):
        batch, self.inbox = self.inbox, []
        return batch

    def publish(self, message):
        pass

    def reply(self, incoming, message):
        self.answers.append(message)


def case(site, rooms: int, t0: datetime, runs: int) -> dict:
    s = scaled_site(site, rooms)
    ctl = MpcController(s, warm_start=False)
    channel = OneRequest()
    stage = FlexStage(s, ctl, channel, site_id="bench")  # built once, like the daemon's
    cycle, mpc_s, env_s, req_s, decisions = [], [], [], [], []
    for i in range(runs + 1):
        t = t0 + timedelta(hours=5 * i)
        fc = reference_forecasts(s, t)
        st = default_state(s, fc)
        ctl.set_windows([])
        stage.agent.service.commitments.clear()
        a = time.perf_counter()
        plan = ctl.make_step(st, fc)
        b = time.perf_counter()
        env = stage.agent.publish_envelope(st, fc, plan)
        c = time.perf_counter()
        # a request inside the envelope: the middle of the 2-h band from +3 h
        lo, hi = band(env.bands, 12, 8)
        msg = {"type": "FlexRequest", "schema_version": "1.0", "sent_at": t.isoformat(),
               "site_id": "bench", "request_id": f"00000000-0000-4000-8000-{i:012d}",
               "revision": 1, "envelope_id": str(env.id),
               "window_start": (t + timedelta(hours=3)).isoformat(),
               "window_end": (t + timedelta(hours=5)).isoformat(), "power_kw": 0.5 * (lo + hi)}
        channel.inbox = [Incoming("bench", json.dumps(msg).encode(), t)]
        stage(st, fc, plan, t, True)  # publishes again, then answers the request
        if i == 0:
            continue  # warm-up
        cycle.append(c - a)
        mpc_s.append(b - a)
        env_s.append(c - b)
        ans = [m for m in channel.answers if m["type"] == "FlexRequestResponse"][-1]
        decisions.append(ans["result"] if ans["result"] == "ACCEPTED" else ans["reason_code"])
        req_s.extend(stage.response_s)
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
        c = case(site, rooms, t0, args.runs)
        out.append(c)
        req = c["request_to_setpoints_median_s"]
        print(f"{rooms:>2} rooms: full cycle median {c['cycle_median_s']:.3f} s "
              f"(max {c['cycle_max_s']:.3f}; MPC {c['mpc_median_s']:.3f}, bounds+envelope "
              f"{c['bounds_and_envelope_median_s']:.3f}); request -> setpoints median "
              f"{'n/a' if req is None else f'{req:.3f}'} s; decisions {c['decisions']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
