"""A short daemon-like loop for the SIGKILL test (tests/reliability/test_sigkill.py), run as a
module from the repository root; not collected by pytest.

``python -m tests.support.killable_loop AUDIT_DB INDICES SLOW_INDEX``: runs the real Cycle
(rule-based controller as the MPC, fake historian) with a SqlAuditStore on the SQLite file
``AUDIT_DB``, the write journal ``AUDIT_DB.journal.json`` and two real devices: the PLC
(SimOpcUaServer + OpcUaDevice) and the inverter (SimModbusServer + ModbusDevice), for the
comma-separated cycle ``INDICES`` (t0 = T0 + index · 15 min). In cycle ``SLOW_INDEX`` the
inverter write waits 60 s after the PLC was written (prints ``HALF <id>``), so the parent can
kill the process in the middle of a write batch.
"""

from __future__ import annotations

import asyncio
import sys


class SlowWrite:
    """Delegates to a device; ``write`` hangs once ``armed`` (after printing HALF)."""

    def __init__(self, inner):
        self.inner, self.armed, self.cycle_id = inner, False, ""

    def __getattr__(self, name):
        return getattr(self.inner, name)

    async def write(self, values):
        if self.armed:
            print(f"HALF {self.cycle_id}", flush=True)
            await asyncio.sleep(60)
        return await self.inner.write(values)


async def main(db: str, indices: list[int], slow: int) -> None:
    import sqlalchemy as sa

    from adapters.historian_sql import SqlAuditStore
    from adapters.journal import FileWriteJournal
    from adapters.modbus.device import ModbusDevice
    from adapters.opcua.device import OpcUaDevice
    from adapters.sim.plc_servers import SimModbusServer, SimOpcUaServer
    from prosumer_daemon.config import load_site_config
    from prosumer_daemon.control.baseline import RuleBasedController
    from prosumer_daemon.runtime.cycle import Cycle, CycleOptions, DeviceRoute, cycle_id_for
    from prosumer_daemon.runtime.guard import Guard, limits_from_site
    from prosumer_daemon.simulation.scenario import reference_forecasts
    from tests.support import ROOT
    from tests.support.cycle import STEP, T0
    from tests.support.fakes import FakeHistorian
    from tests.support.sims import modbus_map, opcua_map

    site = load_site_config(ROOT / "config/site.example.yaml")
    async with SimOpcUaServer(opcua_map()) as plc_sim, SimModbusServer(modbus_map()) as inv_sim:
        plc = OpcUaDevice(plc_sim.point_map)
        inv = SlowWrite(ModbusDevice(inv_sim.point_map))
        routes = [DeviceRoute(plc, frozenset(plc_sim.map.points)),
                  DeviceRoute(inv, frozenset(inv_sim.map.points), heartbeat_mod=2**16)]
        cycle = Cycle(site, historian=FakeHistorian(site),
                      forecasts=lambda t0: reference_forecasts(site, t0),
                      controller=RuleBasedController(site), rules=RuleBasedController(site),
                      guard=Guard(limits_from_site(site, 10.0)), routes=routes,
                      audit=SqlAuditStore(sa.create_engine(f"sqlite:///{db}")),
                      options=CycleOptions(site_id="k"),
                      journal=FileWriteJournal(f"{db}.journal.json"))
        for k in indices:
            t0 = T0 + k * STEP
            inv.armed, inv.cycle_id = k == slow, cycle_id_for(t0, "k")
            res = await cycle.run(t0)
            print(f"DONE {res.cycle_id} {res.level} audit_ok={res.audit_ok}", flush=True)
        await cycle.close()


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], [int(k) for k in sys.argv[2].split(",")], int(sys.argv[3])))
