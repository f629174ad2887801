"""Ablation of the forecast changes of issue 13 (item 4) in the closed loop, on the shipped weeks.

Each variant is the realistic MPC with one forecast setting changed (``ForecastSettings`` fields,
as ``simulate`` takes them) or one forecast replaced by the truth (``oracle``: what that
forecast's error costs at most); the perfect-forecast MPC of the same week is the reference for
the gap. Every run is the production cycle in the virtual testbed (``simulate``).

Usage:
  python benchmarks/forecast_ablation.py [--weeks 2021-11-15,...] [--variants a,b,...]
                                         [--out DIR]
Writes DIR/ablation.json and prints a Markdown table (emission raw / storage-corrected, gap to
perfect on the corrected figure, comfort below band summed over rooms, DHW K·h below / above).
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import date
from pathlib import Path

import yaml
from readme_section import write_section

from prosumer_daemon.app.offline import simulate
from prosumer_daemon.simulation.scenario_config import SHIPPED, load_scenario

WEEKS = ("2021-11-15", "2021-11-22", "2021-11-29", "2021-12-06", "2021-12-13")
#: the round-one forecaster and MPC: persistence load blend, week-ago DHW draws with a 9 K tank
#: back-off, GHI regression for PV, no terminal value, fixed battery setpoints
PREVIOUS = {"load_profile_days": 0, "dhw_model": "week_ago", "pv_model": "ghi"}
PREVIOUS_SITE = {"dhw.band.plan_margin_k": 9.0, "weights.terminal_share": 0.0,
                 "battery.self_consumption_mode": False}
#: name → (ForecastSettings overrides, oracle parts, site-config patch {dotted.path: value}
#: [, controller: "mpc" unless given]); each change alone on top of "previous"; "default" is
#: what the scenario and the site config say now (every change on)
VARIANTS: dict[str, tuple] = {
    "previous": (PREVIOUS, (), PREVIOUS_SITE),
    "load profile 14 d": ({**PREVIOUS, "load_profile_days": 14}, (), PREVIOUS_SITE),
    "DHW profile 21 d": ({**PREVIOUS, "dhw_model": "profile"}, (), PREVIOUS_SITE),
    "DHW profile + margin 6 K": ({**PREVIOUS, "dhw_model": "profile"}, (),
                                 {**PREVIOUS_SITE, "dhw.band.plan_margin_k": 6.0}),
    "DHW profile + margin 4 K": ({**PREVIOUS, "dhw_model": "profile"}, (),
                                 {**PREVIOUS_SITE, "dhw.band.plan_margin_k": 4.0}),
    "week ago + margin 6 K": (PREVIOUS, (), {**PREVIOUS_SITE, "dhw.band.plan_margin_k": 6.0}),
    "PV plane of array": ({**PREVIOUS, "pv_model": "poa"}, (), PREVIOUS_SITE),
    "terminal value 1.0": (PREVIOUS, (), {**PREVIOUS_SITE, "weights.terminal_share": 1.0}),
    "terminal value 0.5": (PREVIOUS, (), {**PREVIOUS_SITE, "weights.terminal_share": 0.5}),
    "battery self-consumption steps": (PREVIOUS, (), {**PREVIOUS_SITE,
                                                      "battery.self_consumption_mode": True}),
    "oracle load": (PREVIOUS, ("load",), PREVIOUS_SITE),
    "default": ({}, (), {}),
    "default + overheating weight w1 400": ({}, (), {"weights.w1": 400.0}),
    "default + overheating weight w1 1000": ({}, (), {"weights.w1": 1000.0}),
    "default + carbon from history": ({"carbon": "history"}, (), {}),
    "default + carbon noisy": ({"carbon": "noisy"}, (), {}),
    "perfect + previous": ({}, (), PREVIOUS_SITE, "perfect"),
}


def patched_scenario(name: str, patch: dict, folder: Path) -> str:
    """A copy of the scenario whose site config has ``patch`` applied (the twin unchanged)."""
    if not patch:
        return name
    scn = load_scenario(name)
    site = yaml.safe_load(scn.site_path.read_text())
    for dotted, value in patch.items():
        node = site
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node[key]
        node[leaf] = value
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "site.yaml").write_text(yaml.safe_dump(site, sort_keys=False))
    doc = yaml.safe_load((SHIPPED / f"{name}.yaml").read_text())
    doc["site"] = str((folder / "site.yaml").resolve())
    doc["twin"] = str(scn.twin_path)
    (folder / "scenario.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(folder / "scenario.yaml")


def summary(k: dict) -> dict:
    return {"emission_kg": k["emission_kg"], "emission_kg_corrected": k["emission_kg_corrected"],
            "comfort_below_kh": sum(k["comfort_kh"].values()),
            "comfort_above_kh": sum(k["overheat_kh"].values()),
            "dhw_below_kh": k["dhw_below_kh"], "dhw_above_kh": k["dhw_above_kh"],
            "ev_shortfall_kwh": k["ev_departure_shortfall_kwh"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weeks", default=",".join(WEEKS))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--out", default="ablation-output")
    ap.add_argument("--scenario", default="nov-2021")
    ap.add_argument("--readme", action="store_true",
                    help="also rewrite README.md's section forecast-ablation")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc: dict = {}
    path = out / "ablation.json"
    if path.exists():  # resumable: keep what an earlier run measured
        doc = json.loads(path.read_text())
    for week in args.weeks.split(","):
        rows = doc.setdefault(week, {})
        start = date.fromisoformat(week)
        if "perfect" not in rows:  # the reference of the gap: the default MPC, perfect forecasts
            c = simulate(args.scenario, ("perfect",), out / week / "perfect", start=start)
            rows["perfect"] = summary(c["controllers"]["perfect"]["kpis"])
        for name in args.variants.split(","):
            if name in rows:
                continue
            settings, oracle, patch, *ctl = VARIANTS[name]
            controller = ctl[0] if ctl else "mpc"
            folder = out / week / name.replace(" ", "_").replace("+", "")
            scenario = patched_scenario(args.scenario, patch, folder / "config")
            t = time.perf_counter()
            c = simulate(scenario, (controller,), folder, start=start, oracle=oracle,
                         forecast_settings=settings)
            rows[name] = summary(c["controllers"][controller]["kpis"])
            rows[name]["wall_s"] = time.perf_counter() - t
            path.write_text(json.dumps(doc, indent=1) + "\n")
            print(week, name, json.dumps(rows[name]), flush=True)
        path.write_text(json.dumps(doc, indent=1) + "\n")
    print(table(doc))
    if args.readme:
        write_section("forecast-ablation", table(doc))


def table(doc: dict) -> str:
    """One row per week and variant; the gap against the perfect-forecast MPC with today's
    settings (``perfect``) and with the previous ones (``perfect + previous``)."""
    lines = ["| week | variant | emission kg (corrected) | gap to perfect (corr.) | gap to "
             "perfect + previous (corr.) | comfort below / above K·h | DHW below / above K·h |",
             "|---|---|---|---|---|---|---|"]

    def gap(r: dict, ref: dict | None) -> str:
        if ref is None or ref is r:
            return ""
        return f"{100 * (r['emission_kg_corrected'] / ref['emission_kg_corrected'] - 1):+.1f} %"

    for week, rows in doc.items():
        for name, r in rows.items():
            lines.append(
                f"| {week} | {name} | {r['emission_kg']:.2f} ({r['emission_kg_corrected']:.2f}) "
                f"| {gap(r, rows.get('perfect'))} | {gap(r, rows.get('perfect + previous'))} "
                f"| {r['comfort_below_kh']:.1f} / {r['comfort_above_kh']:.1f} "
                f"| {r['dhw_below_kh']:.2f} / {r['dhw_above_kh']:.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
