"""ModbusDevice against a real pymodbus server on 127.0.0.1 (adapters.sim.SimModbusServer)."""

import time
from pathlib import Path

import pytest

from adapters.errors import DeviceTimeout, DeviceUnavailable
from adapters.modbus.codec import decode, encode
from adapters.modbus.device import ModbusDevice
from adapters.points import parse_point_map
from adapters.sim.plc_servers import SimModbusServer

ROOT = Path(__file__).resolve().parents[2]


SETPOINTS = {"p_bat_kw": 3.5, "p_ev_kw": -6.78, "p_pv_limit_kw": 4.2, "heartbeat": 7,
             "valid_until_epoch_s": 1_767_225_600}


@pytest.mark.asyncio
async def test_writes_land_scaled_with_one_fc16(modbus_map):
    async with SimModbusServer(modbus_map) as sim:
        dev = ModbusDevice(sim.point_map)
        result = await dev.write(SETPOINTS)
        assert result.ok and result.verified, result
        regs = sim.registers
        # p_bat_kw: DINT, scale -0.001 → raw -3500 W, big word order
        assert regs[100:102] == [0xFFFF, (-3500) & 0xFFFF]
        assert regs[102] == (-678) & 0xFFFF  # INT, 0.01 kW
        assert regs[103] == 420  # UINT, 0.01 kW
        assert regs[104] == 7
        assert regs[105:107] == [1_767_225_600 >> 16, 1_767_225_600 & 0xFFFF]
        assert sim.get("p_ev_kw") == pytest.approx(-6.78)
        assert sim.fc16 == [(100, 7)]  # contiguous block → one FC16
        got = await dev.read(["p_bat_kw", "valid_until_epoch_s"])
        assert got["p_bat_kw"].value == pytest.approx(3.5)
        assert got["valid_until_epoch_s"].value == 1_767_225_600
        await dev.close()


@pytest.mark.asyncio
async def test_word_order_both_ways(modbus_map):
    async with SimModbusServer(modbus_map) as sim:
        sim.set("soc_bat_pct", 55.5)  # REAL, little word order
        big = modbus_map.points["p_bat_kw"]
        little = big.model_copy(update={"word_order": "little"})
        assert encode(little, 3.5) == encode(big, 3.5)[::-1]
        f32 = sim.map.points["soc_bat_pct"]
        be = f32.model_copy(update={"word_order": "big"})
        assert sim.registers[200:202] == encode(be, 55.5)[::-1]
        assert decode(be, sim.registers[200:202]) != pytest.approx(55.5)
        dev = ModbusDevice(sim.point_map)
        got = await dev.read(["soc_bat_pct", "nope"])
        assert got["soc_bat_pct"].ok and got["soc_bat_pct"].value == pytest.approx(55.5)
        assert not got["nope"].ok
        await dev.close()


@pytest.mark.asyncio
async def test_read_back_mismatch_detected(modbus_map):
    async with SimModbusServer(modbus_map) as sim:
        sim.override("p_ev_kw", 1.0)  # the charger's own logic keeps 1 kW
        dev = ModbusDevice(sim.point_map)
        result = await dev.write(SETPOINTS)
        assert not result.verified and not result.ok
        by = {s.point: s for s in result.statuses}
        assert not by["p_ev_kw"].ok and "mismatch" in by["p_ev_kw"].error
        assert by["p_ev_kw"].value == pytest.approx(1.0)
        assert by["p_bat_kw"].ok
        await dev.close()


@pytest.mark.asyncio
async def test_out_of_range_refused_per_point(modbus_map):
    async with SimModbusServer(modbus_map) as sim:
        dev = ModbusDevice(sim.point_map)
        result = await dev.write({"p_bat_kw": 9.0, "p_ev_kw": 2.0, "soc_bat_pct": 5.0,
                                  "p_pv_limit_kw": float("nan")})
        by = {s.point: s for s in result.statuses}
        assert "out of range [-5.0, 5.0]" in by["p_bat_kw"].error
        assert "read-only" in by["soc_bat_pct"].error
        assert "finite" in by["p_pv_limit_kw"].error
        assert by["p_ev_kw"].ok and sim.get("p_ev_kw") == pytest.approx(2.0)
        assert sim.get("p_bat_kw") == 0.0  # refused: not written, not clamped
        assert not result.ok
        await dev.close()


@pytest.mark.asyncio
async def test_block_writes_split_at_123_registers():
    data = {"device": {"name": "big", "protocol": "modbus", "host": "127.0.0.1", "port": 1},
            "points": {f"r{i}": {"address": i, "type": "UINT", "writable": True}
                       for i in range(130)}}
    data["points"]["f"] = {"address": 130, "type": "REAL", "writable": True}
    pmap = parse_point_map(data)
    async with SimModbusServer(pmap) as sim:
        dev = ModbusDevice(sim.point_map)
        values = {f"r{i}": i + 1 for i in range(130)} | {"f": 1.5}
        result = await dev.write(values)
        assert result.ok
        assert sim.fc16 == [(0, 123), (123, 9)]
        assert sim.registers[:130] == list(range(1, 131))
        await dev.close()


@pytest.mark.asyncio
async def test_killed_server_fails_typed_then_reconnects(modbus_map):
    async with SimModbusServer(modbus_map) as sim:
        dev = ModbusDevice(sim.point_map)
        assert (await dev.write({"heartbeat": 1})).ok
        await sim.kill()
        with pytest.raises(DeviceUnavailable):
            await dev.write({"heartbeat": 2})
        assert not dev.connected
        await sim.restart()
        result = await dev.write({"heartbeat": 3})
        assert result.ok and sim.get("heartbeat") == 3
        await dev.close()


@pytest.mark.asyncio
async def test_frozen_server_detected_quickly(modbus_map):
    async with SimModbusServer(modbus_map) as sim:
        pmap = sim.point_map.with_device(timeout_s=0.5, retries=1)
        dev = ModbusDevice(pmap)
        assert (await dev.write({"heartbeat": 1})).ok
        sim.freeze()
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout):
            await dev.write({"heartbeat": 2})
        assert time.monotonic() - t0 < 2.0
        sim.thaw()
        result = await dev.write({"heartbeat": 3})
        assert result.ok and sim.get("heartbeat") == 3
        await dev.close()
