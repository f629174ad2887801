"""The real Cycle (fakes from tests/support/fakes.py for the other ports) under faults:
a device behind a blackholed proxy, historian down / slow, solver time-out / failure, audit store
disk-full / read-only."""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import replace
from datetime import timedelta

import pytest
import sqlalchemy as sa
from structlog.testing import capture_logs

from adapters.historian_sql import SqlAuditStore, SqlHistorian, load_mapping, write_measurements
from prosumer_daemon.errors import SolverFailed, SolverTimeout, StorageError
from prosumer_daemon.runtime.cycle import DeviceRoute
from tests.support import ROOT
from tests.support import cycle as cycle_kit
from tests.support.cycle import STEP, T0, make
from tests.support.cycle import run as run_cycle
from tests.support.sims import behind_proxy

site = cycle_kit.site  # the module-scoped fixture, reused


def _events(logs, name):
    return [e for e in logs if e["event"] == name]


async def _blackholed(site):
    """Cycles 0 (pass), 1-3 (inverter blackholed), 4-5 (pass again) with a real ModbusDevice
    behind a FaultProxy; returns the results, the logs of 1-3 and of 4-5, and the fake PLC."""
    cycle, _, plc, _, _, _ = make(site)
    async with behind_proxy("modbus", timeout_s=0.3, retries=0,
                            connect_timeout_s=0.5) as (_, proxy, dev):
        cycle.routes[1] = DeviceRoute(dev, cycle.routes[1].points, 2**16)
        first = await cycle.run(T0)
        await proxy.set_mode("blackhole")
        n_plc = plc.writes
        with capture_logs() as down_logs:
            down = [await cycle.run(T0 + k * STEP) for k in (1, 2, 3)]
        plc_writes_while_down = plc.writes - n_plc
        await proxy.set_mode("pass")
        with capture_logs() as up_logs:
            up = [await cycle.run(T0 + k * STEP) for k in (4, 5)]
    return first, down, up, down_logs, up_logs, plc_writes_while_down


@pytest.mark.slow
@pytest.mark.asyncio
async def test_blackholed_device_cycle_never_crashes_and_recovers(site):
    first, down, up, _, _, _ = await _blackholed(site)
    assert first.level == "mpc" and first.writes_ok
    for res in down:  # bounded by the device timeout, reported, never raised
        assert res.device_errors["inverters"].startswith("DeviceTimeout")
        assert not res.writes_ok and res.timings_s["write"] < 1.5
    assert [r.level for r in up] == ["mpc", "mpc"] and all(r.writes_ok for r in up)


@pytest.mark.slow
@pytest.mark.asyncio
async def test_blackholed_device_releases_once_and_recovers_once(site):
    _, down, up, down_logs, up_logs, plc_writes = await _blackholed(site)
    assert [r.level for r in down] == ["release"] * 3
    assert plc_writes == 0  # release: nothing written anywhere
    assert [(e["from_level"], e["to_level"]) for e in _events(down_logs, "fallback")] == [
        ("mpc", "release")]
    assert len(_events(down_logs, "source_lost")) == 1
    assert not _events(down_logs, "source_recovered")
    assert [(e["from_level"], e["to_level"]) for e in _events(up_logs, "fallback")] == [
        ("release", "mpc")]
    assert len(_events(up_logs, "source_recovered")) == 1


# --- historian ----------------------------------------------------------------------------


def _sqlite_historian(site, path, delay_s=0.0):
    engine = sa.create_engine(f"sqlite:///{path}")
    mapping = load_mapping(ROOT / "config/historian.example.yaml")
    values = {f"t_room_c.{r}": 22.0 for r in site.room_names}
    values.update(t_dhw_c=52.0, soc_bat_pct=40.0, soc_ev_pct=60.0, ev_connected=1.0)
    rows = [(T0 - timedelta(minutes=m), {k: v + (m / 100 if k != "ev_connected" else 0)
                                            for k, v in values.items()})
            for m in (10, 5)]
    write_measurements(engine, mapping, rows, create=True)
    if delay_s:
        sa.event.listen(engine, "before_cursor_execute", lambda *a: time.sleep(delay_s))
    return SqlHistorian(engine, mapping)


