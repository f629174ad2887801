"""Fault injection for ``demo`` and the chaos soak: a killed write batch, a crashed cycle, and the
hooks that make the historian, solver, audit store and signals fail on cue."""

from __future__ import annotations


class CrashedCycle:
    """Stands in for the CycleResult of a cycle that raised or whose process was killed (the
    plant runs that slot on local control)."""

    def __init__(self, t0, level: str = "crash"):
        self.t0_utc, self.level, self.forecasts, self.report = t0, level, None, None

class KillSwitch:
    """A field device whose next write, once ``armed``, never returns (sets ``hit``): where the
    demo's daemon "dies" mid write batch."""

    def __init__(self, inner):
        import asyncio

        self.inner, self.armed, self.hit = inner, False, asyncio.Event()

    def __getattr__(self, name):
        return getattr(self.inner, name)

    async def write(self, values):
        import asyncio

        if self.armed:
            self.armed = False
            self.hit.set()
            await asyncio.Event().wait()
        return await self.inner.write(values)

class ChaosHooks:
    """The soak's fault injection inside ``run_demo``: wraps the MPC's ``make_step`` and the audit
    store's ``append`` (both pass through while no fault is active), rewrites or deletes one
    signal's historian rows, fails or slows the daemon's historian engine (``reader``: its
    connect raises, or each query first waits up to ``slow_s``), and keeps the clock offset of clock
    jumps."""

    def __init__(self, mpc, audit, engine, mapping, reader, slow_s: float):
        import sqlite3
        import threading
        from datetime import timedelta

        import sqlalchemy as sa

        from prosumer_daemon.errors import SolverFailed, SolverTimeout, StorageError

        self.offset = timedelta(0)
        self.solver: str | None = None
        self.audit_down: str | None = None  # the StorageError kind while the store fails
        self.historian_down = False
        self.reader = reader
        self.answering = threading.Event()  # cleared while the historian is slow
        self.answering.set()
        self.signals: dict[str, list] = {}  # signal → [kind, held value]
        self.engine, self.mapping = engine, mapping
        solve, append = mpc.make_step, audit.append

        def make_step(state, forecasts):
            if self.solver == "fail":
                raise SolverFailed("chaos: injected solver failure")
            if self.solver == "timeout":
                raise SolverTimeout("chaos: injected solver time-out (no incumbent)")
            return solve(state, forecasts)

        def append_record(record):
            if self.audit_down:
                raise StorageError(f"chaos: injected {self.audit_down}", kind=self.audit_down,
                                   operation="audit append")
            return append(record)

        def connect(*_args):
            if self.historian_down:
                raise sqlite3.OperationalError("unable to open database file (chaos)")

        def execute(*_args):
            self.answering.wait(slow_s)  # at once unless slow

        mpc.make_step = make_step
        audit.append = append_record
        sa.event.listen(reader, "do_connect", connect)
        sa.event.listen(reader, "before_cursor_execute", execute)

    def apply(self, action: str, t0) -> None:
        name, _, arg = action.partition(":")
        if name in ("solver_fail", "solver_timeout", "solver_ok"):
            self.solver = {"solver_fail": "fail", "solver_timeout": "timeout"}.get(name)
        elif name in ("audit_fail", "audit_ok"):
            self.audit_down = (arg or "disk_full") if name == "audit_fail" else None
        elif name in ("historian_down", "historian_slow", "historian_ok"):
            self.historian_down = name == "historian_down"
            (self.answering.clear if name == "historian_slow" else self.answering.set)()
            if self.historian_down:
                self.reader.dispose()  # pooled connections go too: every connect must fail
        elif name == "signal_ok":
            self.signals.pop(arg, None)
        elif name.startswith("signal_"):
            kind = name.removeprefix("signal_")
            if kind not in ("stale", "missing", "nan", "out_of_range", "flatline"):
                raise ValueError(f"unknown fault action {action!r}")
            self.signals[arg] = [kind, None]
            if kind in ("stale", "missing"):
                from datetime import timedelta

                sig = self.mapping.signals[arg]
                keep = sig.max_age + timedelta(minutes=15) if kind == "stale" \
                    else timedelta(days=3)
                self._delete_since(arg, t0 - keep)
        else:
            raise ValueError(f"unknown fault action {action!r}")

    def _delete_since(self, signal: str, cutoff) -> None:
        import sqlalchemy as sa

        from adapters.historian_sql.writer import tables_for

        sig = self.mapping.signals[signal]
        tcfg = self.mapping.tables[sig.table]
        table = tables_for(self.mapping)[1][sig.table]
        with self.engine.begin() as conn:
            conn.execute(sa.delete(table).where(table.c[tcfg.tag_column] == sig.tag,
                                                table.c[tcfg.time_column] > cutoff))

    def filter_rows(self, rows: list) -> list:
        """The twin's measurement rows with the active signal faults applied."""
        from datetime import timedelta

        if not self.signals:
            return rows
        out = []
        for t, values in rows:
            values = dict(values)
            for signal, st in self.signals.items():
                kind = st[0]
                if signal not in values:
                    continue
                if kind in ("stale", "missing"):
                    values.pop(signal)
                elif kind == "nan":
                    values[signal] = float("nan")
                elif kind == "out_of_range":
                    hi = self.mapping.signals[signal].max
                    values[signal] = 7.0 if hi is None else hi + 50.0
                elif kind == "flatline":
                    if st[1] is None:  # a stuck sensor: its value repeated, rows back-filled
                        st[1] = float(values[signal])
                        fl = self.mapping.signals[signal].flatline
                        n = (fl.samples or 24) if fl is not None else 24
                        out += [(t - timedelta(seconds=k), {signal: st[1]})
                                for k in range(n, 0, -1)]
                    values[signal] = st[1]
            out.append((t, values))
        return out

    def event(self, i: int, t0, res, crash: str | None) -> dict:
        if res is None:
            return {"i": i, "t0": t0.timestamp(), "cycle_id": None, "level": None,
                    "audit_ok": None, "storage_fault": bool(self.audit_down), "written": {},
                    "refused": 0, "crash": crash}
        return {"i": i, "t0": t0.timestamp(), "cycle_id": res.cycle_id, "level": res.level,
                "audit_ok": res.audit_ok, "storage_fault": bool(self.audit_down),
                "written": {d: {p: s.value for p, s in st.items() if s.ok}
                            for d, st in res.written.items()},
                "refused": sum(not s.ok for st in res.written.values() for s in st.values()),
                "degraded": sorted(res.degraded), "crash": crash,
                "healthy": bool(res.level == "mpc" and res.writes_ok and not res.degraded
                                and res.audit_ok is not False)}
