"""The reliability soak (``prosumer-daemon chaos``): ``demo`` with random faults, counted per
cycle (``runtime.chaos``)."""

from __future__ import annotations

from pathlib import Path

from prosumer_daemon.app.demo import run_demo

CHAOS_READ_DEADLINE_S = 2.0  # the soak's read/forecast deadline (a slow historian exceeds it)

async def run_chaos(out_dir: str | Path = "chaos-output", cycles: int = 2000, seed: int = 0, *,
                    history_days: int = 1, echo=print, every: int = 50) -> dict:
    """The soak: ``run_demo`` for ``cycles`` accelerated cycles with a seeded random fault
    schedule (``runtime/chaos.py``); returns the figures (also the ``--json`` document)."""
    import json
    import sqlite3
    import time as _time
    from dataclasses import asdict

    from prosumer_daemon.runtime import chaos as ch

    wall0 = _time.perf_counter()
    schedule = ch.make_schedule(cycles, seed)
    events: list[dict] = []
    rss: list[float] = []
    limits: dict = {}

    def observe(kind: str, data) -> None:
        if kind == "limits":
            limits.update(ch.limits_from_maps(data))
            return
        # what soak_metrics needs: the written values are checked here, once, and not kept
        # (≈ 1 KB a cycle the soak would count as memory growth)
        data["unsafe"] = ch.unsafe_writes(data.pop("written", None) or {}, limits)
        events.append(data)
        rss.append(ch.rss_mb())
        if echo is not None and (data["crash"] or len(events) % every == 0):
            echo(f"cycle {len(events)}/{cycles}: level {data['level']}, rss {rss[-1]:.0f} MB"
                 + (f", CRASH {data['crash']}" if data["crash"] else ""))

    await run_demo(out_dir, cycles=cycles, seed=seed, history_days=history_days,
                   echo=lambda _line: None, faults=ch.fault_actions(schedule), observe=observe,
                   timeseries=False, read_deadline_s=CHAOS_READ_DEADLINE_S)
    with sqlite3.connect(Path(out_dir) / "audit.sqlite") as db:
        payloads = {cid: json.loads(p) for cid, p in
                    db.execute("select cycle_id, payload from prosumer_audit")}
    m = ch.soak_metrics(events, schedule, payloads, limits, rss_mb=rss)
    m["refused_point_writes"] = sum(e["refused"] for e in events)
    m.update(seed=seed, wall_s=round(_time.perf_counter() - wall0, 1),
             schedule=[asdict(f) for f in schedule])
    return m
