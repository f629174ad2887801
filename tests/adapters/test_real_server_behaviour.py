"""The adapters against servers that behave as real ones do: per-node write status with no
rollback, type and writability checks, a PLC whose program differs from the map, gateways that
answer only their unit id, devices that restart between two calls."""

from __future__ import annotations

import pytest
from asyncua import Client, ua

from adapters.errors import DeviceTimeout, MapMismatch, WrongUnitId
from adapters.modbus.device import ModbusDevice
from adapters.opcua.device import OpcUaDevice
from adapters.sim.plc_servers import SimModbusServer, SimOpcUaServer

SETPOINTS = {"phi_sh_272_kw": 1.1, "phi_sh_273_kw": 0.3, "phi_sh_274_kw": 0.0, "p_sh_kw": 0.35,
             "dhw_on": True, "p_dhw_kw": 1.2}


def _plain(pmap):
    return pmap.without_security()


# --- the strict OPC UA server itself (an independent client: asyncua's own) -----------------


@pytest.mark.asyncio
async def test_sim_plc_applies_each_node_on_its_own_with_its_status(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map), other_namespaces=("urn:a", "urn:b")) as sim:
        assert sim.namespace_index == 4  # where a TwinCAT PLC has it
        async with Client(sim.endpoint) as client:
            ns = sim.namespace_index

            def node(s):
                return ua.NodeId.from_string(f"ns={ns};s={s}")

            ids = [node("MAIN.stSupervisor.fPSh"),       # REAL: a Double is refused
                   node("MAIN.stSupervisor.fPDhw"),      # REAL: a Float is fine
                   node("MAIN.stSupervisor.fMisspelt"),  # no such node
                   node("MAIN.stStatus.fTDhw"),          # read-only
                   node("MAIN.stSupervisor.nHeartbeat")]
            dvs = [ua.DataValue(ua.Variant(0.7, ua.VariantType.Double)),
                   ua.DataValue(ua.Variant(0.9, ua.VariantType.Float)),
                   ua.DataValue(ua.Variant(1.0, ua.VariantType.Float)),
                   ua.DataValue(ua.Variant(60.0, ua.VariantType.Float)),
                   ua.DataValue(ua.Variant(7, ua.VariantType.UInt32))]
            codes = await client.uaclient.write_attributes(ids, dvs, ua.AttributeIds.Value)
    assert [c.name for c in codes] == ["BadTypeMismatch", "Good", "BadNodeIdUnknown",
                                       "BadNotWritable", "Good"]
    # no rollback: the good nodes of the same Write are applied
    assert sim.values["p_dhw_kw"] == pytest.approx(0.9) and sim.values["heartbeat"] == 7
    assert sim.values["p_sh_kw"] == 0.0 and sim.values["t_dhw_c"] == 0.0


@pytest.mark.asyncio
async def test_refused_node_is_reported_per_point_and_the_rest_applied(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map), plc_limits={"p_dhw_kw": (0.0, 1.0)}) as sim:
        dev = OpcUaDevice(sim.point_map)
        result = await dev.write(SETPOINTS)  # 1.2 kW is inside the map, outside the PLC's range
        by = {s.point: s for s in result.statuses}
        assert not result.ok
        assert not by["p_dhw_kw"].ok and "BadOutOfRange" in by["p_dhw_kw"].error
        assert by["p_dhw_kw"].value is None  # refused: nothing was read back
        assert all(by[n].ok for n in SETPOINTS if n != "p_dhw_kw")
        assert sim.values["p_sh_kw"] == pytest.approx(0.35)
        await dev.close()


# --- map verification at connect ---------------------------------------------------------------


@pytest.mark.asyncio
async def test_lreal_on_the_plc_and_real_in_the_map_refuses_the_device(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map), plc_types={"p_sh_kw": "LREAL"}) as sim:
        dev = OpcUaDevice(sim.point_map)
        with pytest.raises(MapMismatch) as err:
            await dev.connect()
        assert ("p_sh_kw: PLC node MAIN.stSupervisor.fPSh is Double (LREAL), map says REAL"
                in err.value.problems)
        assert len(err.value.problems) == 1 and not dev.connected
        assert sim.values["heartbeat"] == 0  # nothing was written
        # the same map with the PLC's type is accepted, and LREAL is written as Double
        fixed = sim.point_map.model_copy(update={"points": {
            **sim.map.points, "p_sh_kw": sim.map.points["p_sh_kw"].model_copy(
                update={"type": "LREAL"})}})
        dev = OpcUaDevice(fixed)
        result = await dev.write({"p_sh_kw": 0.35})
        assert result.ok and sim.last_written["p_sh_kw"].Value.VariantType == ua.VariantType.Double
        await dev.close()


@pytest.mark.asyncio
async def test_missing_and_read_only_nodes_named_one_line_each(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map), missing=("p_dhw_kw",),
                              read_only=("dhw_on",)) as sim:
        dev = OpcUaDevice(sim.point_map)
        with pytest.raises(MapMismatch) as err:
            await dev.connect()
        problems = err.value.problems
        assert len(problems) == 2
        assert any(p.startswith("p_dhw_kw: PLC node MAIN.stSupervisor.fPDhw does not exist")
                   for p in problems)
        assert any(p.startswith("dhw_on: PLC node MAIN.stSupervisor.bDhwOn is read-only")
                   for p in problems)
        rows = {r.point: r for r in await dev.inspect()}  # the check table: every point
        assert rows["p_sh_kw"].ok and not rows["p_dhw_kw"].ok and rows["dhw_on"].type == "BOOL"
        await dev.close()


