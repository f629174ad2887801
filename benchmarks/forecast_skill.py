"""Forecast skill of each forecaster variant on the five shipped weeks (issue 13, item 4).

Offline, no control loop: for every hour of each week, each forecaster sees only the history
before t0 (the shipped reference data; PV: the twin's uncurtailed PV power) and forecasts the
24-h horizon; errors against what happened. Weather for PV: the truth (model error only) and the
scenario's emulated NWP (what the controller sees).

Usage: python benchmarks/forecast_skill.py [--weeks 2021-11-15,...] [--json OUT]
Prints one Markdown table per signal: RMSE per week (load kW; DHW L per step and the 2-h / 6-h
totals; PV kW over daylight steps and at the first step).
"""

from __future__ import annotations

import argparse
import json
from datetime import timedelta

import numpy as np
import pandas as pd
from readme_section import write_section

from prosumer_daemon.app.wiring import load_site
from prosumer_daemon.forecasting.dhw import DhwForecaster
from prosumer_daemon.forecasting.load import LoadForecaster
from prosumer_daemon.forecasting.pv import PvForecaster
from prosumer_daemon.forecasting.weather import WeatherForecaster
from prosumer_daemon.simulation.reference_data import DATA_START_UTC, load_inputs
from prosumer_daemon.simulation.scenario_config import load_scenario
from prosumer_daemon.simulation.twin import DigitalTwin, load_twin_config

WEEKS = ("2021-11-15", "2021-11-22", "2021-11-29", "2021-12-06", "2021-12-13")
STEP = pd.Timedelta("15min")
N = 96


def rmse(errors) -> float:
    e = np.asarray(errors, float)
    return float(np.sqrt(np.nanmean(np.square(e))))


def week_t0s(week: str, tz: str) -> pd.DatetimeIndex:
    start = pd.Timestamp(week, tz=tz).tz_convert("UTC")
    return pd.date_range(start, start + pd.Timedelta(days=7) - STEP, freq="1h")


def load_skill(p: pd.Series, t0s) -> dict:
    variants = {"blend (day before)": LoadForecaster(1.5, 0),
                "profile 14 d": LoadForecaster(1.5, 14)}
    out = {}
    for name, f in variants.items():
        errs = []
        for t0 in t0s:
            truth = p.reindex(pd.date_range(t0, periods=N, freq=STEP)).to_numpy(float)
            errs.append(f.forecast(t0, p[p.index < t0], N) - truth)
        out[name] = rmse(errs)
    return out


def dhw_skill(d: pd.Series, t0s, tz: str) -> dict:
    variants = {"week ago": DhwForecaster("week_ago"),
                "profile 21 d": DhwForecaster("profile", 21, tz)}
    out = {}
    for name, f in variants.items():
        step, c2, c6 = [], [], []
        for t0 in t0s:
            truth = np.nan_to_num(d.reindex(pd.date_range(t0, periods=N, freq=STEP))
                                  .to_numpy(float))
            e = f.forecast(t0, d[d.index < t0], N).draw_l - truth
            step.append(e)
            c2.append(e[:8].sum())
            c6.append(e[:24].sum())
        out[name] = {"step_l": rmse(step), "2h_l": rmse(c2), "6h_l": rmse(c6)}
    return out


def pv_skill(site, pv: pd.Series, wx: pd.DataFrame, t0s, seed: int, nwp: bool) -> dict:
    out = {}
    for name, poa in (("GHI regression", False), ("POA regression", True)):
        f = PvForecaster(site.pv, plane_of_array=poa)
        w = WeatherForecaster(seed) if nwp else WeatherForecaster(seed, 12.0, 0.0, 0.0)
        errs, first = [], []
        for t0 in t0s:
            idx = pd.date_range(t0, periods=N, freq=STEP)
            fc = f.forecast(t0, pv[pv.index < t0], wx[wx.index < t0], w.forecast(t0, wx, N))
            truth = pv.reindex(idx).to_numpy(float)
            day = wx["ghi_w_per_m2"].reindex(idx).to_numpy(float) > 0
            errs.append(np.where(day, fc - truth, np.nan))
            if day[0]:
                first.append(fc[0] - truth[0])
        out[name] = {"daylight_kw": rmse(errs), "first_step_kw": rmse(first),
                     "bias_daylight_kw": float(np.nanmean(np.concatenate(errs)))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weeks", default=",".join(WEEKS))
    ap.add_argument("--json", default=None)
    ap.add_argument("--readme", action="store_true",
                    help="also rewrite README.md's section forecast-skill")
    args = ap.parse_args()
    scn = load_scenario("nov-2021")
    site = load_site(scn.site_path)
    last = pd.Timestamp(max(args.weeks.split(",")), tz=scn.timezone) + pd.Timedelta(days=9)
    inputs = load_inputs(DATA_START_UTC, last.tz_convert("UTC").to_pydatetime())
    twin = DigitalTwin(load_twin_config(scn.twin_path), DATA_START_UTC, inputs, seed=scn.seed)
    pv = pd.Series(-twin.pv_available_kw(DATA_START_UTC, len(inputs)), index=inputs.index)
    wx = inputs[["t_amb_c", "ghi_w_per_m2"]]
    doc = {}
    for week in args.weeks.split(","):
        t0s = week_t0s(week, scn.timezone)
        t0s = t0s[t0s >= pd.Timestamp(DATA_START_UTC + timedelta(days=8))]
        doc[week] = {"load": load_skill(inputs["p_fix_kw"], t0s),
                     "dhw": dhw_skill(inputs["dhw_draw_l"], t0s, scn.timezone),
                     "pv_true_weather": pv_skill(site, pv, wx, t0s, scn.seed, nwp=False),
                     "pv_nwp": pv_skill(site, pv, wx, t0s, scn.seed, nwp=True)}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(doc, fh, indent=1)
    print(tables(doc))
    if args.readme:
        write_section("forecast-skill", tables(doc))


def tables(doc: dict) -> str:
    weeks = list(doc)
    lines = ["Uncontrolled load, 24-h RMSE [kW]", "", "| week | " + " | ".join(
        doc[weeks[0]]["load"]) + " |", "|---" * (1 + len(doc[weeks[0]]["load"])) + "|"]
    lines += [f"| {w} | " + " | ".join(f"{v:.3f}" for v in doc[w]["load"].values()) + " |"
              for w in weeks]
    names = list(doc[weeks[0]]["dhw"])
    lines += ["", "Hot-water draws, RMSE [L]: per step / 2-h total / 6-h total", "",
              "| week | " + " | ".join(names) + " |", "|---" * (1 + len(names)) + "|"]
    lines += [f"| {w} | " + " | ".join(
        "{step_l:.1f} / {2h_l:.1f} / {6h_l:.1f}".format(**doc[w]["dhw"][n]) for n in names)
        + " |" for w in weeks]
    for key, what in (("pv_true_weather", "true weather"), ("pv_nwp", "emulated NWP")):
        names = list(doc[weeks[0]][key])
        lines += ["", f"PV ({what}), RMSE [kW]: daylight steps / first step (bias)", "",
                  "| week | " + " | ".join(names) + " |", "|---" * (1 + len(names)) + "|"]
        lines += [f"| {w} | " + " | ".join(
            "{daylight_kw:.3f} / {first_step_kw:.3f} ({bias_daylight_kw:+.3f})".format(
                **doc[w][key][n]) for n in names) + " |" for w in weeks]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
