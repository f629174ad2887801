"""A peer, side by side (issue 13, item 5): EMHASS as a benchmark controller in our virtual testbed.

Runs, on identical inputs of one scenario week (the reference week by default) and from the same
identified site: our MPC with realistic forecasts (``mpc``) and with perfect forecasts
(``perfect``), EMHASS with perfect forecasts (``emhass``, ``benchmarks/peer/emhass_controller``:
96 × 15 min re-planned every 15 min through the production cycle) and both fixed baselines
(``baseline``, ``selfconsumption``). Prints one table and writes it as Markdown and JSON:
emission raw and storage-corrected, comfort K·h below/above the band (summed over rooms), DHW
K·h below/above, EV departure shortfall, median solve time.

EMHASS is an optional extra used only here, never a runtime dependency:

    make peer-bench            # creates .venv-peer with '.[test,peer]' and runs this script
    .venv-peer/bin/python benchmarks/peer_emhass.py --out peer-output

Options: ``--controllers`` (subset, comma-separated), ``--scenario`` (name or YAML, e.g. a copy
with changed site settings for a probe), ``--start``, ``--days``, ``--emhass-band true|ours``
(EMHASS's hard bands: the comfort bands, or our MPC's planning bands with its back-off).
Without emhass installed, every controller but ``emhass`` still runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from prosumer_daemon.app.wiring import load_site, memory_field  # noqa: E402
from prosumer_daemon.simulation.experiment import (  # noqa: E402
    prepare,
    run_controller,
)
from prosumer_daemon.simulation.kpis import kpis, storage_corrected  # noqa: E402
from prosumer_daemon.simulation.scenario_config import load_scenario  # noqa: E402
from prosumer_daemon.simulation.twin import load_twin_config  # noqa: E402

ORDER = ("mpc", "perfect", "emhass", "baseline", "selfconsumption")
LABEL = {"mpc": "our MPC, realistic forecasts", "perfect": "our MPC, perfect forecasts",
         "emhass": "EMHASS, perfect forecasts", "baseline": "baseline (paper's rules)",
         "selfconsumption": "selfconsumption (rules + inverter mode)"}
PEER_HINT = ("emhass is not installed in this interpreter: create the peer venv with "
             "`make peer-bench` (or python3 -m venv .venv-peer && "
             ".venv-peer/bin/pip install -e '.[test,peer]') and run this script with it")


def emhass_available() -> bool:
    try:
        import emhass.optimization  # noqa: F401
    except ImportError:
        return False
    return True


def row(name: str, k: dict, extra: dict | None = None) -> dict:
    """The table's figures for one run (``kpis`` + ``storage_corrected``)."""
    out = {
        "controller": name,
        "emission_kg": k["emission_kg"],
        "emission_kg_corrected": k["emission_kg_corrected"],
        "comfort_below_kh": float(sum(k["comfort_kh"].values())),
        "comfort_above_kh": float(sum(k["overheat_kh"].values())),
        "comfort_below_kh_per_room": k["comfort_kh"],
        "comfort_above_kh_per_room": k["overheat_kh"],
        "dhw_below_kh": k["dhw_below_kh"],
        "dhw_above_kh": k["dhw_above_kh"],
        "ev_shortfall_kwh": k["ev_departure_shortfall_kwh"],
        "solve_s_median": k["solve_s_median"],
        "import_kwh": k["import_kwh"],
        "export_kwh": k["export_kwh"],
        "fallbacks": k["fallbacks"],
    }
    out.update(extra or {})
    return out