def _broken_historian(site):
    def refuse():
        import sqlite3

        raise sqlite3.OperationalError("unable to open database file")

    engine = sa.create_engine("sqlite://", creator=refuse)
    return SqlHistorian(engine, load_mapping(ROOT / "config/historian.example.yaml"))


def test_historian_down_degrades_every_signal_never_crashes(site, tmp_path):
    cycle, *_ = make(site)
    cycle.historian = _sqlite_historian(site, tmp_path / "h.sqlite")
    assert not run_cycle(cycle, T0).degraded  # the real historian: all signals good
    cycle.historian = _broken_historian(site)
    with capture_logs() as logs:
        res = run_cycle(cycle, T0 + STEP)
        res2 = run_cycle(cycle, T0 + 2 * STEP)
    assert set(res.degraded) == set(cycle.signals)
    assert all("previous plan" in why for sig, why in res.degraded.items()
               if sig != "ev_connected")
    assert res.level == res2.level == "mpc" and res.writes_ok  # degraded, not crashed
    assert len(_events(logs, "signal_lost")) == len(cycle.signals)  # once per signal
    # down for longer than max_blind_s (2 h): the state is unknown, no MPC and no rules on it
    with capture_logs() as logs:
        later = [run_cycle(cycle, T0 + k * STEP) for k in range(3, 19)]
    # blind from T0 + 2 h 15 min: the last plan (made at T0 + 2 h) while ≤ 2 h old, then release
    assert [r.level for r in later] == ["mpc"] * 6 + ["previous_plan"] * 8 + ["release"] * 2
    assert "no plant state: no signal measured within 2 h" in later[-1].reason
    assert [(e["from_level"], e["to_level"]) for e in _events(logs, "fallback")] == [
        ("mpc", "previous_plan"), ("previous_plan", "release")]
    cycle.historian = _sqlite_historian(site, tmp_path / "h.sqlite")
    assert run_cycle(cycle, T0).level == "mpc"  # measured again: planning resumes


def test_first_cycle_without_any_measurement_releases(site):
    cycle, _, plc, inv, audit, _ = make(site)
    cycle.historian = _broken_historian(site)
    res = run_cycle(cycle, T0)
    assert res.level == "release" and "no plant state: no signal measured yet" in res.reason
    assert plc.writes == inv.writes == 0 and res.plan is None
    assert audit.records[0].payload["fallback_level"] == "release"


def test_historian_unreadable_file_degrades(site, tmp_path):
    cycle, *_ = make(site)
    path = tmp_path / "h.sqlite"
    cycle.historian = _sqlite_historian(site, path)
    run_cycle(cycle, T0)
    path.write_bytes(b"this is not a database" * 100)  # root ignores chmod: corrupt it
    cycle.historian.engine.dispose()
    res = run_cycle(cycle, T0 + STEP)
    assert set(res.degraded) == set(cycle.signals) and res.level == "mpc" and res.writes_ok


def test_slow_historian_delays_but_completes(site, tmp_path):
    cycle, *_ = make(site)
    cycle.historian = _sqlite_historian(site, tmp_path / "h.sqlite", delay_s=0.3)

    async def go():  # the read runs in a worker thread: the event loop keeps ticking
        ticks = 0

        async def tick():
            nonlocal ticks
            while True:
                await asyncio.sleep(0.02)
                ticks += 1

        ticker = asyncio.ensure_future(tick())
        try:
            return await cycle.run(T0), ticks
        finally:
            ticker.cancel()

    res, ticks = asyncio.run(go())
    assert not res.degraded and res.level == "mpc" and res.writes_ok
    assert res.timings_s["read"] >= 0.3 and ticks >= 10


