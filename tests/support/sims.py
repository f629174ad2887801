"""Shared set-up of the tests against the sim servers: the example point maps (the OPC UA one
without security) and a sim server behind a FaultProxy with the real adapter pointed at it."""

from __future__ import annotations

import contextlib

from adapters.modbus.device import ModbusDevice
from adapters.opcua.device import OpcUaDevice
from adapters.points import load_point_map
from adapters.sim.fault_proxy import FaultProxy
from adapters.sim.plc_servers import SimModbusServer, SimOpcUaServer
from tests.support import ROOT


def opcua_map():
    pmap = load_point_map(ROOT / "config/points/plc-opcua.example.yaml")
    return pmap.without_security()


def modbus_map():
    return load_point_map(ROOT / "config/points/inverter-modbus.example.yaml")


@contextlib.asynccontextmanager
async def behind_proxy(protocol: str, **device):
    """``(sim, proxy, device)``: a sim server, a FaultProxy in front of it and the real adapter
    pointed at the proxy port (``device``: overrides of the map's device section)."""
    sim = SimModbusServer(modbus_map()) if protocol == "modbus" else SimOpcUaServer(opcua_map())
    async with sim:
        proxy = FaultProxy(sim.port)
        await proxy.start()
        if protocol == "modbus":
            dev = ModbusDevice(sim.point_map.with_device(port=proxy.port, **device))
        else:
            dev = OpcUaDevice(sim.map.with_device(endpoint=f"opc.tcp://127.0.0.1:{proxy.port}/",
                                                  **device))
        try:
            yield sim, proxy, dev
        finally:
            with contextlib.suppress(Exception):
                await dev.close()
            await proxy.stop()


async def sim_value(sim, name: str):
    got = sim.get(name)
    if hasattr(got, "__await__"):
        got = await got
    return got
