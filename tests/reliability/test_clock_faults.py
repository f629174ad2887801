"""Clock faults at the CycleGate. Already covered in tests/runtime/test_scheduler.py (not repeated
here): test_clock_jump_forward, test_clock_jump_back,
test_clock_jump_back_without_monotonic_and_repeated_slot, test_late_beyond_grace,
test_dst_utc_slots_and_local_bands. Added: a DST change seen through local-time wall clocks,
a forward jump without a monotonic clock, and a jump back and forth in a row."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from zoneinfo import ZoneInfo

from prosumer_daemon.runtime.scheduler import CycleGate, next_slot

ZURICH = ZoneInfo("Europe/Zurich")
SLOT = timedelta(minutes=15)


def test_dst_change_is_not_a_clock_jump():
    """Across 2021-10-31 03:00 CEST → 02:00 CET the local wall clock repeats an hour; fires seen
    as local aware times must all run (UTC is continuous), none flagged as a jump."""
    gate = CycleGate(grace_s=120)
    slot, mono = datetime(2021, 10, 30, 23, 30, tzinfo=UTC), 1000.0
    decisions = []
    for _ in range(12):  # 00:30 … 03:15 local, through the repeated hour
        now_local = (slot + timedelta(seconds=2)).astimezone(ZURICH)
        decisions.append(gate.on_fire(slot, now_local, mono))
        gate.done()
        slot, mono = next_slot(slot), mono + 900
    assert all(d.run for d in decisions), [d.reason for d in decisions if not d.run]


def test_dst_change_in_utc_runs_every_slot():
    """The same night with the wall clock in UTC (what the daemon passes): every slot runs."""
    gate = CycleGate(grace_s=120)
    slot, mono = datetime(2021, 10, 30, 23, 30, tzinfo=UTC), 1000.0
    for _ in range(12):
        assert gate.on_fire(slot, slot + timedelta(seconds=2), mono).run
        gate.done()
        slot, mono = next_slot(slot), mono + 900


def test_forward_jump_without_monotonic_is_skipped_as_late():
    gate = CycleGate(grace_s=120)
    t = datetime(2021, 11, 15, 12, 0, tzinfo=UTC)
    assert gate.on_fire(t, t).run
    gate.done()
    d = gate.on_fire(t + SLOT, t + SLOT + timedelta(hours=1))  # wall clock stepped 1 h ahead
    assert not d.run and d.reason.startswith("late by 3600 s")
    assert gate.on_fire(t + 6 * SLOT, t + 6 * SLOT).run  # re-based on the new time


def test_jump_forward_then_back_runs_no_slot_twice():
    gate = CycleGate(grace_s=120)
    t, mono = datetime(2021, 11, 15, 12, 0, tzinfo=UTC), 0.0
    assert gate.on_fire(t, t, mono).run
    gate.done()
    assert not gate.on_fire(t + 5 * SLOT, t + 5 * SLOT, mono + 900).run  # +1 h jump
    assert gate.on_fire(t + 6 * SLOT, t + 6 * SLOT, mono + 1800).run
    gate.done()
    d = gate.on_fire(t + 2 * SLOT, t + 2 * SLOT, mono + 2700)  # NTP steps back 1 h
    assert not d.run and "jumped back" in d.reason
    d = gate.on_fire(t + 3 * SLOT, t + 3 * SLOT, mono + 3600)  # older than the last slot run
    assert not d.run and "already ran" in d.reason
    assert gate.on_fire(t + 7 * SLOT, t + 7 * SLOT, mono + 7200).run
