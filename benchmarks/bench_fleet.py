"""Fleet throughput benchmark on Dask (prints figures; not a timed test; issue 16).

The same generated fleet — ``--buildings`` buildings × ``--days`` days drawn by the fleet spec's
seeded generator (``prosumer_daemon.fleet.spec.generated``; the distributions are those of the
commented generator in ``config/fleet.example.yaml``), each building with its twin history, the
identification and the controllers of ``simulate --compare`` — is run by
``fleet.runner.run_fleet`` on a fresh ``LocalCluster`` of 1 worker and of 2 workers (the
runner's own cluster settings: single-threaded processes, BLAS threads 1), ``--repeats`` times
each, alternating the order (1, 2, 2, 1, …) so that a drift in the machine's load falls on both.
Every run writes into a fresh folder (a run is resumable: a rerun into the same folder would
skip every building).

Printed per worker count (medians over the repeats, range in brackets):

* building-days per minute: building-days run / the run's wall time (``FleetRun.wall_s``:
  materialisation, every task, the table; the cluster's start-up is timed apart);
* the ratio against the first worker count (the baseline, measured in the same process), and
  the ratio the fleet's granularity allows at best (the 1-worker tasks' times list-scheduled in
  submission order on k workers: a few uneven buildings cannot reach k);
* peak memory per worker: the peak RSS each worker process reports at the end of the run
  (``FleetRun.workers``, recorded by the runner);
* CPU per building-day: user + system CPU of the worker processes over the run (read on each
  worker before and after it) / building-days; and the client process's CPU (scheduler,
  materialisation, the table).

The extrapolation (``--extrapolate-cores N``, one single-threaded worker per core) takes the
CPU per building of the baseline runs and splits it, by the task records, into a fixed part
(history, identification, loading: task wall − the controllers' wall) and a part per simulated
day (the controllers' wall / days), so that a building-week is fixed + 7 × per-day, with the
measured history length. 10,000 building-weeks then cost that many core-hours; on N cores the
wall time is given at perfect scaling and at the parallel efficiency measured here with the
largest worker count (ratio / k), plus the client's serial head (run_fleet materialises, writes
and checks every building's files before the first task; timed here once per building), with
the memory of N workers at the measured peak. It is an estimate from one machine's cores and
this fleet's mix of buildings; on this machine the client and the scheduler share the workers'
cores, on a cluster they do not.

Usage: python benchmarks/bench_fleet.py [--buildings 8] [--days 1] [--repeats 3]
           [--workers 1,2] [--history-days 7] [--controllers mpc,baseline,selfconsumption,perfect]
           [--envelope-at 18:00] [--seed 2021] [--extrapolate-cores 64[,256]]
           [--building-weeks 10000] [--out-root DIR] [--keep] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import yaml

from prosumer_daemon.app.wiring import memory_field
from prosumer_daemon.fleet.materialise import check_building, materialise
from prosumer_daemon.fleet.runner import dask_client, run_fleet
from prosumer_daemon.fleet.spec import CONTROLLERS, load_fleet

ROOT = Path(__file__).resolve().parents[1]
START = "2021-11-17"
#: the commented generator of config/fleet.example.yaml
GENERATOR = {
    "rooms": {"integers": [1, 6]},
    "insulation_scale": {"normal": [1.0, 0.25], "clip": [0.5, 1.8]},
    "tank_l": {"choice": [200, 300, 500], "weights": [1, 2, 1]},
    "battery_kwh": {"choice": [0, 5, 10, 17.5]},
    "ev": {"bernoulli": 0.6},
    "ev_shift_h": {"uniform": [-2, 3], "round_to": 0.25},
    "pv_kwp": {"uniform": [0, 15], "round_to": 0.5},
    "pv_azimuth_deg": {"uniform": [90, 270]},
    "load_scale": {"uniform": [0.5, 1.8]},
    "hot_water_scale": {"uniform": [0.4, 2.0]},
}


def worker_cpu_s() -> dict:
    """On a worker (``Client.run``): its process's user + system CPU seconds so far."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return {"pid": os.getpid(), "cpu_s": ru.ru_utime + ru.ru_stime}


