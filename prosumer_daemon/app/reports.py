"""Text reports of the commands (pure formatting of their results)."""

from __future__ import annotations

import numpy as np

from prosumer_daemon.domain.plan import Plan


def plan_summary(plan: Plan) -> str:
    """A short human summary of a plan."""
    r, sp = plan.report, plan.setpoints
    dt = plan.dt_h
    imp = float(np.sum(plan.p_gtb_kw * dt))
    exp = float(np.sum(-plan.p_btg_kw * dt)) + 0.0
    pen = sum(r.penalties_g.values()) + r.ev_departure_penalty_g
    gap = "" if r.mip_gap is None else f", gap {r.mip_gap:.2%}"
    lines = [
        f"plan from {plan.t0_utc.isoformat()} over {float(dt.sum()):g} h in {plan.n} steps: "
        f"{r.status} ({r.solver}, {r.wall_s:.3f} s wall, {r.solver_s:.3f} s solver{gap})",
        f"  emissions {r.emissions_kg:.3f} kg CO2-eq; import {imp:.2f} kWh, export {exp:.2f} kWh;"
        f" penalties {pen:.1f} g",
        "  first step: SH " + ", ".join(f"{k} {v:.2f} kW" for k, v in sp.phi_sh_kw.items())
        + f" (thermal; {sp.p_sh_kw:.2f} kW el.), DHW {'on' if sp.dhw_on else 'off'}, "
        f"battery {sp.p_bat_kw:+.2f} kW, EV {sp.p_ev_kw:+.2f} kW"
        + ("" if sp.p_pv_limit_kw is None else f", PV limit {sp.p_pv_limit_kw:.2f} kW"),
        f"  end of horizon: tank {plan.t_dhw_c[-1]:.1f} °C, battery {plan.soc_bat_pct[-1]:.1f} %,"
        f" EV {plan.soc_ev_pct[-1]:.1f} %",
    ]
    return "\n".join(lines)

def comparison_table(doc: dict) -> str:
    """The printed table of ``simulate --compare`` (and of a single run or the demo). The
    reduction columns (vs baseline, corr., vs perfect) appear only when some controller has
    them; a missing value prints ``n/a`` (e.g. no footprint for a run that net-exports)."""
    def num(fmt: str):
        return lambda v: "n/a" if v is None else format(v, fmt)

    def pct(v) -> str:
        return "n/a" if v is None else f"{v:+.1f} %"

    cols = [  # header, width, value of (kpis, entry), formatter
        ("emission kg", 11, lambda k, e: k["emission_kg"], num(".2f")),
        ("corrected kg", 12, lambda k, e: k.get("emission_kg_corrected"), num(".2f")),
        ("footprint g/kWh", 15, lambda k, e: k.get("avg_footprint_g_per_kwh"), num(".1f")),
        ("import kWh", 10, lambda k, e: k["import_kwh"], num(".1f")),
        ("export kWh", 10, lambda k, e: k["export_kwh"], num(".1f")),
        ("comfort K·h", 12, lambda k, e: sum(k["comfort_kh"].values()), num(".2f")),
        ("DHW K·h", 8, lambda k, e: k["dhw_violation_kh"], num(".2f")),
        ("EV short kWh", 12, lambda k, e: k["ev_departure_shortfall_kwh"], num(".2f")),
    ]
    optional = [("vs baseline", 11, "reduction_vs_stronger_pct"),
                ("corr.", 8, "reduction_corrected_vs_stronger_pct"),
                ("vs perfect", 10, "gap_to_perfect_pct")]
    entries = doc["controllers"]
    for head, width, key in optional:
        if any(e.get(key) is not None for e in entries.values()):
            cols.append((head, width, lambda k, e, key=key: e.get(key), pct))
    rows = ["controller".ljust(15) + "".join(f" {h:>{w}}" for h, w, *_ in cols)]
    if doc.get("stronger_baseline"):
        rows.insert(0, f"(vs baseline: against the stronger baseline, {doc['stronger_baseline']}; "
                       "corr.: storage-corrected)")
    for name, e in entries.items():
        k = e["kpis"]
        rows.append(f"{name:<15}" + "".join(f" {fmt(get(k, e)):>{w}}"
                                            for _, w, get, fmt in cols))
    if any(e["kpis"].get("avg_footprint_g_per_kwh") is None
           and e["kpis"].get("consumed_kwh", 1.0) <= 0 for e in entries.values()):
        rows.append("(footprint n/a: the run net-exported, it consumed no electricity on "
                    "balance)")
    for name, e in entries.items():
        f = e["kpis"].get("flex_summary")
        if f:
            rows.append(flex_line(name, f, e["kpis"].get("flex_emission_cost_kg")))
    return "\n".join(rows)

