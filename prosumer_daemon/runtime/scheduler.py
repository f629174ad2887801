"""When cycles run: aligned quarter hours in UTC, never two at once, no catch-up storms.

Pure part (testable with a fake clock): ``next_slot``/``current_slot`` (aligned boundaries) and
``CycleGate.on_fire(scheduled, now, monotonic_s)`` → run, or skip with a reason:
"overrun: previous cycle still running", "late by X s beyond grace of G s",
"clock jumped back/forward by X s" (wall-clock time moved differently from the monotonic clock,
or a slot came round again), "slot … already ran". A skip reason is logged once until a cycle
runs again (structlog ``event="cycle_skipped"``; ``cycle_resumed`` after).

Runtime part: ``CycleScheduler`` wraps APScheduler 3.x (``AsyncIOScheduler``, cron at minutes
0/15/30/45 UTC, ``max_instances=1``, ``coalesce=True``, explicit ``misfire_grace_time``);
``SimulatedTrigger(start, step)`` runs the same cycle callable in accelerated simulated time for
the demo. Both offer ``serve(cycle, cycles=None)`` (async) and ``run(...)`` (blocking), call
``cycle(scheduled_utc)`` (a plain or an async callable) and set the ``clock`` they were given, so
the cycle code does not know the difference. UTC scheduling is unaffected by DST.
Touches: an asyncio event loop and APScheduler (``CycleScheduler`` only).
"""

from __future__ import annotations

import asyncio
import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import structlog

from prosumer_daemon.domain.timegrid import QUARTER_HOUR

_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
_log = structlog.get_logger("prosumer.scheduler")


def _check_aware(t: datetime) -> None:
    if t.utcoffset() is None:
        raise ValueError(f"need a timezone-aware datetime (UTC), got {t!r}")


def current_slot(now: datetime, period: timedelta = QUARTER_HOUR) -> datetime:
    """The latest aligned boundary ≤ ``now`` (UTC; boundaries are multiples of ``period``
    since the epoch, i.e. :00/:15/:30/:45 for 15 min)."""
    _check_aware(now)
    n = (now.astimezone(UTC) - _EPOCH) // period
    return _EPOCH + n * period


def next_slot(now: datetime, period: timedelta = QUARTER_HOUR) -> datetime:
    """The first aligned boundary strictly after ``now`` (UTC)."""
    return current_slot(now, period) + period


@dataclass(frozen=True)
class FireDecision:
    """``run`` or not, with the reason of a skip (empty when it runs)."""

    run: bool
    scheduled_utc: datetime
    now_utc: datetime
    reason: str = ""

    @property
    def late_s(self) -> float:
        return (self.now_utc - self.scheduled_utc).total_seconds()


