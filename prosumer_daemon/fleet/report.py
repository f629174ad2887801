"""The fleet's outputs after a run: the aggregate envelope of each instant
(``aggregate-envelope.json``, a FlexEnvelope; with several instants also
``aggregate-envelope-<t0>.json`` each, and ``aggregate-members.json``: which buildings each sums
and their flexibility), the figures (``figures/``: histograms of the emission reduction vs both
baselines, of comfort and EV shortfall, flexibility per building, the aggregate envelope and its
per-building bands) and ``report.md``, the markdown summary with the distributions and one row
per building. Pure functions of the records, so a resumed run reports the whole fleet."""

from __future__ import annotations

import json
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from prosumer_daemon.fleet.aggregate import Aggregate, aggregate
from prosumer_daemon.fleet.materialise import write_text_atomic
from prosumer_daemon.fleet.store import rows_of

QUANTILES = (0.0, 0.25, 0.5, 0.75, 1.0)


def stamp(t0_iso: str) -> str:
    return t0_iso[:16].replace(":", "")


def flexibility(env: dict) -> dict:
    """A building's flexibility in one envelope: the most energy it can add (``up_kwh``) or
    shed (``down_kwh``) against its plan over the horizon, and the constant-power bands for
    15 min and 1 h from the first start a request may name (t0 + the minimum lead time,
    ``band_start``; absolute kW, None where there is none)."""
    base = np.concatenate([[0.0], np.cumsum(np.asarray(env["baseline_kw"], float)
                                            * np.asarray([s["dt_h"] for s in env["steps"]]))])
    up = np.asarray(env["energy_bounds"]["upper_kwh"], float) - base
    down = base - np.asarray(env["energy_bounds"]["lower_kwh"], float)
    i = first_start(env)
    row = env["bands"][i] if len(env["bands"]) > i else []

    def band(k):
        return list(row[k - 1]) if len(row) >= k else None

    return {"up_kwh": float(up.max()), "down_kwh": float(down.max()),
            "band_start": env["steps"][min(i, len(env["steps"]) - 1)]["start"],
            "baseline_kw_t0": float(env["baseline_kw"][0]), "band_15min_kw": band(1),
            "band_1h_kw": band(4), "p_min_kw_t0": float(env["power_limits_kw"]["min"][0]),
            "p_max_kw_t0": float(env["power_limits_kw"]["max"][0])}


def first_start(env: dict) -> int:
    """The first step a request may start at: t0 + ``min_lead_time`` on the 15-min grid."""
    lead = env.get("min_lead_time")
    if not lead:
        return 0
    from pydantic import TypeAdapter

    seconds = TypeAdapter(timedelta).validate_python(lead).total_seconds()
    return int(np.ceil(seconds / 900.0 - 1e-9))


def bounds_band(env: dict, i: int, k: int) -> list[float] | None:
    """The band for ``k`` steps from boundary ``i`` computed from the envelope's own bounds,
    limits and plan (``flex.bands.compute_bands``), ignoring its published bands."""
    from prosumer_daemon.flex.bands import compute_bands

    dt = np.asarray([s["dt_h"] for s in env["steps"]], float)
    base = np.concatenate([[0.0], np.cumsum(np.asarray(env["baseline_kw"], float) * dt)])
    b = compute_bands(env["energy_bounds"]["upper_kwh"], env["energy_bounds"]["lower_kwh"],
                      base, env["power_limits_kw"]["min"], env["power_limits_kw"]["max"], dt,
                      tol_kw=1e-6)
    row = b.bands[i] if i < len(b.bands) else []
    return list(row[k - 1]) if len(row) >= k else None


def aggregates(fleet_id: str, records: dict[str, dict]) -> dict[str, Aggregate]:
    """One ``Aggregate`` per instant over the buildings with an envelope there."""
    by_t: dict[str, dict[str, dict]] = {}
    for b, rec in sorted(records.items()):
        for t0, env in rec.get("envelopes", {}).items():
            by_t.setdefault(t0, {})[b] = env
    return {t0: aggregate(members, fleet_id=fleet_id) for t0, members in sorted(by_t.items())}


