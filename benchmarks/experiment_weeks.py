"""The virtual experiment on the five weeks of the shipped data (issue 3): MPC, baseline and
perfect-forecast MPC on identical inputs, one table row per week, plus run times.

Usage: python benchmarks/experiment_weeks.py [--out DIR] [--weeks 2021-11-15,2021-11-22,...]
Writes DIR/<week>/ (as `simulate --compare`) and DIR/weeks.json; prints a Markdown table.
"""

import argparse
import json
import time
from datetime import date
from pathlib import Path

from prosumer_daemon.app import simulate

WEEKS = ("2021-11-15", "2021-11-22", "2021-11-29", "2021-12-06", "2021-12-13")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="weeks-output")
    ap.add_argument("--weeks", default=",".join(WEEKS))
    ap.add_argument("--scenario", default="nov-2021")
    args = ap.parse_args()
    out = Path(args.out)
    rows = {}
    for w in args.weeks.split(","):
        t = time.perf_counter()
        doc = simulate(args.scenario, ("mpc", "baseline", "perfect"), out / w,
                       start=date.fromisoformat(w))
        doc["wall_s"] = time.perf_counter() - t
        rows[w] = doc
    (out / "weeks.json").write_text(json.dumps(rows, indent=1) + "\n")
    print(table(rows))


def table(rows: dict) -> str:
    head = ("| week | MPC kg | baseline kg | perfect kg | MPC vs baseline | footprint vs baseline "
            "| MPC vs perfect | comfort K·h MPC / baseline (per room) | DHW K·h MPC | EV short "
            "(reachable) kWh | MPC run s | solve median / max s |")
    lines = [head, "|" + "---|" * 12]
    for w, doc in rows.items():
        c = doc["controllers"]
        m, b, p = c["mpc"], c["baseline"]["kpis"], c["perfect"]["kpis"]
        k = m["kpis"]
        comfort = ", ".join(f"{r} {k['comfort_kh'][r]:.1f}/{b['comfort_kh'][r]:.1f}"
                            for r in k["comfort_kh"])
        lines.append(
            f"| {w} | {k['emission_kg']:.2f} | {b['emission_kg']:.2f} | {p['emission_kg']:.2f} "
            f"| {m['reduction_vs_baseline_pct']:.1f} % | "
            f"{m['footprint_reduction_vs_baseline_pct']:.1f} % | {m['gap_to_perfect_pct']:+.1f} % "
            f"| {comfort} | {k['dhw_violation_kh']:.2f} | "
            f"{k['ev_departure_shortfall_reachable_kwh']:.2f} | {k['wall_s']:.0f} | "
            f"{k['solve_s_median']:.3f} / {k['solve_s_max']:.3f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
