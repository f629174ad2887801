"""The FieldDevice port's contract (``prosumer_daemon.ports``), written once and run against every
implementation:

* ``opcua``    OpcUaDevice against a real asyncua server (SimOpcUaServer) on 127.0.0.1,
* ``modbus``   ModbusDevice against a real pymodbus server (SimModbusServer) on 127.0.0.1,
* ``memory-plc`` / ``memory-inverter``  the in-process MemoryDevice of the virtual testbed on the
  same two example point maps (``config/points/*.example.yaml``).

Contract: ``connected`` is False before ``connect`` and after ``close``; a write answers one
``PointStatus`` per requested point, in the request's order; every writable point reads back
what was written (float32 for REAL); a value out of range, not finite or not a bool, a read-only
point and an unknown point are refused for that point only, with an error naming it, and never
written (no clamping) while the rest of the batch is written (no rollback); a read of an
unknown point gives a not-ok status naming it (no exception); a reconnect reads what the device
holds; read and write connect on demand; ``verified`` judges the points written (a refused one
was not); a BOOL point reads as a bool; an empty write is neither ok nor verified.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass

import pytest
import pytest_asyncio

from adapters.errors import DeviceUnavailable
from adapters.modbus.device import ModbusDevice
from adapters.opcua.device import OpcUaDevice
from adapters.points import Point, PointMap, from_raw, to_raw
from adapters.sim.memory_device import MemoryDevice
from adapters.sim.plc_servers import SimModbusServer, SimOpcUaServer
from prosumer_daemon.ports import FieldDevice, WriteResult
from tests.support.sims import modbus_map, opcua_map

REAL_ADAPTERS = ("opcua", "modbus")
MEMORY = ("memory-plc", "memory-inverter")
KINDS = (*REAL_ADAPTERS, *MEMORY)
IMPLEMENTATIONS = (*REAL_ADAPTERS, *MEMORY)
UNKNOWN = "no_such_point"

pytestmark = pytest.mark.asyncio


@dataclass
class Rig:
    kind: str
    device: FieldDevice
    map: PointMap

    @property
    def writable(self) -> dict[str, Point]:
        return {n: p for n, p in self.map.points.items() if p.writable}

    @property
    def read_only(self) -> dict[str, Point]:
        return {n: p for n, p in self.map.points.items() if not p.writable}


@contextlib.asynccontextmanager
async def open_rig(kind: str) -> AsyncIterator[Rig]:
    """A fresh, not yet connected device of ``kind`` (its server started and, after, stopped)."""
    async with contextlib.AsyncExitStack() as stack:
        if kind in REAL_ADAPTERS:
            sim_class, device_class = {"opcua": (SimOpcUaServer, OpcUaDevice),
                                       "modbus": (SimModbusServer, ModbusDevice)}[kind]
            sim = await stack.enter_async_context(
                sim_class(opcua_map() if kind == "opcua" else modbus_map()))
            pmap = sim.point_map  # the map pointed at the sim's port on 127.0.0.1
            device = device_class(pmap)
        else:
            pmap = opcua_map() if kind == "memory-plc" else modbus_map()
            device = MemoryDevice(pmap)
        stack.push_async_callback(device.close)  # closed before the server stops
        yield Rig(kind, device, pmap)


@pytest_asyncio.fixture(params=IMPLEMENTATIONS)
async def rig(request) -> AsyncIterator[Rig]:
    async with open_rig(request.param) as r:
        yield r


# --- values -------------------------------------------------------------------------------------


def sample(point: Point, variant: int = 0) -> float | bool | int:
    """An in-range value the point can carry (two variants that differ from each other and from
    the devices' initial zero); integers are exact multiples of the scale."""
    if point.type == "BOOL":
        return variant == 0
    lo = 0.0 if point.min is None else point.min
    hi = 100.0 if point.max is None else point.max
    target = lo + (0.37 if variant == 0 else 0.71) * (hi - lo)
    if point.is_integer:
        return from_raw(point, to_raw(point, target))
    return target  # REAL: not exactly a float32, so the read-back compares as float32


def same(point: Point, written, read) -> bool:
    if read is None:
        return False
    if point.type == "BOOL":
        return bool(read) is bool(written)
    if point.type == "REAL":
        return read == pytest.approx(written, rel=1e-6, abs=1e-6)
    return read == pytest.approx(written, rel=1e-12, abs=1e-9)


def out_of_range(point: Point, above: bool) -> float:
    if above:
        return point.max + max(1.0, abs(point.max))
    return point.min - max(1.0, abs(point.min))


def by_point(result: WriteResult) -> dict:
    return {s.point: s for s in result.statuses}


async def held(rig: Rig, names) -> dict:
    """What the device holds, read through the port (every status ok)."""
    got = await rig.device.read(list(names))
    assert all(s.ok for s in got.values()), got
    return {n: s.value for n, s in got.items()}


# --- the contract ---------------------------------------------------------------------------------


async def test_is_a_field_device_named_by_its_map(rig):
    assert isinstance(rig.device, FieldDevice)
    assert rig.device.name == rig.map.device.name


async def test_connected_only_between_connect_and_close(rig):
    dev = rig.device
    assert dev.connected is False
    await dev.connect()
    assert dev.connected is True
    await dev.connect()  # on an open connection: still connected
    assert dev.connected is True
    await dev.close()
    assert dev.connected is False
    await dev.close()  # idempotent
    assert dev.connected is False


async def test_every_writable_point_reads_back_what_was_written(rig):
    await rig.device.connect()
    for variant in (0, 1):
        values = {n: sample(p, variant) for n, p in rig.writable.items()}
        result = await rig.device.write(values)
        assert result.ok and result.verified, result
        assert [s.point for s in result.statuses] == list(values)
        for n, s in by_point(result).items():
            assert s.ok and not s.error and same(rig.map.points[n], values[n], s.value), s
        back = await held(rig, values)
        for n, v in values.items():
            assert same(rig.map.points[n], v, back[n]), (n, v, back[n])


async def test_a_reconnect_reads_what_the_device_holds(rig):
    await rig.device.connect()
    values = {n: sample(p) for n, p in rig.writable.items()}
    assert (await rig.device.write(values)).ok
    await rig.device.close()
    await rig.device.connect()
    back = await held(rig, values)
    assert all(same(rig.map.points[n], v, back[n]) for n, v in values.items()), back


async def test_out_of_range_refused_for_that_point_only_the_rest_written(rig):
    await rig.device.connect()
    bounded = [n for n, p in rig.writable.items()
               if p.type != "BOOL" and p.min is not None and p.max is not None]
    assert bounded
    await rig.device.write({n: sample(p, 0) for n, p in rig.writable.items()})
    for k, culprit in enumerate(bounded):
        before = (await held(rig, [culprit]))[culprit]
        values = {n: sample(p, (k + 1) % 2) for n, p in rig.writable.items()}
        values[culprit] = out_of_range(rig.map.points[culprit], above=k % 2 == 0)
        result = await rig.device.write(values)
        assert not result.ok
        assert [s.point for s in result.statuses] == list(values)
        bad = by_point(result)[culprit]
        assert not bad.ok and culprit in bad.error and "out of range" in bad.error, bad
        others = [n for n in values if n != culprit]
        assert all(by_point(result)[n].ok for n in others), result  # no rollback
        back = await held(rig, values)
        assert back[culprit] == before  # refused: never written, not clamped
        for n in others:
            assert same(rig.map.points[n], values[n], back[n]), (n, values[n], back[n])


@pytest.mark.parametrize("bad", ["nan", "inf", "bool-not-a-bool", "number-is-a-bool"])
async def test_a_value_the_point_cannot_carry_is_refused(rig, bad):
    await rig.device.connect()
    numbers = [n for n, p in rig.writable.items() if p.type != "BOOL"]
    bools = [n for n, p in rig.writable.items() if p.type == "BOOL"]
    if bad.startswith("bool") and not bools:
        pytest.skip("no writable BOOL point in this map")
    culprit, value, why = {
        "nan": (numbers[0], math.nan, "finite"),
        "inf": (numbers[-1], -math.inf, "finite"),
        "bool-not-a-bool": (bools[0] if bools else "", 2, "not a bool"),
        "number-is-a-bool": (numbers[0], True, "finite"),
    }[bad]
    other = next(n for n in rig.writable if n != culprit)
    before = (await held(rig, [culprit]))[culprit]
    v_other = sample(rig.map.points[other])
    result = await rig.device.write({culprit: value, other: v_other})
    bad_status, ok_status = result.statuses
    assert bad_status.point == culprit and not bad_status.ok
    assert culprit in bad_status.error and why in bad_status.error, bad_status
    assert ok_status.point == other and ok_status.ok
    back = await held(rig, [culprit, other])
    assert back[culprit] == before and same(rig.map.points[other], v_other, back[other])


async def test_a_read_only_point_is_refused_the_rest_written(rig):
    await rig.device.connect()
    assert rig.read_only
    other, p_other = next(iter(rig.writable.items()))
    for k, (culprit, p) in enumerate(rig.read_only.items()):
        before = (await held(rig, [culprit]))[culprit]
        v_other = sample(p_other, k % 2)
        result = await rig.device.write({culprit: sample(p), other: v_other})
        bad, good = result.statuses
        assert bad.point == culprit and not bad.ok and not result.ok
        assert culprit in bad.error and "read-only" in bad.error, bad
        assert good.point == other and good.ok
        back = await held(rig, [culprit, other])
        assert back[culprit] == before and same(p_other, v_other, back[other])


async def test_an_unknown_point_is_refused_on_write_the_rest_written(rig):
    await rig.device.connect()
    other, p_other = next(iter(rig.writable.items()))
    result = await rig.device.write({UNKNOWN: 1.0, other: sample(p_other)})
    bad, good = result.statuses
    assert bad.point == UNKNOWN and not bad.ok and UNKNOWN in bad.error and "unknown" in bad.error
    assert good.point == other and good.ok and not result.ok
    assert same(p_other, sample(p_other), (await held(rig, [other]))[other])


async def test_an_unknown_point_reads_as_a_not_ok_status(rig):
    await rig.device.connect()
    known = next(iter(rig.map.points))
    got = await rig.device.read([UNKNOWN, known])
    assert set(got) == {UNKNOWN, known}
    assert not got[UNKNOWN].ok and got[UNKNOWN].value is None
    assert UNKNOWN in got[UNKNOWN].error and "unknown" in got[UNKNOWN].error
    assert got[known].ok
    only = await rig.device.read([UNKNOWN])  # nothing known to read: still a status, no error
    assert not only[UNKNOWN].ok


# --- details where an in-process device easily differs from the real adapters ------------------


@pytest.mark.parametrize("kind", KINDS)
async def test_verified_judges_the_written_points_only(kind):
    async with open_rig(kind) as rig:
        await rig.device.connect()
        values = {n: sample(p) for n, p in rig.writable.items()}
        culprit = next(n for n, p in rig.writable.items() if p.max is not None)
        values[culprit] = out_of_range(rig.map.points[culprit], above=True)
        result = await rig.device.write(values)
        assert not result.ok
        assert result.verified is True


@pytest.mark.parametrize("kind", KINDS)
async def test_read_and_write_connect_on_demand(kind):
    async with open_rig(kind) as rig:
        name, point = next(iter(rig.writable.items()))
        try:
            result = await rig.device.write({name: sample(point)})
        except DeviceUnavailable as err:
            pytest.fail(f"write before connect: {err}")
        assert result.ok and rig.device.connected
        await rig.device.close()
        assert (await rig.device.read([name]))[name].ok and rig.device.connected


@pytest.mark.parametrize("kind", KINDS)
async def test_a_bool_point_reads_as_a_bool(kind):
    async with open_rig(kind) as rig:
        await rig.device.connect()
        name = next(n for n, p in rig.writable.items() if p.type == "BOOL")
        assert (await rig.device.read([name]))[name].value is False
        assert (await rig.device.write({name: True})).statuses[0].value is True
        assert (await rig.device.read([name]))[name].value is True


@pytest.mark.parametrize("kind", KINDS)
async def test_an_empty_write_is_not_ok(kind):
    async with open_rig(kind) as rig:
        await rig.device.connect()
        result = await rig.device.write({})
        assert result.statuses == () and not result.verified and not result.ok
