"""Scheduler: slot alignment, gate decisions with a fake clock, simulated trigger, APScheduler
job settings, and DST (UTC slots unaffected; local comfort bands still right)."""

import asyncio
from datetime import UTC, datetime, timedelta
from zoneinfo import ZoneInfo

import pytest
from structlog.testing import capture_logs

from prosumer_daemon.domain.bands import bands_at
from prosumer_daemon.domain.params import BandRule, BandSchedule
from prosumer_daemon.domain.timegrid import QUARTER_HOUR as SLOT
from prosumer_daemon.runtime.scheduler import (
    CycleGate,
    CycleScheduler,
    SimulatedClock,
    SimulatedTrigger,
    current_slot,
    next_slot,
)

T = datetime(2021, 11, 1, 12, 0, tzinfo=UTC)
S = timedelta(seconds=1)


class FakeClock:
    """Wall clock and monotonic clock that tests move independently."""

    def __init__(self, now):
        self.now, self.mono = now, 1000.0

    def advance(self, seconds):
        self.now += timedelta(seconds=seconds)
        self.mono += seconds

    def jump(self, seconds):  # wall clock only (NTP step, operator)
        self.now += timedelta(seconds=seconds)


@pytest.mark.parametrize("now, nxt", [
    (T, T + SLOT),
    (T + timedelta(seconds=1), T + SLOT),
    (T + timedelta(minutes=14, seconds=59, microseconds=999999), T + SLOT),
    (T - timedelta(microseconds=1), T),
    (datetime(2021, 11, 1, 13, 7, tzinfo=ZoneInfo("Europe/Zurich")),
     datetime(2021, 11, 1, 12, 15, tzinfo=UTC)),  # other zones are converted
])
def test_next_slot_aligned(now, nxt):
    assert next_slot(now) == nxt
    assert nxt.minute in (0, 15, 30, 45) and nxt.second == 0 and nxt.microsecond == 0
    assert current_slot(now) == nxt - SLOT


def test_naive_time_refused():
    with pytest.raises(ValueError):
        next_slot(datetime(2021, 11, 1, 12, 0))


def fire(gate, clock, slot):
    return gate.on_fire(slot, clock.now, clock.mono)


def test_normal_cycles_run():
    gate, clock = CycleGate(grace_s=120), FakeClock(T + 2 * S)
    for k in range(4):
        d = fire(gate, clock, T + k * SLOT)
        assert d.run and d.reason == "" and d.late_s == pytest.approx(2.0)
        gate.done()
        clock.advance(SLOT.total_seconds())


def test_overrun_skipped_and_said_once():
    gate, clock = CycleGate(), FakeClock(T)
    with capture_logs() as logs:
        assert fire(gate, clock, T).run  # never done(): the cycle hangs
        for k in (1, 2, 3):
            clock.advance(900)
            d = fire(gate, clock, T + k * SLOT)
            assert not d.run and d.reason == "overrun: previous cycle still running"
        gate.done()
        clock.advance(900)
        assert fire(gate, clock, T + 4 * SLOT).run
    assert [e["event"] for e in logs] == ["cycle_skipped", "cycle_resumed"]


def test_late_beyond_grace():
    gate, clock = CycleGate(grace_s=120), FakeClock(T + timedelta(seconds=300))
    d = fire(gate, clock, T)
    assert not d.run and d.reason == "late by 300 s beyond grace of 120 s"
    clock.advance(900)
    assert not fire(gate, clock, T + SLOT).run  # still late; logged only once
    clock.now, clock.mono = T + 2 * SLOT + S, clock.mono + 600
    assert fire(gate, clock, T + 2 * SLOT).run


def test_clock_jump_forward():
    gate, clock = CycleGate(), FakeClock(T)
    assert fire(gate, clock, T).run
    gate.done()
    clock.advance(900)
    clock.jump(3600)  # NTP steps the clock an hour ahead
    d = fire(gate, clock, T + 5 * SLOT)
    assert not d.run and d.reason == "clock jumped forward by 3600 s"
    clock.advance(900)
    assert fire(gate, clock, T + 6 * SLOT).run  # re-based: the next slot runs