def write_spec(path: Path, args) -> Path:
    doc = {
        "name": "bench-fleet",
        "description": f"bench_fleet.py: {args.buildings} generated buildings",
        "seed": args.seed,
        "period": {"start": START, "days": args.days, "history_days": args.history_days,
                   "timezone": "Europe/Zurich"},
        "controllers": list(args.controllers),
        "envelope_at": list(args.envelope_at),
        "identify": True,
        "base": {"site": str(ROOT / "config" / "site.example.yaml"),
                 "twin": str(ROOT / "config" / "twin.example.yaml")},
        "generator": {"count": args.buildings, "id_prefix": "gen", **GENERATOR},
    }
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def list_schedule(times: list[float], k: int) -> float:
    """Makespan of ``times`` taken in order, each by the first free of ``k`` workers."""
    free = [0.0] * k
    for t in times:
        i = min(range(k), key=free.__getitem__)
        free[i] += t
    return max(free) if free else 0.0


def one_run(plan, out: Path, workers: int) -> dict:
    """One fleet run on a fresh cluster of ``workers`` workers into the fresh folder ``out``."""
    t0 = time.perf_counter()
    with dask_client(None, workers) as client:
        client.wait_for_workers(workers)
        startup_s = time.perf_counter() - t0
        cpu0 = client.run(worker_cpu_s)
        main0 = time.process_time()
        run = run_fleet(plan, out, field=memory_field, scheduler=client.scheduler.address,
                        workers=workers)
        main_cpu = time.process_time() - main0
        cpu1 = client.run(worker_cpu_s)
    worker_cpu = {a: cpu1[a]["cpu_s"] - cpu0[a]["cpu_s"] for a in cpu1 if a in cpu0}
    if run.skipped:
        raise SystemExit(f"{out}: {len(run.skipped)} buildings skipped — not a fresh folder")
    bdays = len(run.ran) * plan.days
    tasks = {}
    for b in run.ran:
        rec = run.records[b]
        ctl = sum(float(k.get("wall_s") or 0.0) for k in rec.get("controllers", {}).values())
        tasks[b] = {"wall_s": float(rec.get("wall_s") or 0.0), "controllers_wall_s": ctl,
                    "history_wall_s": rec.get("history_wall_s"),
                    "rooms": len(rec.get("rooms") or []), "worker_pid": rec["worker"]["pid"]}
    return {
        "workers": workers, "out": str(out), "startup_s": startup_s, "wall_s": run.wall_s,
        "buildings_ran": len(run.ran), "failed": run.failed, "building_days": bdays,
        "building_days_per_min": bdays / (run.wall_s / 60.0) if run.wall_s > 0 else None,
        "worker_cpu_s": worker_cpu, "worker_cpu_total_s": sum(worker_cpu.values()),
        "cpu_s_per_building_day": sum(worker_cpu.values()) / bdays if bdays else None,
        "client_cpu_s": main_cpu,
        "peak_rss_mb": {a: w.get("peak_rss_mb") for a, w in run.workers.items()},
        "peak_rss_mb_max": max((w.get("peak_rss_mb") or 0.0 for w in run.workers.values()),
                               default=None),
        "out_bytes": folder_bytes(out), "tasks": tasks, "_run": run,
    }


def med(values):
    v = [x for x in values if x is not None]
    return statistics.median(v) if v else None


def rng_text(values, fmt: str) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "–"
    m = format(statistics.median(v), fmt)
    return m if len(v) == 1 else f"{m} [{format(min(v), fmt)}–{format(max(v), fmt)}]"


