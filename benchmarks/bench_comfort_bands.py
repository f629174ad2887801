"""Comfort-band lookup benchmark (prints figures; not a timed test).

Times ``domain.bands.bands_at``: the comfort band of every instant of ``--instants`` quarter
hours from 2021-10-30 22:00 UTC (across the DST change) for a schedule with the example site's
first room rules three times over and one holiday exception, ``--runs`` times, and prints the
median and range (the measurement behind the timed assert of
``tests/config/test_config.py::test_bands_at_is_fast``, 5 ms best of 20, which belongs here).

Usage: python benchmarks/bench_comfort_bands.py [--config config/site.example.yaml]
                                                [--instants 100] [--runs 20]
"""

from __future__ import annotations

import argparse
import statistics
import time
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from prosumer_daemon.config import load_site_config
from prosumer_daemon.domain.bands import bands_at
from prosumer_daemon.domain.params import BandException, BandSchedule

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "site.example.yaml"))
    ap.add_argument("--instants", type=int, default=100)
    ap.add_argument("--runs", type=int, default=20)
    args = ap.parse_args()
    site = load_site_config(args.config)
    schedule = BandSchedule(
        22.0, 23.0, site.rooms[0].band.rules * 3,
        (BandException("2021-12-24T00:00:00", "2021-12-27T00:00:00", 20.0, 24.0),))
    times = list(pd.date_range(datetime(2021, 10, 30, 22, tzinfo=UTC), periods=args.instants,
                               freq="15min").to_pydatetime())
    bands_at(schedule, times, site.timezone)  # warm-up (zone data, imports)
    runs = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        bands_at(schedule, times, site.timezone)
        runs.append(time.perf_counter() - t0)
    print(f"bands_at: {len(schedule.rules)} rules, 1 exception, {args.instants} instants, "
          f"{args.runs} runs, zone {site.timezone}")
    print(f"wall time: median {1e3 * statistics.median(runs):.3f} ms "
          f"(min {1e3 * min(runs):.3f}, max {1e3 * max(runs):.3f})")


if __name__ == "__main__":
    main()