class CycleGate:
    """Decides whether a fire runs a cycle; remembers the running cycle and the last slot run.

    ``grace_s``: how late a fire may be and still run; ``jump_tolerance_s``: wall-clock drift
    against the monotonic clock (or earliness) that counts as a clock jump.
    Call ``done()`` when a cycle that was allowed to run has finished.
    """

    def __init__(self, grace_s: float = 180.0, jump_tolerance_s: float = 5.0, logger=None):
        self.grace_s = float(grace_s)
        self.jump_tolerance_s = float(jump_tolerance_s)
        self.running: datetime | None = None
        self.last_run_slot: datetime | None = None
        self._last_seen: tuple[datetime, float | None] | None = None
        self._logged: str | None = None
        self._log = logger if logger is not None else _log

    def on_fire(self, scheduled: datetime, now: datetime,
                monotonic_s: float | None = None) -> FireDecision:
        """Decide for a fire meant for ``scheduled``, seen at ``now`` (wall clock, UTC) and
        ``monotonic_s`` (``time.monotonic()``, optional; enables exact jump detection)."""
        _check_aware(scheduled)
        _check_aware(now)
        # compare in UTC: two local times share one tzinfo, and Python then ignores a DST change
        scheduled, now = scheduled.astimezone(UTC), now.astimezone(UTC)
        reason = self._reason(scheduled, now, monotonic_s)
        self._last_seen = (now, monotonic_s)
        if reason:
            return self.skip(scheduled, now, reason)
        if self._logged is not None:
            self._log.info("cycle_resumed", scheduled_utc=scheduled.isoformat())
            self._logged = None
        self.running = scheduled
        self.last_run_slot = scheduled
        return FireDecision(True, scheduled, now)

    def skip(self, scheduled: datetime, now: datetime, reason: str) -> FireDecision:
        """Record a skip decided elsewhere (e.g. by APScheduler); logged once per kind."""
        kind = reason.split(" by ")[0].split(":")[0]
        if kind != self._logged:
            self._log.warning("cycle_skipped", scheduled_utc=scheduled.isoformat(), reason=reason)
            self._logged = kind
        return FireDecision(False, scheduled, now, reason)

    def done(self) -> None:
        """The running cycle finished (successfully or not)."""
        self.running = None

    def _reason(self, scheduled: datetime, now: datetime, mono: float | None) -> str:
        if self.running is not None:
            return "overrun: previous cycle still running"
        if self._last_seen is not None:
            last_now, last_mono = self._last_seen
            wall = (now - last_now).total_seconds()
            if mono is not None and last_mono is not None:
                drift = wall - (mono - last_mono)
            else:
                drift = min(wall, 0.0)  # without a monotonic clock only a step back is visible
            if abs(drift) > self.jump_tolerance_s:
                way = "forward" if drift > 0 else "back"
                return f"clock jumped {way} by {abs(drift):.0f} s"
        late = (now - scheduled).total_seconds()
        if late < -self.jump_tolerance_s:
            return f"clock jumped back by {-late:.0f} s (fire before its slot)"
        if self.last_run_slot is not None and scheduled <= self.last_run_slot:
            return f"slot {scheduled.isoformat()} already ran (clock jumped back?)"
        if late > self.grace_s:
            return f"late by {late:.0f} s beyond grace of {self.grace_s:.0f} s"
        return ""


async def _call(cycle: Callable[[datetime], Any], scheduled: datetime) -> Any:
    if inspect.iscoroutinefunction(cycle):
        return await cycle(scheduled)
    result = await asyncio.to_thread(cycle, scheduled)
    return await result if inspect.isawaitable(result) else result


class SimulatedClock:
    """A ``Clock`` that the simulated trigger (or a test) sets."""

    def __init__(self, now: datetime):
        _check_aware(now)
        self.now = now

    def now_utc(self) -> datetime:
        return self.now

    def set(self, now: datetime) -> None:
        _check_aware(now)
        self.now = now


class SimulatedTrigger:
    """Accelerated time for the demo: fires at ``start``, ``start + step``, … as fast as the
    cycles run, setting ``clock`` to each slot first. Same ``serve``/``run`` as
    ``CycleScheduler``; cycles never overlap (each awaits the previous one)."""

    def __init__(self, start: datetime, step: timedelta = QUARTER_HOUR,
                 clock: SimulatedClock | None = None, gate: CycleGate | None = None):
        _check_aware(start)
        self.start, self.step = start.astimezone(UTC), step
        self.clock = clock if clock is not None else SimulatedClock(self.start)
        self.gate = gate if gate is not None else CycleGate()
        self._stop = False

    def stop(self) -> None:
        self._stop = True

    async def serve(self, cycle: Callable[[datetime], Any], cycles: int | None = None) -> int:
        """Run ``cycle`` per simulated slot until ``cycles`` ran or ``stop()``; returns how many."""
        self._stop = False
        t, ran = self.start, 0
        while not self._stop and (cycles is None or ran < cycles):
            self.clock.set(t)
            if self.gate.on_fire(t, t).run:
                try:
                    await _call(cycle, t)
                finally:
                    self.gate.done()
                ran += 1
            t += self.step
        return ran

    def run(self, cycle: Callable[[datetime], Any], cycles: int | None = None) -> int:
        return asyncio.run(self.serve(cycle, cycles))