def test_clock_jump_back():
    gate, clock = CycleGate(), FakeClock(T)
    assert fire(gate, clock, T).run
    gate.done()
    clock.advance(600)
    clock.jump(-3600)
    clock.advance(300)  # wall clock 11:15, while the scheduler still aims at 12:15
    d = fire(gate, clock, T + SLOT)
    assert not d.run and d.reason.startswith("clock jumped back by 3600 s")


def test_clock_jump_back_without_monotonic_and_repeated_slot():
    gate = CycleGate()
    assert gate.on_fire(T, T).run
    gate.done()
    d = gate.on_fire(T, T - timedelta(minutes=10))
    assert not d.run and d.reason.startswith("clock jumped back by 600 s")
    assert not gate.on_fire(T, T + S).run  # the 12:00 slot already ran
    assert gate.on_fire(T + SLOT, T + SLOT).run


def test_dst_utc_slots_and_local_bands():
    zurich = "Europe/Zurich"
    band = BandSchedule(22.0, 23.0, (BandRule(tuple(range(7)), 8 * 60, 20 * 60, 21.0, 25.0),))
    for day in (datetime(2021, 10, 31, tzinfo=ZoneInfo(zurich)),
                datetime(2022, 3, 27, tzinfo=ZoneInfo(zurich))):
        start = day.astimezone(UTC)
        end = (day + timedelta(days=1)).replace(tzinfo=ZoneInfo(zurich)).astimezone(UTC)
        slots, t = [], start
        while t < end:
            slots.append(t)
            t = next_slot(t)
        hours = (end - start).total_seconds() / 3600
        assert len(slots) == hours * 4 and hours in (25, 23)  # the DST day's real length
        assert all(b - a == SLOT for a, b in zip(slots, slots[1:], strict=False))
        lo, hi = bands_at(band, slots, zurich)
        local = [s.astimezone(ZoneInfo(zurich)) for s in slots]
        for s_local, lo_c in zip(local, lo, strict=True):
            assert lo_c == (21.0 if 8 <= s_local.hour < 20 else 22.0), s_local
    # 08:00 local is 07:00 UTC after the autumn change and 06:00 UTC after the spring change
    lo, _ = bands_at(band, [datetime(2021, 10, 31, 6, 45, tzinfo=UTC),
                            datetime(2021, 10, 31, 7, 0, tzinfo=UTC),
                            datetime(2022, 3, 27, 5, 45, tzinfo=UTC),
                            datetime(2022, 3, 27, 6, 0, tzinfo=UTC)], zurich)
    assert list(lo) == [22.0, 21.0, 22.0, 21.0]


def test_simulated_trigger_sets_clock_and_runs_sync_and_async():
    clock = SimulatedClock(T)
    seen = []

    def cycle(slot):
        seen.append((slot, clock.now_utc()))

    trig = SimulatedTrigger(T, SLOT, clock=clock)
    assert trig.run(cycle, cycles=3) == 3
    assert seen == [(T + k * SLOT, T + k * SLOT) for k in range(3)]

    async def acycle(slot):
        seen.append(slot)
        if len(seen) == 5:
            trig.stop()

    assert trig.run(acycle) == 2


def test_apscheduler_job_settings():
    sched = CycleScheduler(grace_s=90).build(lambda slot: None)
    job = sched.get_job("cycle")
    assert job.max_instances == 1 and job.coalesce is True and job.misfire_grace_time == 90
    trig = job.trigger
    assert str(trig.timezone) == "UTC"
    fields = {f.name: str(f) for f in trig.fields}
    assert fields["minute"] == "0,15,30,45" and fields["second"] == "0"
    after = datetime(2021, 10, 31, 1, 7, tzinfo=UTC)  # the autumn DST night
    assert trig.get_next_fire_time(None, after) == datetime(2021, 10, 31, 1, 15, tzinfo=UTC)


def test_bad_period():
    with pytest.raises(ValueError):
        CycleScheduler(period=timedelta(minutes=7))


def test_apscheduler_runs_real_cycles_aligned():
    """Real APScheduler on 1-s slots: two cycles on whole seconds, never overlapping."""
    sched = CycleScheduler(period=timedelta(seconds=1), grace_s=1)
    slots = []

    async def cycle(slot):
        slots.append(slot)
        await asyncio.sleep(0.01)

    assert asyncio.run(asyncio.wait_for(sched.serve(cycle, cycles=2), timeout=10)) == 2
    assert slots[0].microsecond == 0 and slots[1] - slots[0] >= timedelta(seconds=1)
