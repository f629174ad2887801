"""The fleet on Dask distributed: one task per building (``building.run_building``).

* Cluster: a ``LocalCluster`` of ``workers`` processes with one thread each (the embedded
  default), or any running scheduler by address (``dask scheduler`` / ``dask worker`` on
  several machines, dask-jobqueue, dask-kubernetes): the same call. A task carries its
  building's files, so workers need the package but no shared folder.
* Submission is bounded (a few tasks per worker thread in flight), so 10,000 buildings never
  sit in the scheduler's memory at once; results are taken as they complete.
* Resumable: a building whose record (``store``) has the same configuration hash is skipped;
  a changed building (another spec, period or controller list) runs again.
* A worker that dies mid-task (killed, out of memory, its machine lost) is Dask's to handle:
  the scheduler re-runs its tasks elsewhere (up to ``distributed.scheduler.allowed-failures``
  times). The client takes exactly one result per building, and records are keyed by building
  id, so none is lost or counted twice.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from prosumer_daemon.fleet.building import run_building
from prosumer_daemon.fleet.materialise import (
    BuildingFiles,
    check_building,
    materialise,
    write_text_atomic,
)
from prosumer_daemon.fleet.spec import FleetPlan
from prosumer_daemon.fleet.store import Store

WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class FleetRun:
    """What one ``run_fleet`` did."""

    out: Path
    plan: FleetPlan
    buildings: list[str]
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    records: dict[str, dict] = field(default_factory=dict)
    wall_s: float = 0.0
    scheduler: str = ""
    workers: dict[str, dict] = field(default_factory=dict)

    def summary(self) -> dict:
        return {"fleet": self.plan.name, "buildings": len(self.buildings), "ran": self.ran,
                "skipped": self.skipped, "failed": self.failed, "wall_s": self.wall_s,
                "scheduler": self.scheduler, "workers": self.workers,
                "building_days_run": len(self.ran) * self.plan.days,
                "controllers": list(self.plan.controllers)}


def _peak_rss_mb() -> dict:
    import os
    import resource

    return {"pid": os.getpid(),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int):
    """A ``distributed.Client`` on ``scheduler`` (an address) or on a new ``LocalCluster`` of
    ``workers`` single-threaded processes (closed on exit)."""
    from distributed import Client, LocalCluster

    if scheduler:
        client = Client(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR, env=WORKER_ENV)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def resolved_doc(plan: FleetPlan, buildings: list[BuildingFiles]) -> dict:
    """The fleet as run: the period, the controllers, the instants and every building's
    parameters (generated ones included) with its configuration hash."""
    return {"fleet": plan.name, "description": plan.description, "seed": plan.seed,
            "source": str(plan.source),
            "period": {"start": plan.start.isoformat(), "days": plan.days,
                       "history_start": plan.history_start.isoformat(),
                       "timezone": plan.timezone},
            "controllers": list(plan.controllers),
            "envelope_at_utc": [t.isoformat() for t in plan.instants_utc],
            "identify": plan.identify,
            "base": {"site": str(plan.base_site), "twin": str(plan.base_twin)},
            "buildings": [{"id": bf.building, "config_hash": bf.config_hash, **bf.params}
                          for bf in buildings]}


def building_outputs(out: Path, record: dict) -> None:
    """A finished building's files next to its configuration: ``<controller>/kpis.json``,
    ``comparison.json``, ``identification.json`` and ``envelope-<t0>.json`` per instant."""
    folder = out / "buildings" / record["building"]
    for c, k in record.get("controllers", {}).items():
        write_text_atomic(folder / c / "kpis.json", json.dumps(k, indent=1) + "\n")
    write_text_atomic(folder / "comparison.json", json.dumps(
        {"building": record["building"], "scenario": record.get("scenario"),
         "controllers": {c: {"kpis": {k: v for k, v in kp.items()
                                      if k != "ev_departure_details"},
                             **record.get("reductions", {}).get(c, {})}
                         for c, kp in record.get("controllers", {}).items()}}, indent=1) + "\n")
    write_text_atomic(folder / "identification.json",
                      json.dumps(record.get("identification"), indent=1) + "\n")
    for t0, env in record.get("envelopes", {}).items():
        stamp = t0[:16].replace(":", "")
        write_text_atomic(folder / f"envelope-{stamp}.json", json.dumps(env, indent=1) + "\n")


def run_fleet(plan: FleetPlan, out: str | Path, *, field, scheduler: str | None = None,
              workers: int = 2, in_flight_per_thread: int = 2,
              progress: Callable[[int, int, dict], None] | None = None) -> FleetRun:
    """Materialise every building into ``out``, run those not done yet as Dask tasks, stream
    their records and rows, then rewrite the table from the records. ``field``: the field
    device factory handed to every task (picklable: a module-level function).
    ``progress(done, total, record)`` after each building (``record`` None for a skip)."""
    from distributed import as_completed

    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _, buildings = materialise(plan)
    for bf in buildings:
        bf.write(out)
        check_building(out, bf)
    write_text_atomic(out / "fleet.resolved.yaml",
                      yaml.safe_dump(resolved_doc(plan, buildings), sort_keys=False,
                                     allow_unicode=True))
    store = Store(out)
    old = store.load()
    run = FleetRun(out=out, plan=plan, buildings=[bf.building for bf in buildings])
    todo = []
    for bf in buildings:
        rec = old.get(bf.building)
        if rec is not None and rec.get("config_hash") == bf.config_hash:
            run.records[bf.building] = rec
            run.skipped.append(bf.building)
        else:
            todo.append(bf)
    store.rewrite_table(list(run.records.values()))
    total = len(buildings)
    done = len(run.skipped)
    if progress:
        for b in run.skipped:
            progress(done, total, {"building": b, "skipped": True})
    if todo:
        with dask_client(scheduler, workers) as client:
            run.scheduler = client.scheduler.address
            threads = max(1, sum(client.nthreads().values()))
            limit = max(1, in_flight_per_thread * threads)
            pending = list(reversed(todo))
            by_key = {}

            def submit():
                bf = pending.pop()
                payload = {"building": bf.building, "config_hash": bf.config_hash,
                           "files": bf.files, "controllers": list(bf.controllers),
                           "instants_utc": list(bf.instants_utc)}
                fut = client.submit(run_building, payload, field, pure=False,
                                    key=f"fleet-{plan.name}-{bf.building}-{bf.config_hash}")
                by_key[fut.key] = bf
                return fut

            ac = as_completed([submit() for _ in range(min(limit, len(pending)))])
            for fut in ac:
                bf = by_key.pop(fut.key)
                try:
                    rec = fut.result()
                except Exception as err:  # e.g. KilledWorker after too many worker deaths
                    rec = {"building": bf.building, "config_hash": bf.config_hash,
                           "error": f"{type(err).__name__}: {err}"}
                fut.release()
                rec["params"] = bf.params
                done += 1
                if "error" in rec:
                    store.put_error(rec)
                    run.failed[bf.building] = rec["error"]
                else:
                    store.put(rec)
                    store.append(rec)
                    building_outputs(out, rec)
                    run.records[bf.building] = rec
                    run.ran.append(bf.building)
                if progress:
                    progress(done, total, rec)
                if pending:
                    ac.add(submit())
            with contextlib.suppress(Exception):
                run.workers = client.run(_peak_rss_mb)
    current = {bf.building: bf.config_hash for bf in buildings}
    store.rewrite_table([r for b, r in run.records.items() if current.get(b) == r["config_hash"]])
    run.wall_s = time.perf_counter() - t_start
    return run


class ProgressBar:
    """A one-line progress display on a stream (redrawn in place on a terminal, one line per
    building otherwise): ``[#####.....] 3/8 buildings · b-0003 done in 41 s · ETA 3 min``."""

    def __init__(self, stream, width: int = 30):
        self.stream, self.width = stream, width
        self.t0 = time.perf_counter()
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.first_done: float | None = None
        self.n_ran = 0
        self.base = 0

    def __call__(self, done: int, total: int, rec: dict) -> None:
        now = time.perf_counter()
        if rec.get("skipped"):
            what = f"{rec['building']} skipped (done before)"
            self.base = done
        elif "error" in rec:
            what = f"{rec['building']} FAILED: {rec['error'][:80]}"
            self.n_ran += 1
        else:
            what = f"{rec['building']} done in {rec.get('wall_s', 0):.0f} s"
            self.n_ran += 1
        eta = ""
        if self.n_ran and done < total:
            per = (now - self.t0) / self.n_ran
            eta = f" · ETA {per * (total - done) / 60:.1f} min"
        filled = int(self.width * done / total) if total else self.width
        line = (f"[{'#' * filled}{'.' * (self.width - filled)}] {done}/{total} buildings · "
                f"{what}{eta}")
        if self.tty:
            self.stream.write("\r\x1b[2K" + line + ("\n" if done >= total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
