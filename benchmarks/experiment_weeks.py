"""The virtual experiment on the five shipped weeks (issue 13's must-show table): the MPC with
realistic forecasts, both fixed baselines (``baseline``: the paper's rule, ``selfconsumption``: the
inverter's own mode) and the perfect-forecast MPC on identical inputs, one row per week.

Usage: python benchmarks/experiment_weeks.py [--out DIR] [--weeks 2021-11-15,...] [--resume]
Writes DIR/<week>/ (as `simulate --compare`) and DIR/weeks.json; prints a Markdown table:
emission raw / storage-corrected per controller, reduction of the MPC vs both baselines
(corrected), its gap to perfect (raw and corrected), comfort below / above band per room for the
MPC and the stronger baseline, DHW K·h below / above, EV shortfall.
"""

import argparse
import json
import time
from datetime import date
from pathlib import Path

from readme_section import write_section

from prosumer_daemon.app import simulate

WEEKS = ("2021-11-15", "2021-11-22", "2021-11-29", "2021-12-06", "2021-12-13")
CONTROLLERS = ("mpc", "baseline", "selfconsumption", "perfect")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="weeks-output")
    ap.add_argument("--weeks", default=",".join(WEEKS))
    ap.add_argument("--scenario", default="nov-2021")
    ap.add_argument("--resume", action="store_true", help="keep the weeks DIR/weeks.json has")
    ap.add_argument("--readme", action="store_true",
                    help="also rewrite README.md's section experiment-weeks")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "weeks.json"
    rows = json.loads(path.read_text()) if args.resume and path.exists() else {}
    for w in args.weeks.split(","):
        if w in rows:
            continue
        t = time.perf_counter()
        doc = simulate(args.scenario, CONTROLLERS, out / w, start=date.fromisoformat(w))
        doc["wall_s"] = time.perf_counter() - t
        rows[w] = doc
        path.write_text(json.dumps(rows, indent=1) + "\n")
        print(w, f"{doc['wall_s']:.0f} s", flush=True)
    print(table(rows))
    if args.readme:
        write_section("experiment-weeks", table(rows))


def _per_room(k: dict) -> str:
    return ", ".join(f"{r} {k['comfort_kh'][r]:.1f}/{k['overheat_kh'][r]:.1f}"
                     for r in k["comfort_kh"])


def table(rows: dict) -> str:
    lines = ["| week | MPC kg raw (corr.) | baseline | selfconsumption | perfect | MPC vs baseline "
             "(corr.) | MPC vs selfconsumption (corr.) | gap to perfect raw / corr. | comfort "
             "below/above K·h per room: MPC | stronger baseline | DHW K·h below/above MPC | EV "
             "short kWh |", "|" + "---|" * 12]
    for w, doc in rows.items():
        c = doc["controllers"]
        k = {name: c[name]["kpis"] for name in CONTROLLERS}
        m = c["mpc"]

        kg = {name: f"{v['emission_kg']:.2f} ({v['emission_kg_corrected']:.2f})"
              for name, v in k.items()}
        cut = {b: 100 * (1 - k["mpc"]["emission_kg_corrected"] / k[b]["emission_kg_corrected"])
               for b in ("baseline", "selfconsumption")}
        strong = doc.get("stronger_baseline", "baseline")
        lines.append(
            f"| {w} | {kg['mpc']} | {kg['baseline']} | {kg['selfconsumption']} | {kg['perfect']} "
            f"| {cut['baseline']:.1f} % | {cut['selfconsumption']:.1f} % "
            f"| {m['gap_to_perfect_pct']:+.1f} % / {m['gap_to_perfect_corrected_pct']:+.1f} % "
            f"| {_per_room(k['mpc'])} | {strong}: {_per_room(k[strong])} "
            f"| {k['mpc']['dhw_below_kh']:.2f} / {k['mpc']['dhw_above_kh']:.2f} "
            f"| {k['mpc']['ev_departure_shortfall_kwh']:.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
