"""The cycle over in-memory fakes of its ports (``tests.support.fakes``): phases, degraded
signals, device failure → fallback → recovery (each logged once), solve deadline, dry run."""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace
from datetime import timedelta

import pytest
from structlog.testing import capture_logs

from prosumer_daemon.runtime.cycle import PHASES, DeviceRoute, predicted_at
from tests.support import cycle as cycle_kit
from tests.support.cycle import STEP, T0, make, run
from tests.support.fakes import FakeDevice

site = cycle_kit.site  # the module-scoped fixture, reused


def test_phases_write_route_and_record(site):
    cycle, _, plc, inv, audit, _ = make(site)
    with capture_logs() as logs:
        res = run(cycle, T0)
    assert res.level == "mpc" and res.source == "mpc"
    assert set(PHASES) <= set(res.timings_s)
    phases = [e["phase"] for e in logs if e["event"] == "phase"]
    assert phases == list(PHASES)
    assert all(e.get("cycle_id") == "t-20211115T1200Z" for e in logs if e["event"] == "phase")
    assert [e for e in logs if e["event"] == "cycle"][0]["cycle_id"] == res.cycle_id
    assert set(plc.held) == {f"phi_sh_{r}_kw" for r in site.room_names} | {
        "p_sh_kw", "dhw_on", "p_dhw_kw", "heartbeat", "valid_until_epoch_s"}
    assert set(inv.held) == {"p_bat_kw", "p_ev_kw", "p_pv_limit_kw", "heartbeat",
                             "valid_until_epoch_s"}
    assert plc.held["heartbeat"] == inv.held["heartbeat"] == 1
    assert plc.held["valid_until_epoch_s"] > T0.timestamp()
    assert res.writes_ok
    rec = audit.records[0]
    assert rec.cycle_id == res.cycle_id
    p = rec.payload
    for key in ("inputs", "plan", "envelope", "setpoints", "written", "read_back_verified",
                "solve_report", "fallback_level", "timings_s"):
        assert key in p
    assert p["written"]["inv"]["p_bat_kw"]["ok"]
    res2 = run(cycle, T0 + STEP)  # the heartbeat moves every cycle
    assert plc.held["heartbeat"] == 2 and res2.cycle_id != res.cycle_id


def test_stale_signal_degrades_to_previous_plan_prediction(site):
    cycle, hist, *_ = make(site)
    run(cycle, T0)
    predicted = predicted_at(cycle.last_plan, T0 + STEP, "t_room_c", "273")
    hist.problems["t_room_c.273"] = "stale: last sample 45 min old"
    hist.values["soc_bat_pct"] = float("nan")
    with capture_logs() as logs:
        res = run(cycle, T0 + STEP)
        run(cycle, T0 + 2 * STEP)
    assert res.level == "mpc"
    assert res.state.t_room_c["273"] == pytest.approx(predicted)
    assert "previous plan" in res.degraded["t_room_c.273"]
    assert "soc_bat_pct" in res.degraded
    lost = [e for e in logs if e["event"] == "signal_lost"]
    assert sorted(e["source"] for e in lost) == ["soc_bat_pct", "t_room_c.273"]  # once each
    hist.problems.clear()
    hist.values["soc_bat_pct"] = 40.0
    with capture_logs() as logs:
        res = run(cycle, T0 + 3 * STEP)
    assert not res.degraded
    assert len([e for e in logs if e["event"] == "signal_recovered"]) == 2


def test_no_previous_plan_uses_safe_default(site):
    cycle, hist, *_ = make(site)
    hist.problems["t_dhw_c"] = "missing"
    res = run(cycle, T0)
    assert res.state.t_dhw_c == 50.0 and "safe default" in res.degraded["t_dhw_c"]


