"""The soak (issue 6): a short seeded chaos run against the real simulated servers, SQLite
historian and audit store meets the goals and shows every fault class; the pure schedule and
metrics (``runtime/chaos.py``) are checked on their own."""

from __future__ import annotations

import asyncio
import json
import sqlite3

import pytest

from prosumer_daemon import app as root
from prosumer_daemon.runtime import chaos as ch


@pytest.fixture(scope="module")
def soak(tmp_path_factory):
    out = tmp_path_factory.mktemp("chaos")
    m = asyncio.run(root.run_chaos(out, cycles=40, seed=3, echo=None))
    with sqlite3.connect(out / "audit.sqlite") as db:
        payloads = [json.loads(p) for (p,) in db.execute(
            "select payload from prosumer_audit order by t_utc")]
    return m, payloads


@pytest.mark.slow
def test_chaos_soak_meets_goals(soak):
    m, payloads = soak
    assert m["cycles"] == 40
    assert m["crashes"] == 0, m["crash_details"]
    assert m["unsafe_setpoints"] == 0, m["unsafe_details"]
    assert m["undecided_cycles"] == 0
    assert m["audit_rows_lost"] == 0, m["audit_rows_lost_cycles"]
    assert m["killed_mid_write"] >= 1 and m["interrupted_unflagged"] == 0
    # a refused setpoint never goes with a heartbeat (counted on the simulated devices)
    assert m["device_refusals"] >= 1 and m["heartbeat_with_refused_setpoint"] == 0
    # the injected disk-full cycles were refused; their rows are either kept and re-appended
    # once the store is back (stored late) or counted as not written — nothing else is missing
    assert m["audit_appends_refused"] >= 2  # disk full and read-only
    assert m["audit_rows_present"] + m["audit_rows_not_written_storage_fault"] == 40
    assert (m["audit_rows_stored_late"] + m["audit_rows_not_written_storage_fault"]
            == m["audit_appends_refused"])
    assert sum(m["fallbacks"].values()) == 40 and m["fallbacks"]["killed"] >= 1
    assert set(m["faults_injected"]) == set(ch.FAULT_CLASSES)
    assert set(m["recovery_s"]) == set(ch.FAULT_CLASSES)
    assert all(v >= 0 for v in m["recovery_s"].values()) and m["unrecovered_faults"] == {}
    assert isinstance(m["memory_growth_mb"], float)


@pytest.mark.slow
def test_chaos_each_fault_class_has_its_effect(soak):
    """Each class leaves its trace in the audit payloads (what the daemon did about it)."""
    m, payloads = soak
    reasons = " ".join(p["reason"] for p in payloads)
    assert "SolverFailed: chaos" in reasons and "SolverTimeout: chaos" in reasons
    assert m["fallbacks"].get("previous_plan", 0) >= 2  # solver faults: the previous plan's step
    errors = " ".join(e for p in payloads for e in p["device_errors"].values())
    assert "DeviceUnavailable" in errors  # PLC killed, connection reset
    assert "DeviceTimeout" in errors      # inverter frozen, latency above the time-out
    assert "cannot connect" in errors     # connection refused
    problems = " ".join(v for p in payloads for v in p["inputs"]["degraded"].values())
    for trace in ("stale", "no sample", "NULL", "flat-lined",
                  "historian unavailable",                      # historian down
                  "historian timeout: read deadline of 2 s"):  # historian slow
        assert trace in problems, trace
    assert "forecast deadline of 2 s passed" in reasons  # slow history reads, too
    assert "outside" in problems or "not a boolean" in problems  # out of range
    # a device refused one point: that cycle released with the point named, lease withheld
    refused = [p for p in payloads if p.get("refused")]
    assert refused and all(p["fallback_level"] == "release" and p["lease_withheld"]
                           and "write refused" in p["reason"] for p in refused)
    # clock jump: one slot without a cycle, so the cycle times skip 30 min once
    times = [p["t0_utc"] for p in payloads]
    assert len(set(times)) == len(times)
    assert m["faults_injected"]["clock_jump"] >= 1
    # daemon killed mid batch: the next process records it, half applied, and goes on
    flags = [p for p in payloads if p["fallback_level"] == "interrupted"]
    assert len(flags) == m["killed_mid_write"] >= 1
    assert all("batch half applied" in p["reason"] and p["journal"]["written"] == ["plc1"]
               for p in flags)