def test_hung_historian_hits_the_read_deadline_and_never_stacks(site, tmp_path):
    cycle, *_ = make(site)
    cycle.options = replace(cycle.options, read_deadline_s=0.3)
    cycle.historian = _sqlite_historian(site, tmp_path / "h.sqlite")
    answers = threading.Event()  # cleared: every query hangs
    answers.set()
    sa.event.listen(cycle.historian.engine, "before_cursor_execute", lambda *a: answers.wait(10))
    calls, latest = [], cycle.historian.latest
    cycle.historian.latest = lambda signals, t0: calls.append(t0) or latest(signals, t0)

    async def four():  # one event loop, as in the daemon
        a = await cycle.run(T0)
        answers.clear()
        b = await cycle.run(T0 + STEP)
        c = await cycle.run(T0 + 2 * STEP)  # b's read still hangs: no second one
        answers.set()
        await asyncio.sleep(0.3)  # the hung read finishes
        d = await cycle.run(T0)  # the historian's rows are fresh for T0 only
        return a, b, c, d

    with capture_logs() as logs:
        a, b, c, d = asyncio.run(four())
    assert a.degraded == {} == d.degraded and a.level == d.level == "mpc"
    for res in (b, c):  # every signal degraded, the cycle still decides and writes
        assert set(res.degraded) == set(cycle.signals) and res.writes_ok
        assert res.timings_s["read"] < 0.45 and res.level == "mpc"
    ev = [e for e in logs if e.get("source") == "historian"]
    assert [e["event"] for e in ev] == ["source_lost", "source_recovered"]  # c: same kind
    assert "read deadline of 0.3 s passed" in ev[0]["problem"]
    assert calls == [T0, T0 + STEP, T0]  # c started no second read while b's hung


# --- solver -------------------------------------------------------------------------------


class Failing:
    """Wraps a controller: ``mode`` None passes through, else raises / hangs."""

    def __init__(self, inner):
        self.inner, self.mode = inner, None

    def make_step(self, state, fc):
        if self.mode == "timeout":
            raise SolverTimeout("time limit without incumbent (test)")
        if self.mode == "failed":
            raise SolverFailed("infeasible (test)")
        if self.mode == "hang":
            time.sleep(0.6)
        return self.inner.make_step(state, fc)


@pytest.mark.parametrize("mode", ["timeout", "failed", "hang"])
def test_solver_fault_previous_plan_then_rules(site, mode):
    cycle, *_ = make(site, deadline=0.3)
    cycle.controller = Failing(cycle.controller)
    assert run_cycle(cycle, T0).level == "mpc"
    cycle.controller.mode = mode
    res = run_cycle(cycle, T0 + STEP)
    assert res.level == "previous_plan" and res.source == "previous_plan" and res.writes_ok
    if mode == "hang":
        time.sleep(0.4)  # let the abandoned solve thread finish
    res = run_cycle(cycle, T0 + timedelta(days=2))  # outside the previous plan
    assert res.level == "rules" and res.source == "rules" and res.writes_ok


# --- audit store --------------------------------------------------------------------------


class FlakyAudit:
    """A real SqlAuditStore whose append raises StorageError(kind) while ``kind`` is set."""

    def __init__(self, store):
        self.store, self.kind = store, None

    def append(self, record):
        if self.kind:
            raise StorageError(f"audit append({record.cycle_id}): {self.kind} (test)",
                               self.kind, "audit append")
        return self.store.append(record)

    def last(self, n=1):
        return self.store.last(n)


def _flaky(site, tmp_path):
    cycle, _, plc, inv, _, _ = make(site)
    cycle.audit = FlakyAudit(SqlAuditStore(sa.create_engine(f"sqlite:///{tmp_path}/a.sqlite")))
    return cycle, plc, inv