def write_aggregates(out: Path, fleet_id: str, records: dict[str, dict]) -> dict[str, Aggregate]:
    aggs = aggregates(fleet_id, records)
    members_doc = {}
    for n, (t0, agg) in enumerate(aggs.items()):
        text = json.dumps(agg.message(), indent=1) + "\n"
        if n == 0:
            write_text_atomic(out / "aggregate-envelope.json", text)
        if len(aggs) > 1:
            write_text_atomic(out / f"aggregate-envelope-{stamp(t0)}.json", text)
        members_doc[t0] = {
            "aggregate_envelope_id": str(agg.envelope.envelope_id),
            "buildings": {b: {"envelope_id": str(e.envelope_id),
                              **flexibility(e.model_dump(mode="json"))}
                          for b, e in agg.members.items()},
            "missing": sorted(set(records) - set(agg.members))}
    if aggs:
        write_text_atomic(out / "aggregate-members.json",
                          json.dumps(members_doc, indent=1) + "\n")
    return aggs


# ------------------------------------------------------------------------------------ figures

def _figure(w=10, h=5):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _hist(ax, values, label, color=None):
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if len(v):
        ax.hist(v, bins=max(5, min(30, len(v))), alpha=0.6, label=label, color=color)


def figures(out: Path, rows: list[dict], flex: dict[str, dict], aggs: dict[str, Aggregate],
            tz: str) -> list[str]:
    """Write the PNGs; returns their paths relative to ``out`` (none without matplotlib)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return []
    folder = out / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    made = []
    mpc = [r for r in rows if r["controller"] == "mpc"]
    if mpc and any(r.get("reduction_corrected_vs_baseline_pct") is not None for r in mpc):
        fig = _figure()
        axes = fig.subplots(1, 2)
        for ax, kind in zip(axes, ("", "corrected_"), strict=True):
            for b, color in (("baseline", "tab:blue"), ("selfconsumption", "tab:orange")):
                _hist(ax, [r.get(f"reduction_{kind}vs_{b}_pct") for r in mpc], f"vs {b}", color)
            ax.set_xlabel(f"MPC emission reduction{' (storage-corrected)' if kind else ''} [%]")
            ax.set_ylabel("buildings")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        fig.suptitle("Emission reduction of the MPC per building")
        fig.tight_layout()
        fig.savefig(folder / "reduction_hist.png")
        made.append("figures/reduction_hist.png")
    if rows:
        fig = _figure()
        axes = fig.subplots(1, 2)
        ctls = sorted({r["controller"] for r in rows})
        for c in ctls:
            sel = [r for r in rows if r["controller"] == c]
            _hist(axes[0], [r["comfort_kh"] for r in sel], c)
            _hist(axes[1], [r["ev_departure_shortfall_kwh"] for r in sel], c)
        axes[0].set_xlabel("comfort violation, all rooms [K·h]")
        axes[1].set_xlabel("EV departure shortfall [kWh]")
        for ax in axes:
            ax.set_ylabel("buildings")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        fig.suptitle("Comfort and EV shortfall per building")
        fig.tight_layout()
        fig.savefig(folder / "comfort_ev_hist.png")
        made.append("figures/comfort_ev_hist.png")
    if flex:
        fig = _figure(max(6, 0.5 * len(flex) + 3), 5)
        ax = fig.subplots()
        names = list(flex)
        x = np.arange(len(names))
        ax.bar(x - 0.2, [flex[b]["up_kwh"] for b in names], 0.4, label="E↑ − plan (max) [kWh]",
               color="tab:red")
        ax.bar(x + 0.2, [flex[b]["down_kwh"] for b in names], 0.4, label="plan − E↓ (max) [kWh]",
               color="tab:blue")
        ax.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
        ax.set_ylabel("energy against the plan [kWh]")
        ax.set_title("Flexibility per building at the first instant", loc="left")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        fig.savefig(folder / "flexibility.png")
        made.append("figures/flexibility.png")
    from prosumer_daemon.flex.figure import write_envelope_png

    for n, (t0, agg) in enumerate(aggs.items()):
        name = "aggregate-envelope" if n == 0 else f"aggregate-envelope-{stamp(t0)}"
        write_envelope_png(agg.envelope, folder / f"{name}.png", tz)
        made.append(f"figures/{name}.png")
        bands_figure(agg, tz).savefig(folder / f"{name.replace('envelope', 'bands')}.png")
        made.append(f"figures/{name.replace('envelope', 'bands')}.png")
    return made


def bands_figure(agg: Aggregate, tz: str):
    """Each building's 15-min band around its plan stacked over the start time, with the
    fleet's 15-min and 1-h bands and its per-step power limits."""
    from zoneinfo import ZoneInfo

    import matplotlib.dates as mdates

    zone = ZoneInfo(tz)
    env = agg.envelope
    n = len(env.steps)
    x = mdates.date2num([s.start.astimezone(zone) for s in env.steps])
    fig = _figure(12, 6)
    ax = fig.subplots()
    up_acc, down_acc = np.zeros(n), np.zeros(n)
    for c, (b, e) in enumerate(agg.members.items()):
        color = f"C{c % 10}"
        base = np.asarray(e.baseline_kw[:n], float)
        hi = np.array([e.bands[i][0][1] if e.bands[i] else base[i] for i in range(n)]) - base
        lo = base - np.array([e.bands[i][0][0] if e.bands[i] else base[i] for i in range(n)])
        ax.fill_between(x, up_acc, up_acc + hi, step="post", alpha=0.5, label=b, color=color)
        ax.fill_between(x, -down_acc, -(down_acc + lo), step="post", alpha=0.5, color=color)
        up_acc += hi
        down_acc += lo
    base = np.asarray(env.baseline_kw, float)
    for k, style, label in ((1, "-", "fleet 15-min band"), (4, "--", "fleet 1-h band")):
        hi = np.array([env.bands[i][k - 1][1] - base[i] if len(env.bands[i]) >= k else np.nan
                       for i in range(n)])
        lo = np.array([env.bands[i][k - 1][0] - base[i] if len(env.bands[i]) >= k else np.nan
                       for i in range(n)])
        ax.step(x, hi, where="post", color="k", ls=style, lw=1, label=label)
        ax.step(x, lo, where="post", color="k", ls=style, lw=1)
    ax.step(x, np.asarray(env.power_limits_kw.max) - base, where="post", color="0.5", lw=0.8,
            ls=":", label="fleet power limits")
    ax.step(x, np.asarray(env.power_limits_kw.min) - base, where="post", color="0.5", lw=0.8,
            ls=":")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_ylabel("constant power against the fleet's plan [kW]")
    ax.set_title(f"Aggregate bands from {env.valid_from.astimezone(zone):%Y-%m-%d %H:%M %Z}: "
                 "each building's 15-min band stacked (up: consume more, down: less)",
                 loc="left", fontsize=10)
    loc = mdates.AutoDateLocator(tz=zone)
    ax.xaxis.set_major_locator(loc)
    ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(loc, tz=zone))
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------- report

