"""Closed-loop speed (issue 12): ``simulate`` of one controller over N days of the reference
scenario — history, identification, then the loop (the production Cycle since issue 12) — wall
time per run and per cycle of the loop, medians over ``--runs``; ``--controller demo``: the
``demo`` command instead (its ``wall_s`` is the whole run, history included).

``--compare-rev REV`` runs the same measurement on a git worktree of REV (e.g. the commit before
the one-loop redesign) in a subprocess, one after the other on this machine, and prints the ratio.
Usage: python benchmarks/bench_loop.py [--days 7] [--runs 3]
       [--controller mpc|baseline|perfect|demo]
       [--compare-rev eac750f]
"""

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MEASURE = """
import asyncio, json, sys, tempfile, time
from prosumer_daemon.app import run_demo, simulate
days, runs, ctl = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
out = []
for _ in range(runs):
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        if ctl == "demo":
            k = asyncio.run(run_demo(d, days=days, echo=lambda *a: None))["kpis"]
        else:
            k = simulate("nov-2021", (ctl,), d, days=days)["controllers"][ctl]["kpis"]
        wall = time.perf_counter() - t
        out.append({"total_s": wall, "loop_s": k["wall_s"], "cycles": k["cycles"],
                    "emission_kg": k["emission_kg"]})
print(json.dumps(out))
"""


def measure(tree: Path, days: int, runs: int, controller: str) -> list[dict]:
    env = {"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"}
    res = subprocess.run([sys.executable, "-c", MEASURE, str(days), str(runs), controller],
                         cwd=tree, env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def summary(label: str, rows: list[dict]) -> dict:
    loop = statistics.median(r["loop_s"] for r in rows)
    total = statistics.median(r["total_s"] for r in rows)
    cycles = rows[0]["cycles"]
    print(f"{label:<10} loop median {loop:6.1f} s ({1000 * loop / cycles:5.1f} ms/cycle, "
          f"{cycles} cycles), whole simulate {total:6.1f} s, emission "
          f"{rows[0]['emission_kg']:.2f} kg")
    return {"loop_s": loop, "total_s": total, "cycles": cycles}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=int, default=7)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--controller", default="mpc")
    ap.add_argument("--compare-rev", default=None)
    a = ap.parse_args()
    now = summary("this tree", measure(ROOT, a.days, a.runs, a.controller))
    if a.compare_rev:
        with tempfile.TemporaryDirectory() as d:
            tree = Path(d) / "rev"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-f",
                            str(tree), a.compare_rev], check=True, capture_output=True)
            try:
                old = summary(a.compare_rev[:10], measure(tree, a.days, a.runs, a.controller))
            finally:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                                str(tree)], capture_output=True)
        print(f"loop this tree / {a.compare_rev[:10]} = {now['loop_s'] / old['loop_s']:.2f}")


if __name__ == "__main__":
    main()