@pytest.mark.asyncio
async def test_plc_restart_between_two_cycles_costs_no_call(opcua_map):
    async with SimOpcUaServer(_plain(opcua_map)) as sim:
        dev = OpcUaDevice(sim.point_map.with_device(timeout_s=1.0))
        assert (await dev.write({"heartbeat": 1})).ok
        await sim.reboot()  # sessions gone, the client still holds its old one
        await dev.connect()  # liveness check fails, a new session is opened at once
        assert (await dev.write({"heartbeat": 2})).ok and sim.values["heartbeat"] == 2
        await dev.close()


# --- Modbus: unit ids, exception responses -----------------------------------------------------


@pytest.mark.asyncio
@pytest.mark.parametrize("gateway", [True, False])
async def test_wrong_unit_id_is_not_a_frozen_device(modbus_map, gateway):
    async with SimModbusServer(modbus_map, gateway=gateway) as sim:
        dev = ModbusDevice(sim.point_map.with_device(unit_id=3, timeout_s=0.5, retries=0))
        with pytest.raises(WrongUnitId) as err:
            await dev.connect()
        text = str(err.value)
        assert "unit id 3" in text and "check device.unit_id" in text
        assert ("0x0B" in text) if gateway else ("unit id 1 does" in text)
        await dev.close()


@pytest.mark.asyncio
async def test_frozen_device_is_a_timeout_not_a_wrong_unit_id(modbus_map):
    async with SimModbusServer(modbus_map, gateway=False) as sim:
        sim.freeze()
        dev = ModbusDevice(sim.point_map.with_device(timeout_s=0.5, retries=0))
        with pytest.raises(DeviceTimeout) as err:
            await dev.connect()
        assert not isinstance(err.value, WrongUnitId)
        sim.thaw()
        await dev.close()


@pytest.mark.asyncio
async def test_unreadable_register_names_the_point(modbus_map):
    async with SimModbusServer(modbus_map, missing=(203,)) as sim:
        dev = ModbusDevice(sim.point_map)
        with pytest.raises(MapMismatch) as err:
            await dev.connect()
        assert err.value.problems == (
            "ev_plugged: registers 203+1 not readable on unit 1: exception 0x02 "
            "(illegal data address)",)
        await dev.close()


@pytest.mark.asyncio
async def test_refused_block_refuses_its_points_only(modbus_map):
    pm = modbus_map
    async with SimModbusServer(pm) as sim:
        dev = ModbusDevice(sim.point_map)
        sim.refuse("p_ev_kw", 0x03)
        result = await dev.write({"p_bat_kw": 2.0, "p_ev_kw": 3.0, "p_pv_limit_kw": 10.0})
        by = {s.point: s for s in result.statuses}
        # one FC16 carries the three (contiguous): the device refuses the whole request
        assert not result.ok and all(not s.ok for s in result.statuses)
        assert "exception 0x03 (illegal data value)" in by["p_ev_kw"].error
        assert sim.get("p_bat_kw") == 0.0
        sim.accept()
        assert (await dev.write({"p_bat_kw": 2.0})).ok and sim.get("p_bat_kw") == 2.0
        await dev.close()


@pytest.mark.asyncio
async def test_modbus_device_restart_between_two_calls(modbus_map):
    async with SimModbusServer(modbus_map) as sim:
        dev = ModbusDevice(sim.point_map)
        assert (await dev.write({"heartbeat": 1})).ok
        await sim.reboot()
        await dev.connect()
        assert (await dev.write({"heartbeat": 2})).ok and sim.get("heartbeat") == 2
        await dev.close()


# --- the shipped examples ------------------------------------------------------------------------


@pytest.mark.asyncio
async def test_lab_example_without_security_connects_anonymously():
    from pathlib import Path

    from adapters.points import load_point_map

    pm = load_point_map(Path(__file__).resolve().parents[2]
                        / "config/points/plc-opcua-lab.example.yaml")
    assert pm.device.security.policy == "None"
    async with SimOpcUaServer(pm) as sim:
        dev = OpcUaDevice(sim.point_map, env={})  # no credentials anywhere
        result = await dev.write({"p_sh_kw": 0.5, "heartbeat": 3})
        assert result.ok and sim.values["heartbeat"] == 3
        await dev.close()


def test_policy_none_refuses_settings_it_would_ignore(tmp_path):
    from pathlib import Path

    from adapters.points import load_point_map
    from prosumer_daemon.errors import ConfigError

    src = (Path(__file__).resolve().parents[2] / "config/points/plc-opcua.example.yaml")
    text = src.read_text().replace("policy: Basic256Sha256", 'policy: "None"', 1)
    bad = tmp_path / "plc.yaml"
    bad.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_point_map(bad)
    msg = str(err.value)
    assert "device.security (line" in msg
    assert "policy None (no security, lab only) would ignore" in msg
    assert "certificate" in msg and "mode" in msg