def markdown(rows: list[dict], meta: dict) -> str:
    head = ("| controller | emission kg | corrected kg | comfort below K·h | comfort above K·h "
            "| DHW below K·h | DHW above K·h | EV shortfall kWh | median solve s |")
    lines = [f"Peer table: {meta['scenario']} {meta['start_utc']} … {meta['end_utc']} "
             f"({meta['days']:g} days, seed {meta['seed']}); EMHASS {meta.get('emhass') or '—'}",
             "", head, "|" + "---|" * 9]
    for r in rows:
        s = r["solve_s_median"]
        lines.append(
            f"| {LABEL.get(r['controller'], r['controller'])} | {r['emission_kg']:.2f} "
            f"| {r['emission_kg_corrected']:.2f} | {r['comfort_below_kh']:.1f} "
            f"| {r['comfort_above_kh']:.1f} | {r['dhw_below_kh']:.2f} | {r['dhw_above_kh']:.2f} "
            f"| {r['ev_shortfall_kwh']:.2f} | {'—' if s is None else f'{s:.3f}'} |")
    notes = [r for r in rows if r.get("emhass_stats")]
    for r in notes:
        st = r["emhass_stats"]
        lines += ["", f"EMHASS: {st['solves']} solves, {st['relaxed']} without an integer "
                      f"solution (EMHASS's continuous-relaxation fallback, fractional DHW "
                      f"switch), {st['incumbent']} at its time limit (incumbent), "
                      f"{st['failed']} failed (cycle fell back), {st['bounds_moved']} hard "
                      f"band values moved to the reachable trajectory; EV charged "
                      f"{r['ev_charged_kwh']:.1f} kWh, discharged 0 (no V2H)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="nov-2021")
    ap.add_argument("--start", type=date.fromisoformat, default=None)
    ap.add_argument("--days", type=int, default=None)
    ap.add_argument("--controllers", default=",".join(ORDER))
    ap.add_argument("--emhass-band", choices=("true", "ours"), default="true")
    ap.add_argument("--out", default="peer-output")
    args = ap.parse_args(argv)
    wanted = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in wanted if c not in ORDER]
    if bad:
        ap.error(f"unknown controller(s) {', '.join(bad)} (choose from {', '.join(ORDER)})")
    if "emhass" in wanted and not emhass_available():
        print(f"peer_emhass: {PEER_HINT}; skipping emhass", file=sys.stderr)
        wanted.remove("emhass")
    scn = load_scenario(args.scenario, start=args.start, days=args.days)
    site = load_site(scn.site_path)
    twin_params = load_twin_config(scn.twin_path)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    prep = prepare(scn, site, twin_params)
    print(f"history and identification: {time.perf_counter() - t:.0f} s", flush=True)
    ident = prep.identified
    rooms = list(site.room_names)
    rows = []
    meta = {"scenario": scn.name, "start_utc": scn.start_utc.isoformat(),
            "end_utc": scn.end_utc.isoformat(), "days": scn.days, "seed": scn.seed,
            "identification": ident.report, "emhass_band": args.emhass_band}
    if emhass_available():
        from benchmarks.peer.emhass_controller import emhass_version

        meta["emhass"] = emhass_version()
    import copy

    for name in wanted:
        t = time.perf_counter()
        extra = {}
        done = [0]

        def tick(k: int, name=name, t=t, done=done) -> None:
            done[0] += k
            if done[0] % 96 == 0:
                print(f"  {name}: day {done[0] // 96} done, {time.perf_counter() - t:.0f} s",
                      file=sys.stderr, flush=True)

        if name == "emhass":
            from benchmarks.peer.emhass_controller import EmhassController, describe
            from benchmarks.peer.loop import run_in_loop

            ctl = EmhassController(ident.site, plan_band=args.emhass_band)
            run = run_in_loop(ctl, prep, scn, memory_field, forecasts="perfect",
                              progress=tick)
            st = {k: v for k, v in ctl.stats.items() if k != "solve_s"}
            st["solve_s_median"] = float(np.median(ctl.stats["solve_s"])) \
                if ctl.stats["solve_s"] else None
            df = run.table
            extra = {"emhass_stats": st, "emhass_mapping": describe(ctl),
                     "ev_charged_kwh": float(np.clip(df["p_ev_kw"], 0, None).sum() * 0.25)}
        else:
            import asyncio

            run = asyncio.run(run_controller(
                name, ident.site, copy.deepcopy(prep.twin), scn, prep.inputs, prep.sessions,
                copy.deepcopy(prep.hist), memory_field, scn.start_utc, scn.end_utc,
                progress=tick))
        df = run.table
        k = kpis(df, rooms, 0.25, run.departures)
        k.update(storage_corrected(k, df, run.stored))
        extra.setdefault("ev_charged_kwh", float(np.clip(df["p_ev_kw"], 0, None).sum() * 0.25))
        extra["ev_discharged_kwh"] = float(-np.clip(df["p_ev_kw"], None, 0).sum() * 0.25)
        extra["wall_s"] = time.perf_counter() - t
        extra["ev_departures"] = [d.__dict__ for d in run.departures]
        extra["stored_change_kwh_el"] = k["stored_change_kwh_el"]
        r = row(name, k, extra)
        rows.append(r)
        (out / name).mkdir(exist_ok=True)
        df.to_csv(out / name / "timeseries.csv", index=False)
        print(f"{name}: {r['emission_kg']:.2f} kg ({r['emission_kg_corrected']:.2f} corrected), "
              f"{extra['wall_s']:.0f} s", flush=True)
    rows.sort(key=lambda r: ORDER.index(r["controller"]))
    text = markdown(rows, meta)
    (out / "peer.md").write_text(text)
    (out / "peer.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1,
                                              default=str) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