def test_device_failure_release_and_recovery_logged_once(site):
    cycle, _, plc, inv, audit, _ = make(site)
    run(cycle, T0)
    inv.up = False
    n_plc = plc.writes
    with capture_logs() as logs:
        levels = [run(cycle, T0 + k * STEP).level for k in (1, 2, 3)]
    assert levels == ["release"] * 3
    assert plc.writes == n_plc  # release: nothing written anywhere, the heartbeat stops
    fb = [e for e in logs if e["event"] == "fallback"]
    assert [(e["from_level"], e["to_level"]) for e in fb] == [("mpc", "release")]
    assert len([e for e in logs if e["event"] == "source_lost"]) == 1
    assert audit.records[-1].payload["device_errors"]["inv"].startswith("DeviceUnavailable")
    inv.up = True
    with capture_logs() as logs:
        res = run(cycle, T0 + 4 * STEP)
        run(cycle, T0 + 5 * STEP)
    assert res.level == "mpc" and res.writes_ok
    fb = [e for e in logs if e["event"] == "fallback"]
    assert [(e["from_level"], e["to_level"]) for e in fb] == [("release", "mpc")]
    assert len([e for e in logs if e["event"] == "source_recovered"]) == 1
    assert res.values["heartbeat"] == 2  # resumes from the last written value


def test_solver_failure_previous_plan_then_rules(site):
    cycle, _, _, _, _, ctl = make(site)
    run(cycle, T0)
    ctl.fail = True
    assert run(cycle, T0 + STEP).level == "previous_plan"
    far = T0 + timedelta(days=2)  # outside the previous plan
    res = run(cycle, far)
    assert res.level == "rules" and res.source == "rules"
    assert run(cycle, T0 + 2 * STEP).level == "previous_plan"  # the T0 plan covers it …
    cycle.options = replace(cycle.options, previous_plan_max_age_s=900)
    assert run(cycle, T0 + 2 * STEP).level == "rules"  # … but is older than allowed


def test_solve_deadline_falls_back_without_blocking(site):
    cycle, _, _, _, _, ctl = make(site, deadline=0.2)
    run(cycle, T0)
    ctl.sleep_s = 1.0

    async def two():
        t = time.perf_counter()
        a = await cycle.run(T0 + STEP)
        b = await cycle.run(T0 + 2 * STEP)  # the first solve still runs: no second thread
        return a, b, time.perf_counter() - t

    a, b, wall = asyncio.run(two())
    assert a.level == "previous_plan" and "deadline" in a.reason
    assert b.level == "previous_plan" and "still running" in b.reason
    assert wall < 0.9


def test_read_back_mismatch_reported(site):
    cycle, *_ = make(site)
    cycle.routes[1] = DeviceRoute(FakeDevice("inv", mismatch={"p_bat_kw"}),
                                  cycle.routes[1].points, 2**16)
    with capture_logs() as logs:
        res = run(cycle, T0)
    assert res.verified == {"plc": True, "inv": False} and not res.writes_ok
    assert [e["source"] for e in logs if e["event"] == "write_lost"] == ["write:inv"]


def test_dry_run_writes_nothing(site):
    cycle, _, plc, inv, audit, _ = make(site, dry_run=True)
    res = run(cycle, T0)
    assert res.dry_run and res.values and res.level == "mpc"
    assert plc.writes == inv.writes == 0 and not audit.records
    assert cycle.last_written is None


def test_ev_schedule_file_is_reread_and_a_bad_edit_keeps_the_last_good(tmp_path):
    import os

    from adapters.ev_schedule import EvSchedule

    f = tmp_path / "ev.csv"
    f.write_text("arrival_utc,departure_utc,trip_kwh\n"
                 "2021-11-15T17:00:00+00:00,2021-11-16T06:00:00+00:00,12\n")
    ev = EvSchedule(f)
    s = ev.sessions()
    assert len(s) == 1 and s[0].trip_kwh == 12.0 and s[0].arrival_utc.tzinfo is not None
    f.write_text("arrival_utc,departure_utc\n2021-11-16T17:00:00,2021-11-17T06:00:00+00:00\n")
    os.utime(f, (1, 2))  # a different stamp
    assert ev.sessions() == s and "offset" in ev.last_error
    f.write_text("arrival_utc,departure_utc\n2021-11-16T17:00:00Z,2021-11-17T06:00:00Z\n")
    os.utime(f, (3, 4))
    assert ev.sessions()[0].trip_kwh == 0.0 and ev.last_error == ""