def flex_line(name: str, f: dict, cost_kg: float | None) -> str:
    """One controller's DSO figures: answers, delivery, over-/under-promise, costs."""
    def rate(v):
        return "n/a" if v is None else f"{100 * v:.0f} %"
    return (f"{name}: DSO requests {f['requests']}, accepted {f['accepted']}, delivered ok "
            f"{f['delivered_ok']}/{f['finished']}; over-promise {f['over_promised']} "
            f"({rate(f.get('over_promise_rate'))}: under-delivered {f['under_delivered']}, "
            f"at a comfort cost {f['delivered_at_comfort_cost']}); under-promise "
            f"{f['under_promised']}/{f['rejected_by_envelope']} rejected by the envelope "
            f"({rate(f.get('under_promise_rate'))}); comfort cost {f['comfort_cost_kh']:.2f} K·h"
            + ("" if cost_kg is None else f"; emission cost of the flexibility "
               f"{cost_kg:+.2f} kg"))

def demo_line(res, rec=None) -> str:
    """One line per cycle for the live view."""
    st = res.state
    rooms = "/".join(f"{v:.1f}" for v in st.t_room_c.values()) if st else "-"
    solve = "" if res.report is None else f"{res.report.wall_s:5.2f}s"
    n_ok = sum(s.ok for d in res.written.values() for s in d.values())
    n = sum(len(d) for d in res.written.values())
    ver = "ok" if res.written and all(res.verified.values()) else "--"
    grid = "" if rec is None else f" grid {rec.p_net_kw:+5.1f} kW"
    deg = f" degraded {len(res.degraded)}" if res.degraded else ""
    return (f"{res.t0_utc:%Y-%m-%d %H:%M}Z {res.level:<13} {solve:>6}  rooms {rooms} °C  "
            f"tank {st.t_dhw_c:4.1f} °C  bat {st.soc_bat_pct:4.1f} %  EV {st.soc_ev_pct:4.1f} %"
            f"{' plugged' if st.ev_connected else '        '}{grid}  written {n_ok}/{n} "
            f"read-back {ver}{deg}")

def once_summary(res, device_rows=()) -> str:
    """What a cycle wrote (or, in a dry run, would write), per device and point: the value read
    back only where a read-back happened."""
    from prosumer_daemon.preflight import is_problem

    lines = [f"cycle {res.cycle_id}: level {res.level} ({res.reason}); setpoints from "
             f"{res.source or 'nothing'}" + (" — DRY RUN, nothing written" if res.dry_run else "")]
    for row in device_rows:
        if is_problem(row):
            lines.append(f"  device {row.device} {row.point} ({row.address}): {row.status}")
    if device_rows and not any(is_problem(r) for r in device_rows):
        lines.append(f"  devices: every mapped point verified ({len(device_rows)} points)")
    for k, v in res.degraded.items():
        lines.append(f"  degraded {k}: {v}")
    for a in res.adjustments:
        lines.append(f"  guard: {a}")
    for name, v in sorted(res.values.items()):
        got = []
        for d, st in res.written.items():
            if name in st:
                s = st[name]
                back = "" if s.value is None else f" (read back {s.value})"
                got.append(f"{d}: {'ok' if s.ok else s.error}{back}")
        if not got:
            got = ["would write" if res.dry_run else "not written"]
        lines.append(f"  {name:<22} {v!s:>12}  " + "; ".join(got))
    for d, e in res.device_errors.items():
        lines.append(f"  device {d}: {e}")
    if res.lease_withheld:
        lines.append("  heartbeat and lease NOT written: a setpoint was refused "
                     "(the PLCs take over when the lease runs out)")
    lines.append("  timings " + ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in
                                          res.timings_s.items()))
    return "\n".join(lines)
