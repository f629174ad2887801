"""The ``fleet`` command's composition: the fleet spec, the Dask run with the in-process field
devices of ``simulate`` (``wiring.memory_field``), then the aggregate envelopes and the report.
"""

from __future__ import annotations

from pathlib import Path

from prosumer_daemon.app.wiring import memory_field
from prosumer_daemon.fleet.report import flexibility, write_report
from prosumer_daemon.fleet.runner import FleetRun, run_fleet
from prosumer_daemon.fleet.spec import load_fleet


def fleet(spec: str | Path, out: str | Path, *, scheduler: str | None = None, workers: int = 2,
          days: int | None = None, controllers: tuple[str, ...] | None = None,
          progress=None) -> tuple[FleetRun, dict]:
    """Run (or resume) the fleet of ``spec`` into ``out``; returns the run and the report's
    parts (aggregates, figures, rows)."""
    plan = load_fleet(spec, days=days, controllers=controllers)
    run = run_fleet(plan, out, field=memory_field, scheduler=scheduler, workers=workers,
                    progress=progress)
    return run, write_report(run)


def summary_lines(run: FleetRun, parts: dict) -> list[str]:
    """What the command prints after the run."""
    lines = [f"fleet {run.plan.name}: {len(run.buildings)} buildings, {len(run.ran)} run, "
             f"{len(run.skipped)} skipped (done before), {len(run.failed)} failed, "
             f"{run.wall_s:.0f} s"]
    mpc = [r for r in parts["rows"] if r["controller"] == "mpc"]
    for key, label in (("reduction_corrected_vs_baseline_pct", "vs baseline"),
                       ("reduction_corrected_vs_selfconsumption_pct", "vs selfconsumption")):
        v = sorted(r[key] for r in mpc if r.get(key) is not None)
        if v:
            lines.append(f"  MPC emission reduction {label} (storage-corrected): median "
                         f"{v[len(v) // 2]:.1f} %, range {v[0]:.1f} … {v[-1]:.1f} %")
    for t0, agg in parts["aggregates"].items():
        f = flexibility(agg.message())
        band = f["band_15min_kw"]
        lines.append(f"  aggregate envelope at {t0}: {len(agg.members)} buildings, plan "
                     f"{f['baseline_kw_t0']:.2f} kW, 15-min band from {f['band_start']} "
                     + ("–" if band is None else f"[{band[0]:.2f}, {band[1]:.2f}] kW")
                     + f", up to {f['up_kwh']:.1f} kWh more / {f['down_kwh']:.1f} kWh less")
    for b, err in sorted(run.failed.items()):
        lines.append(f"  FAILED {b}: {err}")
    out = run.out
    lines.append(f"wrote {out / 'results.csv'}, {out / 'report.md'}"
                 + (f", {out / 'aggregate-envelope.json'}" if parts["aggregates"] else ""))
    return lines
