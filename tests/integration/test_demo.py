"""A short demo run against the real simulated servers (asyncua, pymodbus), SQLite historian and
audit store: audit rows, written and read-back setpoints, kpis.json keys."""

from __future__ import annotations

import asyncio
import json
import sqlite3

import pytest

from prosumer_daemon import app as root

pytestmark = pytest.mark.slow  # the demo daemon against the real simulated servers

KPI_KEYS = {"emission_kg", "avg_footprint_g_per_kwh", "import_kwh", "export_kwh", "pv_kwh",
            "consumed_kwh", "comfort_kh", "overheat_kh", "dhw_violation_kh", "dhw_below_kh",
            "dhw_above_kh", "ev_departure_shortfall_kwh", "ev_departure_shortfall_reachable_kwh",
            "ev_departures", "cycles", "solve_s_median", "solve_s_max", "fallbacks", "wall_s",
            "ev_departure_details"}


def test_demo_cycles_end_to_end(tmp_path):
    lines: list[str] = []
    doc = asyncio.run(root.run_demo(tmp_path, cycles=4, history_days=1, echo=lines.append))
    assert len(lines) == 4
    k = json.loads((tmp_path / "kpis.json").read_text())
    assert set(k) >= KPI_KEYS
    assert k["cycles"] == 4 and k["fallbacks"] == {"mpc": 4}
    assert doc["kpis"]["audit_records"] == 4
    with sqlite3.connect(tmp_path / "audit.sqlite") as db:
        rows = db.execute("select cycle_id, payload from prosumer_audit order by t_utc").fetchall()
    assert [r[0] for r in rows] == [f"demo-site-20211114T23{m:02d}Z" for m in (0, 15, 30, 45)]
    hb = []
    for _, text in rows:
        p = json.loads(text)
        assert p["fallback_level"] == "mpc" and p["solve_report"]["status"] in (
            "optimal", "time_limit")
        assert p["read_back_verified"] == {"plc1": True, "inverters": True}
        for device, points in p["written"].items():
            assert all(s["ok"] for s in points.values()), device
        assert set(p["written"]["plc1"]) >= {"phi_sh_272_kw", "dhw_on", "heartbeat",
                                             "valid_until_epoch_s"}
        assert set(p["written"]["inverters"]) >= {"p_bat_kw", "p_ev_kw", "heartbeat"}
        guarded = p["guarded"]
        assert abs(p["written"]["inverters"]["p_bat_kw"]["value"] - guarded["p_bat_kw"]) < 1e-3
        assert p["envelope"]["envelope_id"]
        hb.append(guarded["heartbeat"])
    assert hb == [1, 2, 3, 4]
    assert (tmp_path / "envelope-latest.json").exists()
    assert (tmp_path / "dso/outbox/envelope-latest.json").exists()
    log = (tmp_path / "daemon.log.jsonl").read_text().splitlines()
    cycles = [json.loads(x) for x in log if '"event": "cycle"' in x]
    assert len(cycles) == 4 and all("cycle_id" in c for c in cycles)
    assert {p.name for p in tmp_path.glob("*.png")} >= {"rooms.png", "grid.png"}


def test_plc_killed_and_restarted_mid_run(tmp_path):
    """The real OPC UA server dies for two cycles, later the Modbus inverter freezes for one: the
    daemon keeps cycling; every device must answer a read before any is written, so each fault
    releases the whole batch to local control in the cycle it happens (nothing half applied),
    recovers, and logs each transition once; the frozen inverter is caught within its cycle."""
    lines: list[str] = []
    faults = {2: "kill_plc", 4: "restart_plc", 6: "freeze_inverter", 7: "thaw_inverter"}
    doc = asyncio.run(root.run_demo(tmp_path, cycles=9, history_days=1, echo=lines.append,
                                    faults=faults))
    assert len(lines) == 9  # no cycle lost
    with sqlite3.connect(tmp_path / "audit.sqlite") as db:
        payloads = [json.loads(p) for (p,) in db.execute(
            "select payload from prosumer_audit order by t_utc")]
    levels = [p["fallback_level"] for p in payloads]
    errors = [p.get("device_errors") or {} for p in payloads]
    assert levels == ["mpc", "mpc", "release", "release", "mpc", "mpc", "release", "mpc", "mpc"]
    for k in (2, 3):
        assert "Unavailable" in errors[k]["plc1"] and payloads[k]["written"] == {}
    assert errors[4] == {} and payloads[4]["read_back_verified"] == {"plc1": True,
                                                                      "inverters": True}
    assert "Timeout" in errors[6]["inverters"] and payloads[6]["written"] == {}
    assert errors[7] == {}
    log = [json.loads(x) for x in (tmp_path / "daemon.log.jsonl").read_text().splitlines()
           if x.startswith("{")]
    transitions = [(e.get("from_level"), e.get("to_level")) for e in log
                   if e.get("event") == "fallback"]
    assert transitions == [("mpc", "release"), ("release", "mpc")] * 2
    assert doc["kpis"]["cycles"] == 9