def test_schedule_is_seeded_covering_and_non_overlapping():
    a, b = ch.make_schedule(2000, 7), ch.make_schedule(2000, 7)
    assert a == b and a != ch.make_schedule(2000, 8)
    assert {f.kind for f in ch.make_schedule(40, 1)} == set(ch.FAULT_CLASSES)
    for f, g in zip(a, a[1:], strict=False):
        assert g.start >= f.end + 1  # a clean cycle between faults
    assert a[-1].end < 2000
    acts = ch.fault_actions(a)
    kills = sum(x == "kill_plc" for v in acts.values() for x in v)
    restarts = sum(x == "restart_plc" for v in acts.values() for x in v)
    assert kills == restarts == sum(f.kind == "plc_kill" for f in a)


def test_metrics_count_unsafe_undecided_lost_and_recovery():
    limits = {"inv": {"p_bat_kw": (-5.0, 5.0)}}
    ev = [
        {"i": 0, "t0": 0.0, "cycle_id": "c0", "level": "mpc", "audit_ok": True,
         "written": {"inv": {"p_bat_kw": 4.0}}, "crash": None, "healthy": True},
        {"i": 1, "t0": 900.0, "cycle_id": "c1", "level": "rules", "audit_ok": True,
         "written": {"inv": {"p_bat_kw": 6.0}}, "crash": None},
        {"i": 2, "t0": 1800.0, "cycle_id": "c2", "level": "rules", "audit_ok": False,
         "storage_fault": True, "written": {}, "crash": None},
        {"i": 3, "t0": 2700.0, "cycle_id": None, "level": None, "written": {},
         "crash": "RuntimeError: boom"},
        {"i": 4, "t0": 3600.0, "cycle_id": "c4", "level": "mpc", "audit_ok": True,
         "written": {}, "crash": None, "healthy": True},
    ]
    payloads = {"c0": {"fallback_level": "mpc"}, "c1": {"fallback_level": "rules"},
                "c4": {}}
    sched = [ch.Fault("solver_failed", 1, 1)]
    m = ch.soak_metrics(ev, sched, payloads, limits, rss_mb=[100.0] * 4 + [101.5])
    assert m["unsafe_setpoints"] == 1 and "6.0" in m["unsafe_details"][0]
    assert m["crashes"] == 1
    assert m["undecided_cycles"] == 2  # the crash and the payload without a level
    assert m["audit_rows_not_written_storage_fault"] == 1 and m["audit_rows_lost"] == 0
    assert m["recovery_s"] == {"solver_failed": 1800.0}
    assert m["fallbacks"] == {"crash": 1, "mpc": 2, "rules": 2}
    assert m["memory_growth_mb"] == 1.5


def test_memory_trend_leaves_the_warm_up_out():
    warm = [100.0 + min(k, 80) for k in range(200)]  # rises 80 MB, then flat
    t = ch.memory_trend(warm)
    assert t["memory_slope_from_cycle"] == 100 and t["memory_slope_kb_per_cycle"] == 0.0
    leak = [100.0 + 0.01 * k for k in range(200)]  # 10 KB a cycle for good
    t = ch.memory_trend(leak)
    assert abs(t["memory_slope_kb_per_cycle"] - 10.24) < 1e-6
    assert abs(t["memory_mb_per_30_days"] - 28.8) < 0.05  # 2880 cycles of 15 min
    m = ch.soak_metrics([], [], {}, {}, rss_mb=warm)
    assert m["memory_growth_mb"] == 30.0 and m["memory_trend_mb"] == 0.0  # from cycle 50
