"""Flexibility-band benchmark (prints figures; not a timed test).

Times ``compute_bands`` (every start × duration band of an envelope) and ``grid_form`` (the
classic grid at 1-kW power levels) on random bounds around a random baseline of ``--steps``
15-min steps, ``--runs`` times, and prints the median and range of each (what the former timed
test ``tests/flex/test_flex_bands.py::test_96_steps_are_fast`` bounded at 50 ms for both).

Usage: python benchmarks/bench_flex_bands.py [--steps 96] [--runs 20] [--seed 1]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from prosumer_daemon.flex.bands import compute_bands, cumulative_kwh, grid_form


def envelope(n: int, seed: int) -> tuple:
    """compute_bands' arguments: upper/lower bounds, baseline, power limits, step lengths."""
    rng = np.random.default_rng(seed)
    dt = np.full(n, 0.25)
    base = cumulative_kwh(rng.uniform(0, 3, n), dt)
    up = base + np.concatenate([[0.0], np.cumsum(rng.uniform(0, 2, n))])
    low = base - np.concatenate([[0.0], np.cumsum(rng.uniform(0, 1, n))])
    return up, low, base, np.full(n, -5.0), np.full(n, 11.0), dt


def _ms(times: list[float]) -> str:
    return (f"median {1e3 * statistics.median(times):.2f} ms "
            f"(min {1e3 * min(times):.2f}, max {1e3 * max(times):.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=96)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    env = envelope(args.steps, args.seed)
    levels = np.arange(-6.0, 11.0)
    compute_bands(*env)  # warm-up (imports, first allocation)
    t_bands, t_grid, t_both = [], [], []
    for _ in range(args.runs):
        a = time.perf_counter()
        bands = compute_bands(*env)
        b = time.perf_counter()
        grid_form(bands, levels)
        c = time.perf_counter()
        t_bands.append(b - a)
        t_grid.append(c - b)
        t_both.append(c - a)
    n_bands = sum(len(r) for r in bands.bands)
    print(f"flex bands: {args.steps} steps = {n_bands} bands, {levels.size} power levels, "
          f"{args.runs} runs")
    print(f"compute_bands:        {_ms(t_bands)}")
    print(f"grid_form:            {_ms(t_grid)}")
    print(f"bands + grid:         {_ms(t_both)}")


if __name__ == "__main__":
    main()