class WallClock:
    """The real UTC clock."""

    def now_utc(self) -> datetime:
        return datetime.now(UTC)


class CycleScheduler:
    """APScheduler 3.x wrapper: one job, cron on aligned ``period`` boundaries in UTC.

    ``period`` must divide an hour (15 min in production; tests use seconds).
    ``grace_s`` is APScheduler's ``misfire_grace_time`` and the gate's grace.
    """

    def __init__(self, period: timedelta = QUARTER_HOUR, grace_s: float = 180.0, clock=None,
                 gate: CycleGate | None = None):
        secs = period.total_seconds()
        if secs <= 0 or 3600 % secs or secs != int(secs):
            raise ValueError(f"period must be a whole number of seconds dividing an hour: {period}")
        self.period = period
        self.grace_s = float(grace_s)
        self.clock = clock if clock is not None else WallClock()
        self.gate = gate if gate is not None else CycleGate(grace_s=grace_s)
        self._stop: asyncio.Event | None = None
        self._scheduler = None
        self._ran = 0

    def trigger(self):
        """The APScheduler CronTrigger: minutes 0/15/30/45 (for 15 min), UTC."""
        from apscheduler.triggers.cron import CronTrigger

        secs = int(self.period.total_seconds())
        if secs % 60 == 0:
            minutes = ",".join(str(m) for m in range(0, 60, secs // 60))
            return CronTrigger(minute=minutes, second=0, timezone=UTC)
        return CronTrigger(second=",".join(str(s) for s in range(0, 60, secs)), timezone=UTC)

    def build(self, cycle: Callable[[datetime], Any], cycles: int | None = None):
        """An AsyncIOScheduler (not started) with the cycle job and the skip listener."""
        from apscheduler.events import EVENT_JOB_MAX_INSTANCES, EVENT_JOB_MISSED
        from apscheduler.schedulers.asyncio import AsyncIOScheduler

        async def fire() -> None:
            now = self.clock.now_utc()
            slot = current_slot(now, self.period)
            if not self.gate.on_fire(slot, now, time.monotonic()).run:
                return
            try:
                await _call(cycle, slot)
            finally:
                self.gate.done()
                self._ran += 1
                if cycles is not None and self._ran >= cycles and self._stop is not None:
                    self._stop.set()

        def on_event(event) -> None:
            times = getattr(event, "scheduled_run_times", None) or [event.scheduled_run_time]
            now = self.clock.now_utc()
            if event.code == EVENT_JOB_MAX_INSTANCES:
                self.gate.skip(times[-1], now, "overrun: previous cycle still running")
            else:
                late = (now - times[-1]).total_seconds()
                self.gate.skip(times[-1], now,
                               f"late by {late:.0f} s beyond grace of {self.grace_s:.0f} s")

        sched = AsyncIOScheduler(timezone=UTC)
        sched.add_job(fire, self.trigger(), id="cycle", name="cycle", max_instances=1,
                      coalesce=True, misfire_grace_time=int(max(1, self.grace_s)))
        sched.add_listener(on_event, EVENT_JOB_MAX_INSTANCES | EVENT_JOB_MISSED)
        return sched

    async def serve(self, cycle: Callable[[datetime], Any], cycles: int | None = None) -> int:
        """Run cycles on the schedule until ``stop()`` (or ``cycles`` ran); returns how many."""
        self._stop, self._ran = asyncio.Event(), 0
        self._scheduler = self.build(cycle, cycles)
        self._scheduler.start()
        try:
            await self._stop.wait()
        finally:
            self._scheduler.shutdown(wait=False)
        return self._ran

    def run(self, cycle: Callable[[datetime], Any], cycles: int | None = None) -> int:
        return asyncio.run(self.serve(cycle, cycles))

    def stop(self) -> None:
        if self._stop is not None:
            self._stop.set()