def _fmt(v, digits=2) -> str:
    if v is None or v == "":
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        return "–" if not np.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


def distribution(values) -> dict | None:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if not len(v):
        return None
    q = np.quantile(v, QUANTILES)
    return {"n": int(len(v)), "min": q[0], "p25": q[1], "median": q[2], "mean": float(v.mean()),
            "p75": q[3], "max": q[4]}


def markdown(run_summary: dict, plan, rows: list[dict], flex: dict[str, dict],
             aggs: dict[str, Aggregate], figs: list[str], failed: dict[str, str]) -> str:
    lines = [f"# Fleet {plan.name}", ""]
    if plan.description:
        lines += [plan.description, ""]
    lines += [
        f"- period: {plan.days} day(s) from {plan.start} ({plan.timezone}), twin history from "
        f"{plan.history_start}; identification {'on' if plan.identify else 'off'}",
        f"- buildings: {run_summary['buildings']} ({len(run_summary['ran'])} run now, "
        f"{len(run_summary['skipped'])} done before, {len(failed)} failed); controllers: "
        f"{', '.join(plan.controllers)}",
        f"- wall time of this run: {run_summary['wall_s']:.0f} s on "
        f"{len(run_summary.get('workers') or {}) or '–'} worker(s)", ""]
    mpc = [r for r in rows if r["controller"] == "mpc"]
    metrics = []
    for key, label in (("reduction_vs_baseline_pct", "MPC reduction vs baseline [%]"),
                       ("reduction_corrected_vs_baseline_pct",
                        "MPC reduction vs baseline, storage-corrected [%]"),
                       ("reduction_vs_selfconsumption_pct", "MPC reduction vs selfconsumption [%]"),
                       ("reduction_corrected_vs_selfconsumption_pct",
                        "MPC reduction vs selfconsumption, storage-corrected [%]"),
                       ("reduction_corrected_vs_stronger_pct",
                        "MPC reduction vs the stronger baseline, corrected [%]")):
        d = distribution([r.get(key) for r in mpc])
        if d:
            metrics.append((label, d))
    for c in plan.controllers:
        sel = [r for r in rows if r["controller"] == c]
        for key, label in (("comfort_kh", f"{c}: comfort violation [K·h]"),
                           ("ev_departure_shortfall_kwh", f"{c}: EV departure shortfall [kWh]")):
            d = distribution([r.get(key) for r in sel])
            if d:
                metrics.append((label, d))
    if flex:
        for key, label in (("up_kwh", "flexibility up, max E↑ − plan [kWh]"),
                           ("down_kwh", "flexibility down, max plan − E↓ [kWh]")):
            metrics.append((label, distribution([f[key] for f in flex.values()])))
    if metrics:
        lines += ["## Distributions over the buildings", "",
                  "| quantity | n | min | p25 | median | mean | p75 | max |",
                  "|---|---|---|---|---|---|---|---|"]
        for label, d in metrics:
            lines.append(f"| {label} | {d['n']} | " + " | ".join(
                _fmt(d[k]) for k in ("min", "p25", "median", "mean", "p75", "max")) + " |")
        lines.append("")
    if rows:
        lines += ["## Per building", "",
                  "Emission in kg CO₂-eq over the period (raw / storage-corrected); reductions of "
                  "the MPC against each baseline, storage-corrected.", ""]
        ctls = list(plan.controllers)
        head = ["building", "rooms", "HP kW th", "tank L", "battery kWh", "EV", "PV kWp"]
        head += [f"{c} kg" for c in ctls]
        head += ["MPC vs baseline %", "MPC vs selfcons. %", "comfort K·h (MPC)",
                 "EV shortfall kWh (MPC)"]
        if flex:
            head += ["up kWh", "down kWh", "15-min band kW"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        by_b: dict[str, dict[str, dict]] = {}
        for r in rows:
            by_b.setdefault(r["building"], {})[r["controller"]] = r
        for b, rs in sorted(by_b.items()):
            any_r = next(iter(rs.values()))
            cells = [b, _fmt(any_r["rooms"], 0), _fmt(any_r["heat_pump_kw_th"], 1),
                     _fmt(any_r["tank_l"], 0), _fmt(any_r["battery_kwh"], 1),
                     _fmt(any_r["ev"]), _fmt(any_r["pv_kwp"], 1)]
            for c in ctls:
                r = rs.get(c)
                cells.append("–" if r is None else
                             f"{_fmt(r['emission_kg'])} / {_fmt(r['emission_kg_corrected'])}")
            m = rs.get("mpc", {})
            cells += [_fmt(m.get("reduction_corrected_vs_baseline_pct"), 1),
                      _fmt(m.get("reduction_corrected_vs_selfconsumption_pct"), 1),
                      _fmt(m.get("comfort_kh")), _fmt(m.get("ev_departure_shortfall_kwh"))]
            if flex:
                f = flex.get(b)
                if f is None:
                    cells += ["–", "–", "–"]
                else:
                    band = f["band_15min_kw"]
                    cells += [_fmt(f["up_kwh"], 1), _fmt(f["down_kwh"], 1),
                              "–" if band is None else f"[{band[0]:.1f}, {band[1]:.1f}]"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if aggs:
        lines += ["## Aggregate flexibility", "",
                  "The fleet's envelope sums the buildings' energy bounds, per-step power limits "
                  "and bands (`aggregate-envelope.json`, one FlexEnvelope). It assumes "
                  "independent buildings; a request is split pro rata to each building's band "
                  "and every building re-verifies its share.", "",
                  "| instant (UTC) | buildings | plan at t0 kW | power limits at t0 kW | "
                  "15-min band kW* | 1-h band kW* | 1-h band of the summed bounds kW† | "
                  "max E↑ − plan kWh | max plan − E↓ kWh |",
                  "|---|---|---|---|---|---|---|---|---|"]

        def show(b):
            return "–" if b is None else f"[{b[0]:.2f}, {b[1]:.2f}]"

        for t0, agg in aggs.items():
            msg = agg.message()
            f = flexibility(msg)
            wide = bounds_band(msg, first_start(msg), 4)
            lines.append(
                f"| {t0} | {len(agg.members)} | {f['baseline_kw_t0']:.2f} | "
                f"[{f['p_min_kw_t0']:.1f}, {f['p_max_kw_t0']:.1f}] | "
                f"{show(f['band_15min_kw'])} | {show(f['band_1h_kw'])} | {show(wide)} | "
                f"{f['up_kwh']:.1f} | {f['down_kwh']:.1f} |")
        lines += ["", "† what the summed bounds and limits alone would allow (`compute_bands` "
                  "on the sums): wider, because it lets energy move between buildings within "
                  "the window, which constant per-building shares cannot; the envelope "
                  "publishes the band every building can hold its share of."]
        lines += ["", "\\* constant aggregate powers a request may hold from the first start it "
                  "may name (t0 + the minimum lead time).", ""]
    if failed:
        lines += ["## Failed buildings", ""] + [f"- {b}: {e}" for b, e in sorted(failed.items())]
        lines.append("")
    if figs:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figs]
        lines.append("")
    lines += [f"Generated {datetime.now().astimezone():%Y-%m-%d %H:%M %Z} by "
              "`prosumer-daemon fleet`; the table is `results.csv`, each building's configuration "
              "and KPIs are under `buildings/<id>/`.", ""]
    return "\n".join(lines)


def write_report(run) -> dict:
    """Aggregates, figures and ``report.md`` for a finished ``FleetRun``; also ``run.json``."""
    out, plan = run.out, run.plan
    records = {b: r for b, r in run.records.items() if b in set(run.buildings)}
    rows = [row for b in sorted(records) for row in rows_of(records[b])]
    aggs = write_aggregates(out, plan.name, records)
    flex = {}
    if aggs:
        first = next(iter(aggs.values()))
        flex = {b: flexibility(e.model_dump(mode="json")) for b, e in first.members.items()}
    figs = figures(out, rows, flex, aggs, plan.timezone)
    summary = run.summary()
    write_text_atomic(out / "report.md", markdown(summary, plan, rows, flex, aggs, figs,
                                                  run.failed))
    write_text_atomic(out / "run.json", json.dumps(summary, indent=1) + "\n")
    return {"aggregates": aggs, "figures": figs, "rows": rows, "flex": flex}