def summarise(runs: list[dict], counts: list[int], plan) -> dict:
    base = counts[0]
    by = {k: [r for r in runs if r["workers"] == k] for k in counts}
    base_rate = med(r["building_days_per_min"] for r in by[base])
    base_tasks = [r["tasks"] for r in by[base]]
    order = [b.id for b in plan.buildings]
    # the baseline's task times per building (median over repeats), in submission order
    t_med = [med(t[b]["wall_s"] for t in base_tasks if b in t) for b in order]
    t_med = [t for t in t_med if t is not None]
    out = {}
    for k in counts:
        rate = med(r["building_days_per_min"] for r in by[k])
        bound = (list_schedule(t_med, base) / list_schedule(t_med, k)) if t_med else None
        task_walls = [t["wall_s"] for r in by[k] for t in r["tasks"].values()]
        out[k] = {
            "runs": len(by[k]),
            "building_days_per_min_median": rate,
            "building_days_per_min": [r["building_days_per_min"] for r in by[k]],
            "wall_s_median": med(r["wall_s"] for r in by[k]),
            "startup_s_median": med(r["startup_s"] for r in by[k]),
            "ratio_vs_baseline": (rate / base_rate) if rate and base_rate else None,
            "ratio_granularity_bound": bound,
            "peak_rss_mb_per_worker_median": med(r["peak_rss_mb_max"] for r in by[k]),
            "peak_rss_mb_per_worker_max": max((r["peak_rss_mb_max"] or 0.0 for r in by[k]),
                                              default=None),
            "cpu_s_per_building_day_median": med(r["cpu_s_per_building_day"] for r in by[k]),
            "client_cpu_s_median": med(r["client_cpu_s"] for r in by[k]),
            "task_wall_s_median": med(task_walls),
            "failed": sorted({b for r in by[k] for b in r["failed"]}),
        }
    return out


def extrapolate(runs: list[dict], summary: dict, counts: list[int], plan, cores: list[int],
                weeks: int, materialise_s_per_building: float) -> dict:
    base = [r for r in runs if r["workers"] == counts[0]]
    cpu_per_building = med(r["worker_cpu_total_s"] / r["buildings_ran"]
                           for r in base if r["buildings_ran"])
    if cpu_per_building is None:
        return None
    wall = sum(t["wall_s"] for r in base for t in r["tasks"].values())
    ctl = sum(t["controllers_wall_s"] for r in base for t in r["tasks"].values())
    f_fixed = (wall - ctl) / wall if wall > 0 else 0.0
    fixed_cpu = f_fixed * cpu_per_building
    day_cpu = (1.0 - f_fixed) * cpu_per_building / plan.days
    week_cpu = fixed_cpu + 7 * day_cpu
    kmax = counts[-1]
    ratio = summary[kmax]["ratio_vs_baseline"]
    eff = (ratio * counts[0] / kmax) if ratio and kmax != counts[0] else None
    rss = summary[kmax]["peak_rss_mb_per_worker_max"]
    core_h = weeks * week_cpu / 3600.0
    serial_h = weeks * materialise_s_per_building / 3600.0
    per_cores = {}
    for n in cores:
        ideal_h = core_h / n
        per_cores[n] = {"wall_h_perfect": ideal_h + serial_h,
                        "wall_h_at_measured_efficiency": (ideal_h / eff + serial_h)
                        if eff else None,
                        "worker_memory_gb": n * rss / 1024.0 if rss else None}
    return {"cpu_s_per_building_measured": cpu_per_building, "fixed_share": f_fixed,
            "fixed_cpu_s_per_building": fixed_cpu, "cpu_s_per_simulated_day": day_cpu,
            "cpu_s_per_building_week": week_cpu, "history_days": plan_history_days(plan),
            "building_weeks": weeks, "core_hours": core_h,
            "client_materialise_h": serial_h, "parallel_efficiency": eff,
            "per_cores": per_cores}


def plan_history_days(plan) -> int:
    return (plan.start - plan.history_start).days


