"""In-memory fakes of the Cycle's ports: historian, field device, audit store, and the
rule-based controller standing in for the MPC (can fail or be slow)."""

from __future__ import annotations

import time

from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.errors import DeviceUnavailable, SolverFailed
from prosumer_daemon.ports import AuditRecord, PointStatus, Sample, WriteResult


class FakeHistorian:
    def __init__(self, site):
        self.values = {f"t_room_c.{r}": 22.0 for r in site.room_names}
        self.values.update(t_dhw_c=52.0, soc_bat_pct=40.0, soc_ev_pct=60.0, ev_connected=1.0)
        self.problems: dict[str, str] = {}

    def latest(self, signals, now_utc):
        return {s: Sample(s, now_utc, None, self.problems[s]) if s in self.problems
                else Sample(s, now_utc, self.values[s]) for s in signals}

    def history(self, signal, start_utc, end_utc):
        return []


class FakeDevice:
    def __init__(self, name, mismatch=()):
        self.name, self.up, self.mismatch = name, True, set(mismatch)
        self.held: dict = {}
        self.writes = 0

    @property
    def connected(self):
        return self.up

    async def connect(self):
        if not self.up:
            raise DeviceUnavailable(f"{self.name}: connection refused")

    async def close(self):
        pass

    async def read(self, points):
        return {p: PointStatus(p, True, self.held.get(p)) for p in points}

    async def write(self, values):
        if not self.up:
            raise DeviceUnavailable(f"{self.name}: connection refused")
        self.writes += 1
        self.held.update(values)
        statuses = tuple(PointStatus(p, True, (-1 if p in self.mismatch else v))
                         for p, v in values.items())
        return WriteResult(statuses, verified=not (self.mismatch & set(values)))


class FakeAudit:
    def __init__(self):
        self.records: list[AuditRecord] = []

    def append(self, record):
        self.records.append(record)

    def last(self, n=1):
        return self.records[-n:]


class Controller:
    """The rule-based controller standing in for the MPC; can fail or be slow."""

    def __init__(self, site):
        self.inner = RuleBasedController(site)
        self.fail = False
        self.sleep_s = 0.0

    def make_step(self, state, fc):
        if self.sleep_s:
            time.sleep(self.sleep_s)
        if self.fail:
            raise SolverFailed("infeasible (test)")
        self.state = state
        return self.inner.make_step(state, fc)
