"""The DSO experiment of issue 11: ``simulate --dso-random N`` on the shipped scenario for several
seeds, with and without the battery inverter's grid-target mode, and the envelope-soundness
probe (``--dso-boundary``: requests on the envelope's edge). Prints one markdown table (accepted,
delivered, over-/under-promise, comfort and emission cost of the flexibility) and writes every
run's kpis under ``--out``.

Usage: python benchmarks/dso_experiment.py [--seeds 0,1,2] [--days 14] [--requests 48]
       [--modes grid-target,open-loop] [--boundary] [--workers 2] [--out dso-experiment]
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def one(args: tuple) -> dict:
    seed, days, requests, mode, boundary, out = args
    from prosumer_daemon import app

    folder = Path(out) / f"{'boundary' if boundary else 'random'}-{mode}-seed{seed}"
    doc = app.simulate("nov-2021", ("mpc",), folder, days=days, seed=seed,
                       dso_random=requests, dso_boundary=boundary,
                       grid_target=(mode == "grid-target"))
    k = doc["controllers"]["mpc"]["kpis"]
    return {"seed": seed, "mode": mode, "boundary": boundary, "days": days,
            "summary": k["flex_summary"], "emission_kg": k["emission_kg"],
            "without_requests_emission_kg": k["without_requests"]["emission_kg"],
            "flex_emission_cost_kg": k["flex_emission_cost_kg"], "folder": str(folder)}


def table(rows: list[dict]) -> str:
    def pct(v):
        return "n/a" if v is None else f"{100 * v:.1f} %"
    out = ["| probe | inverter | seed | requests | accepted | finished | delivered ok | "
           "over-promise | under-delivered | at a comfort cost | under-promise | comfort cost "
           "[K·h] | emission cost [kg] |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f = r["summary"]
        out.append(
            f"| {'boundary' if r['boundary'] else 'random'} | {r['mode']} | {r['seed']} | "
            f"{f['requests']} | {f['accepted']} | {f['finished']} | {f['delivered_ok']} | "
            f"{f['over_promised']} ({pct(f['over_promise_rate'])}) | {f['under_delivered']} | "
            f"{f['delivered_at_comfort_cost']} | {f['under_promised']}/"
            f"{f['rejected_by_envelope']} ({pct(f['under_promise_rate'])}) | "
            f"{f['comfort_cost_kh']:.2f} | {r['flex_emission_cost_kg']:+.2f} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--days", type=int, default=14)
    ap.add_argument("--requests", type=int, default=48)
    ap.add_argument("--modes", default="grid-target,open-loop")
    ap.add_argument("--boundary", action="store_true", help="edge requests instead of random")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="dso-experiment")
    a = ap.parse_args()
    jobs = [(int(s), a.days, a.requests, m, a.boundary, a.out)
            for m in a.modes.split(",") for s in a.seeds.split(",")]
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(one, jobs))
    Path(a.out).mkdir(parents=True, exist_ok=True)
    (Path(a.out) / f"{'boundary' if a.boundary else 'random'}.json").write_text(
        json.dumps(rows, indent=1) + "\n")
    print(f"{a.days} days from the nov-2021 scenario, {a.requests} requests per run "
          f"({'on the envelope edge' if a.boundary else 'random, 75 % inside the envelope'}):")
    print(table(rows))


if __name__ == "__main__":
    main()