def print_extrapolation(ext: dict, base: int, plan) -> None:
    print(f"\nextrapolation (from the {base}-worker runs' CPU, {ext['history_days']} day(s) of "
          f"history per building, controllers {', '.join(plan.controllers)}):")
    print(f"  CPU per building: {ext['fixed_cpu_s_per_building']:.0f} s fixed (history, "
          f"identification; {ext['fixed_share'] * 100:.0f} % of the measured task) + "
          f"{ext['cpu_s_per_simulated_day']:.0f} s per simulated day → "
          f"{ext['cpu_s_per_building_week']:.0f} s per building-week")
    print(f"  {ext['building_weeks']:,} building-weeks: {ext['core_hours']:,.0f} core-hours; "
          f"the client's serial head {ext['client_materialise_h'] * 60:.1f} min")
    eff = ext["parallel_efficiency"]
    for n, e in ext["per_cores"].items():
        at = (f", {e['wall_h_at_measured_efficiency']:.1f} h at the measured efficiency "
              f"{eff * 100:.0f} %" if e["wall_h_at_measured_efficiency"] else "")
        mem = f"; {e['worker_memory_gb']:.1f} GB for {n} workers" if e["worker_memory_gb"] else ""
        print(f"  on {n} cores: {e['wall_h_perfect']:.1f} h at perfect scaling{at}{mem}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buildings", type=int, default=8, help="generated buildings")
    ap.add_argument("--days", type=int, default=1, help="test days per building (from "
                    f"{START}; at most 42)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per worker count")
    ap.add_argument("--workers", default="1,2", help="worker counts, the first the baseline")
    ap.add_argument("--history-days", type=int, default=7, help="twin history per building")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--envelope-at", default="18:00",
                    help='envelope instants, comma-separated ("" for none)')
    ap.add_argument("--seed", type=int, default=2021, help="the fleet's generator seed")
    ap.add_argument("--extrapolate-cores", default="64",
                    help="cluster sizes to extrapolate to (cores = workers), comma-separated")
    ap.add_argument("--building-weeks", type=int, default=10_000)
    ap.add_argument("--out-root", type=Path, default=None,
                    help="where each run's fresh folder goes (default: a temporary folder)")
    ap.add_argument("--keep", action="store_true", help="keep the run folders (and write the "
                    "last run's report.md)")
    ap.add_argument("--json", type=Path, default=None, help="write every figure to this file")
    args = ap.parse_args()
    args.controllers = [c for c in args.controllers.split(",") if c]
    args.envelope_at = [t for t in args.envelope_at.split(",") if t]
    counts = [int(k) for k in args.workers.split(",") if k]
    cores = [int(n) for n in args.extrapolate_cores.split(",") if n]
    if args.buildings < 1 or args.repeats < 1 or not counts or min(counts) < 1:
        ap.error("--buildings, --repeats and --workers need positive values")

    made_root = args.out_root is None
    root = Path(tempfile.mkdtemp(prefix="bench-fleet-")) if made_root else args.out_root
    root.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    session = root / f"bench-{stamp}-{os.getpid()}"
    session.mkdir()
    plan = load_fleet(write_spec(session / "fleet.yaml", args))
    # the run's serial head on the client (run_fleet: materialise, then write and check every
    # building's files before the first task), timed once into a scratch folder
    t = time.perf_counter()
    _, files = materialise(plan)
    probe = session / "materialise-probe"
    for bf in files:
        bf.write(probe)
        check_building(probe, bf)
    mat_s = (time.perf_counter() - t) / len(plan.buildings)
    shutil.rmtree(probe, ignore_errors=True)
    rooms = [b.rooms for b in plan.buildings]
    print(f"fleet: {len(plan.buildings)} generated buildings (seed {plan.seed}; rooms "
          f"{min(rooms)}–{max(rooms)}, {sum(rooms)} in all) × {plan.days} day(s) from "
          f"{plan.start}, {plan_history_days(plan)} day(s) of history, controllers "
          f"{', '.join(plan.controllers)}; envelopes at {', '.join(args.envelope_at) or '–'}")
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start; "
          f"client's serial materialisation {mat_s * 1000:.0f} ms per building")
    print(f"runs into fresh folders under {session}")

    runs: list[dict] = []
    t_all = time.perf_counter()
    schedule = [(r, k) for r in range(args.repeats)
                for k in (counts if r % 2 == 0 else list(reversed(counts)))]
    try:
        for r, k in schedule:
            out = session / f"w{k}-r{r + 1}"
            res = one_run(plan, out, k)
            runs.append(res)
            rss = ", ".join(f"{v:.0f}" for v in res["peak_rss_mb"].values() if v)
            fail = f", {len(res['failed'])} FAILED" if res["failed"] else ""
            print(f"  repeat {r + 1}, {k} worker(s): {res['building_days']} building-days "
                  f"in {res['wall_s']:.1f} s = {res['building_days_per_min']:.2f} per min "
                  f"(cluster start {res['startup_s']:.1f} s), worker CPU "
                  f"{res['worker_cpu_total_s']:.0f} s, peak RSS {rss} MB{fail}", flush=True)
            if len(runs) == 1 and len(schedule) > 1:
                left = sum(res["worker_cpu_total_s"] / kk + res["startup_s"]
                           for _, kk in schedule[1:])
                print(f"  (estimated time left ≈ {left / 60:.1f} min)", flush=True)
        if args.keep and runs:
            from prosumer_daemon.fleet.report import write_report

            write_report(runs[-1]["_run"])
    finally:
        if not args.keep:
            shutil.rmtree(session, ignore_errors=True)
            if made_root:
                shutil.rmtree(root, ignore_errors=True)

    summary = summarise(runs, counts, plan)
    ext = extrapolate(runs, summary, counts, plan, cores, args.building_weeks, mat_s)
    base = counts[0]
    print(f"\nmedians over {args.repeats} repeat(s) [range]; ratio vs {base} worker(s):")
    print("| workers | building-days/min | wall s | ratio | granularity bound | peak RSS MB per "
          "worker | worker CPU s per building-day | client CPU s | cluster start s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k in counts:
        s = summary[k]
        by = [x for x in runs if x["workers"] == k]
        ratio = "1 (baseline)" if k == base else (f"{s['ratio_vs_baseline']:.2f}"
                                                   if s["ratio_vs_baseline"] else "–")
        bound = f"{s['ratio_granularity_bound']:.2f}" if s["ratio_granularity_bound"] else "–"
        print(f"| {k} | {rng_text([x['building_days_per_min'] for x in by], '.2f')} | "
              f"{rng_text([x['wall_s'] for x in by], '.0f')} | {ratio} | {bound} | "
              f"{rng_text([x['peak_rss_mb_max'] for x in by], '.0f')} | "
              f"{rng_text([x['cpu_s_per_building_day'] for x in by], '.1f')} | "
              f"{rng_text([x['client_cpu_s'] for x in by], '.1f')} | "
              f"{rng_text([x['startup_s'] for x in by], '.1f')} |")
    failed = sorted({b for k in counts for b in summary[k]["failed"]})
    if failed:
        print(f"FAILED buildings (not counted): {', '.join(failed)}")
    kmax = counts[-1]
    ratio = summary[kmax]["ratio_vs_baseline"]
    if kmax != base and ratio:
        goal = 0.85 * kmax / base  # issue 16: ≥ 1.7 for 2 workers vs 1
        print(f"{kmax} vs {base} worker(s): ratio {ratio:.2f} (goal ≥ {goal:.2f}: "
              f"{'met' if ratio >= goal else 'NOT met'}); the fleet's granularity allows "
              f"{summary[kmax]['ratio_granularity_bound']:.2f}")
    if ext is None:
        print("\nno building ran in the baseline runs: no extrapolation")
    else:
        print_extrapolation(ext, base, plan)
    print(f"total benchmark time {(time.perf_counter() - t_all) / 60:.1f} min; load average "
          f"{os.getloadavg()[0]:.2f} at the end" + (f"; folders kept in {session}"
                                                    if args.keep else ""))

    if args.json:
        doc = {"benchmark": "bench_fleet", "when_utc": stamp,
               "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                           "python": sys.version.split()[0]},
               "args": {k: (str(v) if isinstance(v, Path) else v)
                        for k, v in vars(args).items()},
               "fleet": {"buildings": [b.model_dump(mode="json") for b in plan.buildings],
                         "days": plan.days, "history_days": plan_history_days(plan),
                         "controllers": list(plan.controllers)},
               "client_materialise_s_per_building": mat_s,
               "runs": [{k: v for k, v in r.items() if k != "_run"} for r in runs],
               "summary": {str(k): v for k, v in summary.items()},
               "extrapolation": None if ext is None else {
                   **ext, "per_cores": {str(n): e for n, e in ext["per_cores"].items()}}}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
