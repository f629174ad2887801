"""Digital-twin speed benchmark (prints figures; not a timed test).

Simulates ``--days`` of twin time from 2021-11-08 on the shipped reference inputs with a simple
hysteresis controller in the loop (measure → command → 15-min step), ``--runs`` times, and prints
the median and range of the wall time.

Usage: python benchmarks/bench_twin.py [--config config/twin.example.yaml] [--days 7] [--runs 5]
                                       [--dt-s 60]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

from prosumer_daemon.simulation.reference_data import load_ev_sessions, load_inputs
from prosumer_daemon.simulation.twin import DigitalTwin, TwinCommand, load_twin_config

START = datetime(2021, 11, 8, tzinfo=UTC)
ROOT = Path(__file__).resolve().parents[1]


def run_once(params, inputs, sessions, days: int) -> tuple[float, float]:
    """(wall seconds, simulated electric energy in kWh) of one closed-loop run."""
    twin = DigitalTwin(params, START, inputs, sessions, seed=1)
    e_kwh = 0.0
    t0 = time.perf_counter()
    for _ in range(days * 96):
        m = twin.measure()
        cmd = TwinCommand(
            phi_sh_kw={n: 2.0 if t < 22.2 else 0.0 for n, t in m.t_room_c.items()},
            dhw_on=m.t_dhw_avg_c < 55.0,
            p_bat_kw=-1.0 if m.p_pv_kw > -0.5 else 2.0,
            p_ev_kw=7.0 if m.ev_connected and m.soc_ev_pct < 90 else 0.0,
        )
        e_kwh += twin.step(cmd).p_net_kw * 0.25
    return time.perf_counter() - t0, e_kwh


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "twin.example.yaml"))
    ap.add_argument("--days", type=int, default=7)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--dt-s", type=int, default=None, help="override the internal step [s]")
    args = ap.parse_args()
    params = load_twin_config(args.config)
    if args.dt_s is not None:
        params = replace(params, dt_s=args.dt_s)
    end = START + timedelta(days=args.days)
    inputs = load_inputs(START - timedelta(hours=1), end)
    sessions = load_ev_sessions(START - timedelta(days=2), end)
    times = []
    for _ in range(args.runs):
        wall, e_kwh = run_once(params, inputs, sessions, args.days)
        times.append(wall)
    n_sub = args.days * 86_400 // params.dt_s
    med = statistics.median(times)
    print(f"twin: {len(params.rooms)} rooms, {params.dhw.layers} tank layers, dt {params.dt_s} s, "
          f"{args.days} days = {n_sub} sub-steps, {args.runs} runs")
    print(f"wall time: median {med:.3f} s (min {min(times):.3f}, max {max(times):.3f}); "
          f"{1e6 * med / n_sub:.1f} µs per sub-step; speed-up {args.days * 86_400 / med:,.0f}×")
    print(f"net electricity of the last run: {e_kwh:.1f} kWh")


if __name__ == "__main__":
    main()
