"""One supervisory cycle (DESIGN §1) as one explicit object over one snapshot.

``Cycle.run(t0_utc) -> CycleResult`` runs the phases in order, each timed:

1. **read** — ``historian.latest`` for the signals the controller needs (one snapshot), in a
   worker thread with a deadline like the solve (a hung database degrades every signal);
2. **estimate** — per-signal plausibility: a stale / missing / NaN / out-of-range value is
   replaced by the previous plan's prediction for ``t0`` (else the last good value, else a safe
   default) and the signal is marked *degraded*; the cycle never crashes on a bad signal. When
   *every* signal is degraded and none was measured within ``max_blind_s`` the state is unknown:
   neither the MPC nor the rules run on it (the previous plan's step while valid, else release).
   A previous plan is followed only while it is at most ``previous_plan_max_age_s`` old;
3. **forecast** — the ``ForecastSource`` (a callable ``t0 -> Forecasts``);
4. **solve** — ``controller.make_step`` in a worker thread with a deadline
   (``asyncio.to_thread`` + ``asyncio.wait_for``), so the event loop (OPC UA / Modbus sessions,
   the watchdog) is never starved; a solve still running from an earlier timeout blocks the next
   one (the cycle falls back instead of stacking threads);
5. **envelope** — optional ``EnvelopeStage`` (flexibility envelope, DSO channel); it may return a
   re-solved plan (an accepted DSO request);
6. **guard** — ``Guard.apply`` against the last values written (clamp, rate, heartbeat, lease);
7. **write** — every device must answer a probe first (a stale session gets one reconnect);
   then every ``DeviceRoute`` gets its setpoints, each read back and verified, and only when
   every setpoint of every device is accepted and verified are heartbeat and lease (and
   ``supervisor_enable``) written in a separate, final write (DESIGN §6). A refused or
   unverified point: no lease anywhere, ``supervisor_enable`` false, level ``release`` with the
   per-point cause (``refused``); a device that cannot be reached: ``release``, nothing written
   (the PLCs' watchdogs take over);
8. **record** — one ``AuditRecord`` (inputs summary, plan summary, envelope reference, setpoints,
   written and read-back values, SolveReport, fallback level, timings), stored in a worker
   thread with a deadline; records the store refuses wait in an ordered backlog.

With a ``WriteJournal`` the write phase notes the batch before the first device is written and
each device that answered; the note is cleared once the cycle is recorded. A process killed in
between leaves the note: the next process's first cycle records the interrupted cycle as
``<cycle_id>-interrupted`` (which devices were written, which not confirmed, the values) and names
it in its own record (``interrupted_cycle``); its own full batch then overwrites every device.

The fallback ladder (``FallbackLadder``) logs a change of level once; lost / recovered signals,
devices, envelope and audit store are logged once per transition too. Every phase logs
``event="phase"`` and the cycle ends with ``event="cycle"``, all with ``cycle_id``.
``dry_run=True`` does everything up to the guard and writes nothing (no device, no channel, no
audit, no state change of the guard or ladder). Nothing here imports ``adapters``: devices,
historian, audit store and DSO channel arrive as ports.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime, timedelta
from typing import Any

import structlog

from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.domain.plan import Plan
from prosumer_daemon.domain.signals import Forecasts, PlantState
from prosumer_daemon.domain.timegrid import iso_utc
from prosumer_daemon.errors import DeviceTimeout, DeviceUnavailable
from prosumer_daemon.ports import (
    AuditRecord,
    AuditStore,
    Clock,
    Historian,
    WriteJournal,
)
from prosumer_daemon.runtime.cycle_model import (  # noqa: F401 — the cycle's public names
    AUDIT_BACKLOG,
    LEASE_POINTS,
    SUPERVISOR_POINT,
    Controller,
    CycleOptions,
    CycleResult,
    DeviceRoute,
    EnvelopeStage,
    ForecastSource,
    cycle_id_for,
    predicted_at,
    routes_for,
    state_signals,
)
from prosumer_daemon.runtime.fallback import CycleHealth, FallbackLadder, Level, choose
from prosumer_daemon.runtime.guard import Guard

PHASES = ("read", "estimate", "forecast", "solve", "envelope", "guard", "write", "record")
# plausible ranges the estimate phase accepts (canonical units), on top of the historian checks
PLAUSIBLE = {"t_room_c": (0.0, 45.0), "t_dhw_c": (5.0, 95.0), "soc_bat_pct": (0.0, 100.0),
             "soc_ev_pct": (0.0, 100.0)}
DEFAULTS = {"t_room_c": 21.0, "t_dhw_c": 50.0, "soc_bat_pct": 50.0, "soc_ev_pct": 50.0}


class _Transitions:
    """Log a per-key problem when it appears (or changes) and when it is gone — once each."""

    def __init__(self, log):
        self._log = log
        self._state: dict[str, str] = {}

    def update(self, key: str, problem: str | None, event: str, **kw) -> None:
        old = self._state.get(key)
        if problem:
            kind = problem.split(":")[0][:60]
            if old != kind:
                self._log.warning(f"{event}_lost", source=key, problem=problem, **kw)
                self._state[key] = kind
        elif old is not None:
            self._log.info(f"{event}_recovered", source=key, **kw)
            del self._state[key]

    @property
    def active(self) -> dict[str, str]:
        return dict(self._state)


class Cycle:
    """The cycle over ports (see the module docstring). ``rules`` is the rule-based controller of
    the ladder. ``clock`` (the real clock in production) dates the lease: ``valid_until`` is the
    clock's now plus the plan's lease length, so a cycle planned for a past ``t0`` (``once --at``)
    never writes a lease that has already run out; without a clock the lease is dated from t0
    (simulated time)."""

    def __init__(self, site: SiteParams, *, historian: Historian, forecasts: ForecastSource,
                 controller: Controller, rules: Controller, guard: Guard,
                 routes: Sequence[DeviceRoute], audit: AuditStore | None = None,
                 envelope: EnvelopeStage | None = None, ladder: FallbackLadder | None = None,
                 options: CycleOptions | None = None, logger=None,
                 on_result: Callable[[CycleResult], None] | None = None,
                 journal: WriteJournal | None = None, clock: Clock | None = None):
        self.site = site
        self.clock = clock
        self.historian, self.forecast_source = historian, forecasts
        self.controller, self.rules, self.guard = controller, rules, guard
        self.routes = list(routes)
        self.audit, self.envelope_stage = audit, envelope
        self.options = options or CycleOptions()
        self.log = logger if logger is not None else structlog.get_logger("prosumer.cycle")
        self.ladder = ladder if ladder is not None else FallbackLadder(logger=self.log)
        self.on_result = on_result
        self.last_plan: Plan | None = None
        self.last_written: dict[str, Any] | None = None
        self.last_good: dict[str, float] = {}
        self._busy: dict[str, asyncio.Future] = {}  # worker thread per kind (solver, historian, …)
        self._signals = _Transitions(self.log)
        self._sources = _Transitions(self.log)
        self._pending_audit: deque[AuditRecord] = deque(maxlen=AUDIT_BACKLOG)
        self.journal = journal
        self._journal_checked = False
        self._measured_utc: dict[str, datetime] = {}  # last cycle each signal was measured

    # --- the signals the controller needs -------------------------------------------------

    @property
    def signals(self) -> list[str]:
        return state_signals(self.site)

    @property
    def problems(self) -> dict[str, str]:
        """The sources with a problem now (historian, forecasts, envelope, ``device:…``,
        ``write:…``, audit, journal): name → kind of problem (what was logged as lost)."""
        return self._sources.active

    # --- phases ---------------------------------------------------------------------------

    async def run(self, t0_utc: datetime) -> CycleResult:
        """Run the phases for the cycle at ``t0_utc`` (aware, on the 15-min grid)."""
        if t0_utc.utcoffset() is None:
            raise ValueError("t0_utc must be timezone-aware (UTC)")
        t0 = t0_utc.astimezone(UTC)
        opt = self.options
        res = CycleResult(cycle_id_for(t0, opt.site_id, opt.cycle_id_suffix), t0,
                          dry_run=opt.dry_run)
        with structlog.contextvars.bound_contextvars(cycle_id=res.cycle_id):
            return await self._run(t0, res)

    async def _run(self, t0: datetime, res: CycleResult) -> CycleResult:
        opt = self.options
        log = self.log.bind(cycle_id=res.cycle_id)
        self._signals._log = self._sources._log = log
        t_cycle = time.perf_counter()
        if not opt.dry_run and self.journal is not None and not self._journal_checked:
            self._journal_checked = True
            self._recover_interrupted(res, log)

        async def timed(phase: str, fn, *args):
            t = time.perf_counter()
            try:
                out = fn(*args)
                if asyncio.iscoroutine(out):
                    out = await out
                return out
            finally:
                res.timings_s[phase] = time.perf_counter() - t
                log.info("phase", phase=phase, duration_s=round(res.timings_s[phase], 4))

        samples, read_problem = await timed("read", self._read, t0)
        res.state = await timed("estimate", self._estimate, t0, samples, res, read_problem)
        res.forecasts, fc_problem = await timed("forecast", self._forecast, t0)
        blind = self._blind(t0, res)
        if blind:  # planning on invented state would be fiction: previous plan or release
            mpc_ok, detail = False, blind
            res.timings_s["solve"] = 0.0
        else:
            mpc_ok, detail = await timed("solve", self._solve, res, fc_problem)
        prev_sp = (None if mpc_ok or self.last_plan is None or t0 - self.last_plan.t0_utc
                   > timedelta(seconds=opt.previous_plan_max_age_s)
                   else self.last_plan.step_at(t0))
        rules_plan = None
        if not mpc_ok and prev_sp is None and res.forecasts is not None and not blind:
            try:
                rules_plan = self.rules.make_step(res.state, res.forecasts)
            except Exception as err:  # the ladder goes on to release
                detail = f"{detail}; rules failed: {err}"
        if mpc_ok:
            await timed("envelope", self._envelope, res)
            res.source, res.setpoints = "mpc", res.plan.setpoints
        else:
            res.timings_s["envelope"] = 0.0
            if prev_sp is not None:
                res.source, res.setpoints = "previous_plan", prev_sp
            elif rules_plan is not None:
                res.source, res.setpoints = "rules", rules_plan.setpoints
                res.report = res.report or rules_plan.report
        health = CycleHealth(mpc_ok=mpc_ok, previous_plan_valid=prev_sp is not None,
                             rules_ok=rules_plan is not None, detail=detail, blind=blind)
        if res.setpoints is not None:
            await timed("guard", self._guard, res)
        else:
            res.timings_s["guard"] = 0.0
        await timed("write", self._write, res, health)
        if mpc_ok and res.plan is not None:
            self.last_plan = res.plan
        await timed("record", self._record, res)
        res.timings_s["total"] = time.perf_counter() - t_cycle
        log.info("cycle", t0_utc=iso_utc(t0), fallback_level=res.level, source=res.source,
                 status=None if res.report is None else res.report.status,
                 degraded=sorted(res.degraded), dry_run=opt.dry_run,
                 writes_ok=res.writes_ok if not opt.dry_run else None,
                 timings_ms={k: round(v * 1000, 1) for k, v in res.timings_s.items()})
        if self.on_result is not None:
            self.on_result(res)
        return res

    async def _source(self, kind: str, what: str, deadline_s: float, fn, *args):
        """``fn(*args)`` through ``_in_thread``; returns (result or None, problem or ""), the
        problem (``timeout: …`` / ``error: …``) also updates the source ``kind``."""
        try:
            out, problem = await self._in_thread(kind, deadline_s, fn, *args), ""
        except TimeoutError as err:
            msg = str(err) or f"{what} deadline of {deadline_s:g} s passed"
            out, problem = None, f"timeout: {msg}"
        except Exception as err:  # a port should not raise; degrade if it does
            out, problem = None, f"error: {type(err).__name__}: {err}"
        self._sources.update(kind, problem or None, "source")
        return out, problem

    async def _read(self, t0: datetime) -> tuple[Mapping, str]:
        """The historian's samples, and why there are none when the read failed."""
        samples, problem = await self._source("historian", "read", self.options.read_deadline_s,
                                              self.historian.latest, self.signals, t0)
        return (samples, "") if not problem else ({}, f"historian {problem}")

    def _estimate(self, t0: datetime, samples: Mapping, res: CycleResult,
                  read_problem: str = "") -> PlantState:
        values: dict[str, float] = {}
        for sig in self.signals:
            s = samples.get(sig)
            base, _, room = sig.partition(".")
            v = None if s is None or not s.ok else float(s.value)
            problem = (read_problem or "missing") if s is None else s.problem
            if v is not None and not math.isfinite(v):
                v, problem = None, "not finite"
            lo_hi = PLAUSIBLE.get(base)
            if v is not None and lo_hi is not None and not lo_hi[0] <= v <= lo_hi[1]:
                problem, v = f"implausible: {v:g} outside [{lo_hi[0]:g}, {lo_hi[1]:g}]", None
            if v is not None:
                self.last_good[sig] = v
                self._measured_utc[sig] = t0
                values[sig] = v
                self._signals.update(sig, None, "signal")
                continue
            problem = problem or "unusable"
            pred = (predicted_at(self.last_plan, t0, base, room or None)
                    if self.last_plan is not None else None)
            if pred is not None:
                v, how = pred, "previous plan's prediction"
            elif sig in self.last_good:
                v, how = self.last_good[sig], "last good value"
            else:
                v, how = (0.0 if base == "ev_connected" else DEFAULTS[base]), "safe default"
            values[sig] = v
            res.degraded[sig] = f"{problem} -> {how} {v:.3g}"
            self._signals.update(sig, problem, "signal")
        return PlantState(
            t_room_c={r: values[f"t_room_c.{r}"] for r in self.site.room_names},
            t_dhw_c=values["t_dhw_c"], soc_bat_pct=values["soc_bat_pct"],
            soc_ev_pct=values["soc_ev_pct"], ev_connected=values["ev_connected"] >= 0.5)

    def _blind(self, t0: datetime, res: CycleResult) -> str:
        """Why the plant state is unknown (empty when it is known): every signal is degraded
        and none was measured within ``max_blind_s`` (a first cycle with the historian down, or
        one that has been down for hours: the previous plans' predictions have drifted)."""
        if len(res.degraded) < len(self.signals):
            return ""
        limit = timedelta(seconds=self.options.max_blind_s)
        if any(t0 - t <= limit for t in self._measured_utc.values()):
            return ""
        which = f" (none of the {len(self.signals)} state signals in the historian)"
        return (f"no plant state: no signal measured within {self.options.max_blind_s / 3600:g} h"
                if self._measured_utc else "no plant state: no signal measured yet" + which)

    async def _forecast(self, t0: datetime) -> tuple[Forecasts | None, str]:
        """The forecasts, built in a worker thread (they read the historian's history, which
        may hang like the read phase), awaited at most ``forecast_deadline_s``."""
        return await self._source("forecasts", "forecast", self.options.forecast_deadline_s,
                                  self.forecast_source, t0)

    async def _in_thread(self, kind: str, deadline_s: float, fn, *args):
        """``fn(*args)`` in a worker thread, awaited at most ``deadline_s``; the thread of a
        timed-out call is remembered so no second one of its ``kind`` starts while it runs."""
        busy = self._busy.get(kind)
        if busy is not None and not busy.done():
            what = "solve" if kind == "solver" else f"{kind} call"
            raise TimeoutError(f"an earlier {what} is still running")
        fut = asyncio.ensure_future(asyncio.to_thread(fn, *args))
        fut.add_done_callback(lambda f: f.cancelled() or f.exception())
        self._busy[kind] = fut
        return await asyncio.wait_for(asyncio.shield(fut), deadline_s)

    async def _solve(self, res: CycleResult, fc_problem: str = "") -> tuple[bool, str]:
        if res.forecasts is None:
            return False, f"no forecasts ({fc_problem})"
        try:
            plan = await self._in_thread("solver", self.options.solve_deadline_s,
                                         self.controller.make_step, res.state, res.forecasts)
        except TimeoutError as err:
            msg = str(err) or f"solve deadline of {self.options.solve_deadline_s:g} s passed"
            return False, msg
        except Exception as err:  # SolveError and anything unexpected: fall back
            rep = getattr(err, "report", None)
            if rep is not None:
                res.report = rep
            return False, f"{type(err).__name__}: {err}"
        res.plan, res.report = plan, plan.report
        return True, ""

    async def _envelope(self, res: CycleResult) -> None:
        if self.envelope_stage is None:
            return
        try:
            plan, ref = await self._in_thread(
                "solver", self.options.envelope_deadline_s, self.envelope_stage, res.state,
                res.forecasts, res.plan, res.t0_utc, not self.options.dry_run)
        except Exception as err:
            self._sources.update("envelope", f"{type(err).__name__}: {err}", "source")
            return
        self._sources.update("envelope", None, "source")
        res.plan, res.report, res.envelope = plan, plan.report, ref


    def _guard(self, res: CycleResult) -> None:
        out = self.guard.apply(res.setpoints, self.last_written)
        res.values, res.adjustments = dict(out.values), out.adjustments
        if self.clock is not None and "valid_until_epoch_s" in res.values:
            sp = res.setpoints
            until = self.clock.now_utc() + (sp.valid_until_utc - res.t0_utc)
            res.values["valid_until_epoch_s"] = int(until.timestamp())

    async def _probe(self, route: DeviceRoute) -> None:
        """Connect (a live-session check in the adapter) and read one point. A peer can accept
        the TCP connect and still not answer (frozen, blackholed), so every device must answer
        before any is written and a dead one releases the whole batch. A session that went
        stale (the PLC restarted since the last cycle) gets one reconnect within the cycle."""
        dev = route.device
        probe = sorted(route.points)[:1]
        try:
            await dev.connect()
            await dev.read(probe)
        except DeviceTimeout:
            raise
        except DeviceUnavailable:
            await dev.close()
            await dev.connect()
            await dev.read(probe)

    async def _write(self, res: CycleResult, health: CycleHealth) -> None:
        """The write protocol of DESIGN §6: every setpoint of every device first, each read back;
        only when all are accepted and verified, heartbeat and lease (and ``supervisor_enable``
        true) in a separate, final write. Anything refused or unverified: no heartbeat or lease
        this cycle (the PLCs take over within the lease), ``supervisor_enable`` false where a
        device has it, level ``release`` with the per-point cause; the next cycle starts over."""
        if self.options.dry_run:
            level, reason = choose(health)
            res.level, res.reason = level.value, reason
            return
        reachable = True
        for r in self.routes:
            name = r.device.name
            try:
                await self._probe(r)
                self._sources.update(f"device:{name}", None, "source")
            except Exception as err:
                reachable = False
                res.device_errors[name] = f"{type(err).__name__}: {err}"
                self._sources.update(f"device:{name}", f"unreachable: {err}", "source")
        health = CycleHealth(health.mpc_ok, health.previous_plan_valid, health.rules_ok,
                             devices_reachable=reachable, detail=health.detail,
                             blind=health.blind)
        level, reason = self.ladder.decide(health)
        if level is Level.RELEASE or not res.values:
            if reachable:
                await self._release(res)
            self._commit(res, Level.RELEASE if not res.values else level, reason)
            return
        setpoints, finals = [], []
        for r in self.routes:
            vals = {p: v for p, v in res.values.items() if p in r.points}
            lease = {p: vals.pop(p) for p in LEASE_POINTS if p in vals}
            if "heartbeat" in lease:
                lease["heartbeat"] = int(lease["heartbeat"]) % r.heartbeat_mod
            if SUPERVISOR_POINT in r.points:
                lease[SUPERVISOR_POINT] = True
            if vals:
                setpoints.append((r.device, vals))
            if lease:
                finals.append((r.device, lease))
        self._journal_call("begin", res.cycle_id, res.t0_utc,
                           [d.name for d, _ in setpoints or finals], res.values)
        accepted = await self._write_batch(res, setpoints)
        refused = dict(res.refused)
        if not refused:
            accepted |= await self._write_batch(res, finals, lease=True)
        elif finals:
            res.lease_withheld = True
            await self._release(res)
        prev = dict(self.last_written or {})
        prev.update({p: v for p, v in res.values.items() if p in accepted})
        self.last_written = prev
        if res.refused:
            causes = "; ".join(f"{k}: {v}" for k, v in res.refused.items())
            what = "lease not written" if refused else "setpoints verified, lease refused"
            self._commit(res, Level.RELEASE, f"write refused ({what}): {causes}")
        else:
            self._commit(res, level, reason)

    async def _write_batch(self, res: CycleResult, batch, lease: bool = False) -> set[str]:
        """Write each (device, values); per-point causes of anything refused or unverified go to
        ``res.refused`` (``device.point``). Returns the points every device accepted."""
        accepted: set[str] = set()
        for device, vals in batch:
            name = device.name
            try:
                wr = await device.write(vals)
            except Exception as err:
                res.device_errors[name] = f"{type(err).__name__}: {err}"
                res.refused[name] = f"write failed: {type(err).__name__}: {err}"
                self._sources.update(f"device:{name}", f"unreachable: write failed: {err}",
                                     "source")
                continue
            if not lease:
                self._journal_call("written", name)
            res.written.setdefault(name, {}).update({s.point: s for s in wr.statuses})
            res.verified[name] = res.verified.get(name, True) and bool(wr.verified)
            bad = {s.point: s.error or "refused" for s in wr.statuses if not s.ok}
            if not wr.verified and not bad:
                bad = {"*": "read-back not verified"}
            for point, cause in bad.items():
                res.refused[f"{name}.{point}"] = cause
            accepted |= {s.point for s in wr.statuses if s.ok}
            self._sources.update(f"write:{name}", "; ".join(bad.values()) if bad else None,
                                 "write")
        return accepted

    async def _release(self, res: CycleResult) -> None:
        """Write ``supervisor_enable`` false to every device whose map has it (best effort: the
        lease runs out anyway)."""
        for r in self.routes:
            if SUPERVISOR_POINT not in r.points:
                continue
            try:
                wr = await r.device.write({SUPERVISOR_POINT: False})
                res.written.setdefault(r.device.name, {}).update(
                    {s.point: s for s in wr.statuses})
            except Exception as err:
                res.device_errors.setdefault(r.device.name, f"{type(err).__name__}: {err}")

    def _commit(self, res: CycleResult, level: Level, reason: str) -> None:
        decision = self.ladder.commit(level, reason)
        res.level, res.reason = decision.level.value, decision.reason

    async def _record(self, res: CycleResult) -> None:
        if self.options.dry_run or self.audit is None:
            return
        # records that could not be stored (disk full, read-only, down) wait here, in order, and
        # go first once the store takes writes again (the store is idempotent on cycle_id)
        self._pending_audit.append(AuditRecord(res.cycle_id, res.t0_utc, res.payload()))
        try:
            await self._in_thread("audit", self.options.audit_deadline_s, self._flush_audit)
            res.audit_ok = True
            self._sources.update("audit", None, "source")
            self._journal_call("end")  # every batch so far is recorded
        except TimeoutError as err:
            res.audit_ok = False
            msg = str(err) or f"audit deadline of {self.options.audit_deadline_s:g} s passed"
            self._sources.update("audit", f"timeout: {msg}", "source",
                                 backlog=len(self._pending_audit))
        except Exception as err:
            res.audit_ok = False
            self._sources.update("audit", f"{type(err).__name__}: {err}", "source",
                                 backlog=len(self._pending_audit))

    def _flush_audit(self) -> None:
        """Append the backlog in order (worker thread; deque ends are thread-safe)."""
        while self._pending_audit:
            self.audit.append(self._pending_audit[0])
            self._pending_audit.popleft()

    # --- write journal ----------------------------------------------------------------------

    def _journal_call(self, what: str, *args) -> None:
        """A journal operation; a failing journal is reported once and never stops a write."""
        if self.journal is None or self.options.dry_run:
            return
        try:
            getattr(self.journal, what)(*args)
            self._sources.update("journal", None, "source")
        except Exception as err:
            self._sources.update("journal", f"{type(err).__name__}: {err}", "source")

    def _recover_interrupted(self, res: CycleResult, log) -> None:
        """Record the batch a killed process left in the journal (see the module docstring)."""
        try:
            note = self.journal.interrupted()
        except Exception as err:
            note = {"error": f"{type(err).__name__}: {err}"}
            self._sources.update("journal", note["error"], "source")
        if note is None:
            return
        devices = [str(d) for d in note.get("devices", [])]
        written = [str(d) for d in note.get("written", [])]
        unconfirmed = [d for d in devices if d not in written]
        if "error" in note:
            state = f"unknown ({note['error']})"
        elif written and unconfirmed:
            state = "half applied"
        elif written:
            state = "applied, not recorded"
        else:
            state = "possibly partly applied (no device confirmed)"
        cid = str(note.get("cycle_id") or f"unknown-before-{res.cycle_id}")
        try:
            t0 = datetime.fromisoformat(str(note.get("t0_utc")).replace("Z", "+00:00"))
            t0 = t0.astimezone(UTC) if t0.utcoffset() is not None else res.t0_utc
        except ValueError:
            t0 = res.t0_utc
        reason = (f"process ended during the write phase: batch {state}; written {written}, "
                  f"not confirmed {unconfirmed}")
        res.interrupted = {"cycle_id": cid, "state": state, "devices_written": written,
                           "devices_unconfirmed": unconfirmed}
        flag = CycleResult(f"{cid}-interrupted", t0, level="interrupted", reason=reason)
        payload = flag.payload()  # the shape of every record, plus what the journal knew
        payload.update(interrupted_cycle_id=cid, detected_by=res.cycle_id, journal=note)
        self._pending_audit.appendleft(AuditRecord(flag.cycle_id, t0, payload))
        log.warning("write_batch_interrupted", interrupted_cycle_id=cid, state=state,
                    devices_written=written, devices_unconfirmed=unconfirmed)

    async def settle(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` for worker threads that timed-out calls left running;
        True when none is left (accelerated-time harnesses: the next slot is 15 min later)."""
        pending = [f for f in self._busy.values() if not f.done()]
        if pending:
            await asyncio.wait(pending, timeout=timeout_s)
        return all(f.done() for f in pending)

    async def close(self) -> None:
        for r in self.routes:
            try:
                await r.device.close()
            except Exception as err:  # closing is best effort
                self.log.warning("device_close_failed", device=r.device.name, error=str(err))
        closer = getattr(self.forecast_source, "close", None)  # e.g. HTTP clients, archive
        if closer is not None:
            try:
                closer()
            except Exception as err:
                self.log.warning("forecast_close_failed", error=str(err))