@pytest.mark.parametrize("kind", ["disk_full", "read_only"])
def test_audit_store_failure_still_writes_and_reports(site, tmp_path, kind):
    cycle, plc, inv = _flaky(site, tmp_path)
    run_cycle(cycle, T0)
    cycle.audit.kind = kind
    n = plc.writes, inv.writes
    with capture_logs() as logs:
        res = run_cycle(cycle, T0 + STEP)
        res2 = run_cycle(cycle, T0 + 2 * STEP)
    assert res.writes_ok and (plc.writes, inv.writes) == (n[0] + 4, n[1] + 4)  # 2 per cycle
    assert res.audit_ok is False and res2.audit_ok is False
    lost = _events(logs, "source_lost")
    assert [e["source"] for e in lost] == ["audit"] and kind in lost[0]["problem"]
    cycle.audit.kind = None
    with capture_logs() as logs:
        assert run_cycle(cycle, T0 + 3 * STEP).audit_ok is True
    assert [e["source"] for e in _events(logs, "source_recovered")] == ["audit"]


def test_audit_record_kept_for_retry(site, tmp_path):
    cycle, _, _ = _flaky(site, tmp_path)
    run_cycle(cycle, T0)
    cycle.audit.kind = "disk_full"
    failed = run_cycle(cycle, T0 + STEP)
    cycle.audit.kind = None
    run_cycle(cycle, T0 + 2 * STEP)
    run_cycle(cycle, T0 + 3 * STEP)
    ids = [r.cycle_id for r in cycle.audit.store.page()]
    assert failed.cycle_id in ids


def test_hung_audit_store_hits_the_deadline_and_keeps_the_records(site, tmp_path):
    cycle, _, _ = _flaky(site, tmp_path)
    cycle.options = replace(cycle.options, audit_deadline_s=0.3)
    answers = threading.Event()
    answers.set()
    sa.event.listen(cycle.audit.store.engine, "before_cursor_execute",
                    lambda *a: answers.wait(10))

    async def go():  # one event loop, as in the daemon
        ok = await cycle.run(T0)
        answers.clear()
        hung = [await cycle.run(T0 + k * STEP) for k in (1, 2)]
        answers.set()
        await asyncio.sleep(0.3)
        last = await cycle.run(T0 + 3 * STEP)
        return ok, hung, last

    with capture_logs() as logs:
        ok, hung, last = asyncio.run(go())
    assert ok.audit_ok and last.audit_ok
    for res in hung:  # bounded, decided and written all the same
        assert res.audit_ok is False and res.writes_ok and res.timings_s["record"] < 0.45
    lost = [e for e in logs if e["event"] == "source_lost" and e["source"] == "audit"]
    assert "audit deadline of 0.3 s passed" in lost[0]["problem"]
    ids = [r.cycle_id for r in cycle.audit.store.page()]
    assert sorted(ids) == sorted({ok.cycle_id, *(r.cycle_id for r in hung), last.cycle_id})


def test_hung_forecast_source_hits_its_deadline_and_never_stacks(site):
    """The forecast source reads the historian's history: a hung one must not block the event
    loop. The cycle falls back within ``forecast_deadline_s`` and starts no second build while
    the first still hangs."""
    cycle, *_ = make(site)
    cycle.options = replace(cycle.options, forecast_deadline_s=0.3)
    answers = threading.Event()
    answers.set()
    calls, build = [], cycle.forecast_source

    def hanging(t0):
        calls.append(t0)
        answers.wait(10)
        return build(t0)

    cycle.forecast_source = hanging

    async def four():
        a = await cycle.run(T0)
        answers.clear()
        b = await cycle.run(T0 + STEP)
        c = await cycle.run(T0 + 2 * STEP)  # b's build still hangs: no second one
        assert not await cycle.settle(0.05)  # the build still hangs
        answers.set()
        assert await cycle.settle(2.0)
        d = await cycle.run(T0 + 3 * STEP)
        return a, b, c, d

    with capture_logs() as logs:
        a, b, c, d = asyncio.run(four())
    assert a.level == d.level == "mpc"
    assert b.level == c.level == "previous_plan" and b.writes_ok and c.writes_ok
    assert b.timings_s["forecast"] < 0.45
    assert "forecast deadline of 0.3 s passed" in b.reason
    assert "earlier forecasts call is still running" in c.reason
    ev = [e for e in logs if e.get("source") == "forecasts"]
    assert [e["event"] for e in ev] == ["source_lost", "source_recovered"]
    assert calls == [T0, T0 + STEP, T0 + 3 * STEP]
