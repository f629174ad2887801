"""The write protocol of DESIGN §6 end to end: the production Cycle with the real OPC UA and
Modbus adapters against the strict sim servers. A refused setpoint must leave heartbeat and
lease unchanged on every device and the cycle at ``release``; the next clean cycle returns to
``mpc``; a device restart between cycles is absorbed."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from structlog.testing import capture_logs

from adapters.modbus.device import ModbusDevice
from adapters.opcua.device import OpcUaDevice
from adapters.points import load_point_map
from adapters.sim.plc_servers import SimModbusServer, SimOpcUaServer
from prosumer_daemon.config import load_site_config
from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.ports import Sample
from prosumer_daemon.runtime.cycle import Cycle, CycleOptions, routes_for
from prosumer_daemon.runtime.guard import guard_for
from prosumer_daemon.runtime.scheduler import SimulatedClock
from prosumer_daemon.simulation.scenario import reference_forecasts

ROOT = Path(__file__).resolve().parents[2]
T0 = datetime(2021, 11, 15, 12, 0, tzinfo=UTC)
STEP = timedelta(minutes=15)


class Historian:
    def __init__(self, site):
        self.values = {f"t_room_c.{r}": 21.0 for r in site.room_names}
        self.values.update(t_dhw_c=47.0, soc_bat_pct=40.0, soc_ev_pct=60.0, ev_connected=1.0)

    def latest(self, signals, now_utc):
        return {s: Sample(s, now_utc, self.values[s]) for s in signals}

    def history(self, signal, start_utc, end_utc):
        return []


def _maps():
    plc = load_point_map(ROOT / "config/points/plc-opcua.example.yaml")
    plc = plc.without_security()
    return plc, load_point_map(ROOT / "config/points/inverter-modbus.example.yaml")


class Rig:
    """Both sim servers and a Cycle over the real adapters pointed at them."""

    def __init__(self, plc_map=None, **plc_kw):
        self.site = load_site_config(ROOT / "config/site.example.yaml")
        default_plc, inv_map = _maps()
        plc_map = plc_map or default_plc
        self.plc = SimOpcUaServer(plc_map, other_namespaces=("urn:a", "urn:b"), **plc_kw)
        self.inv = SimModbusServer(inv_map)

    async def __aenter__(self):
        await self.plc.start()
        await self.inv.start()
        maps = [self.plc.point_map.with_device(timeout_s=1.0), self.inv.point_map]
        devices = [(OpcUaDevice(maps[0]), maps[0]), (ModbusDevice(maps[1]), maps[1])]
        self.clock = SimulatedClock(T0)
        rules = RuleBasedController(self.site)
        self.cycle = Cycle(self.site, historian=Historian(self.site),
                           forecasts=lambda t0: reference_forecasts(self.site, t0),
                           controller=rules, rules=RuleBasedController(self.site),
                           guard=guard_for(self.site, maps), routes=routes_for(devices),
                           options=CycleOptions(site_id="t"), clock=self.clock)
        return self

    async def __aexit__(self, *exc):
        await self.cycle.close()
        await self.plc.stop()
        await self.inv.stop()

    async def lease(self) -> tuple:
        return (await self.plc.get("heartbeat"), await self.plc.get("valid_until_epoch_s"),
                self.inv.get("heartbeat"), self.inv.get("valid_until_epoch_s"))

    async def run(self, t0):
        self.clock.set(t0 + timedelta(seconds=3))
        return await self.cycle.run(t0)


@pytest.mark.asyncio
@pytest.mark.parametrize("how", ["type", "unknown", "range"])
async def test_one_refused_setpoint_withholds_the_lease_everywhere(how):
    async with Rig() as rig:
        first = await rig.run(T0)
        assert first.level == "mpc" and first.writes_ok, first.reason
        before = await rig.lease()
        assert before[0] == 1 and before[1] > T0.timestamp()
        if how == "type":  # an online change made the variable another type
            rig.plc.refuse("p_sh_kw", "BadTypeMismatch")
        elif how == "unknown":  # … or removed it
            rig.plc.refuse("p_sh_kw", "BadNodeIdUnknown")
        else:  # the PLC's own range is narrower than the map's
            rig.plc.plc_limits["p_dhw_kw"] = (0.0, 0.1)
        with capture_logs() as logs:
            res = await rig.run(T0 + STEP)
            res2 = await rig.run(T0 + 2 * STEP)
        point = "p_dhw_kw" if how == "range" else "p_sh_kw"
        if how == "range":  # the rules want the tank on at full power: the PLC refuses 1.2 kW
            assert res.values["p_dhw_kw"] > 0.1
        for r in (res, res2):
            assert r.level == "release" and r.lease_withheld
            assert f"plc1.{point}" in r.refused and f"plc1.{point}" in r.reason
            assert not r.writes_ok
        # heartbeat and lease unchanged on BOTH devices: the PLCs take over within the lease
        assert await rig.lease() == before
        # the other setpoints were written (real servers apply node by node)
        assert rig.plc.write_counts["phi_sh_272_kw"] == 3
        falls = [e for e in logs if e["event"] == "fallback"]
        assert [(e["from_level"], e["to_level"]) for e in falls] == [("mpc", "release")]
        rig.plc.accept()
        rig.plc.plc_limits.clear()
        with capture_logs() as logs:
            back = await rig.run(T0 + 3 * STEP)
        assert back.level == "mpc" and back.writes_ok
        after = await rig.lease()
        assert after[0] == after[2] == 2  # the heartbeat moves again (the guard's next value)
        assert after[1] == int((T0 + 3 * STEP + timedelta(seconds=3)).timestamp()
                               + (back.setpoints.valid_until_utc - back.t0_utc).total_seconds())
        assert [e["to_level"] for e in logs if e["event"] == "fallback"] == ["mpc"]


@pytest.mark.asyncio
async def test_refused_modbus_point_withholds_the_plc_lease_too():
    async with Rig() as rig:
        await rig.run(T0)
        before = await rig.lease()
        rig.inv.refuse("p_bat_kw", 0x04)
        res = await rig.run(T0 + STEP)
        assert res.level == "release" and "inverters.p_bat_kw" in res.refused
        assert "exception 0x04" in res.refused["inverters.p_bat_kw"]
        assert await rig.lease() == before


@pytest.mark.asyncio
async def test_device_restart_between_cycles_costs_no_cycle():
    async with Rig() as rig:
        assert (await rig.run(T0)).level == "mpc"
        await rig.plc.reboot()
        await rig.inv.reboot()
        res = await rig.run(T0 + STEP)
        assert res.level == "mpc" and res.writes_ok and not res.device_errors, res.reason
        assert (await rig.lease())[0] == 2


@pytest.mark.asyncio
async def test_map_that_does_not_match_the_plc_releases_with_the_point_named():
    async with Rig(plc_types={"p_sh_kw": "LREAL"}) as rig:
        res = await rig.run(T0)
        assert res.level == "release" and not res.written
        assert "p_sh_kw: PLC node MAIN.stSupervisor.fPSh is Double (LREAL), map says REAL" in \
            res.device_errors["plc1"]
        assert rig.inv.get("heartbeat") == 0  # nothing written anywhere


@pytest.mark.asyncio
async def test_lease_is_dated_from_the_clock_not_from_t0():
    async with Rig() as rig:
        past = T0 - timedelta(days=7)
        rig.clock.set(T0)
        res = await rig.cycle.run(past)  # `once --at` a week ago
        assert res.level == "mpc"
        until = (await rig.lease())[1]
        assert until > T0.timestamp() and until == res.values["valid_until_epoch_s"]


@pytest.mark.asyncio
async def test_twincat_lreal_map_at_ns4_with_a_supervisor_enable_point():
    pm = load_point_map(ROOT / "config/points/plc-twincat-lreal.example.yaml").without_security()
    async with Rig(pm) as rig:
        assert rig.plc.namespace_index == 4
        res = await rig.run(T0)
        assert res.level == "mpc" and res.writes_ok, res.reason
        assert rig.plc.last_written["p_sh_kw"].Value.VariantType.name == "Double"
        assert rig.plc.values["supervisor_enable"] is True  # with the lease
        rig.plc.refuse("p_dhw_kw", "BadOutOfRange")
        hb = await rig.plc.get("heartbeat")
        res = await rig.run(T0 + STEP)
        assert res.level == "release" and await rig.plc.get("heartbeat") == hb
        assert rig.plc.values["supervisor_enable"] is False  # released at once
        rig.plc.accept()
        assert (await rig.run(T0 + 2 * STEP)).level == "mpc"
        assert rig.plc.values["supervisor_enable"] is True
