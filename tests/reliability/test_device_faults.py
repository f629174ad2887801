"""One test per network fault class, real adapters against the sim servers through a FaultProxy
(127.0.0.1 only): latency below / above the device timeout, blackhole, reset, refuse — and each
time the adapter recovers once the proxy is back to ``pass``."""

from __future__ import annotations

import asyncio
import time

import pytest

from adapters.errors import DeviceTimeout, DeviceUnavailable
from adapters.sim.fault_proxy import FaultProxy
from tests.support.sims import behind_proxy, sim_value

pytestmark = pytest.mark.slow  # real servers behind a FaultProxy: each test waits out timeouts

PROTOCOLS = pytest.mark.parametrize("protocol", ["modbus", "opcua"])
SLACK_S = 0.75  # scheduling slack on top of the adapters' own budget


async def _recovers(sim, proxy, dev, value: int) -> None:
    await proxy.set_mode("pass")
    result = await dev.write({"heartbeat": value})
    assert result.ok and result.verified, result
    assert await sim_value(sim, "heartbeat") == value


@PROTOCOLS
@pytest.mark.asyncio
async def test_latency_below_timeout_works(protocol):
    async with behind_proxy(protocol, timeout_s=1.0, retries=0) as (sim, proxy, dev):
        await proxy.set_mode("latency", latency_ms=150)  # round trip +0.3 s < 1 s
        t = time.monotonic()
        result = await dev.write({"heartbeat": 5})
        took = time.monotonic() - t
        assert result.ok and result.verified, result
        assert await sim_value(sim, "heartbeat") == 5
        assert took >= 0.3  # the latency really applied (connect + write + read back)


@PROTOCOLS
@pytest.mark.asyncio
async def test_latency_above_timeout_times_out_within_budget(protocol):
    timeout_s, retries = 0.4, 1
    async with behind_proxy(protocol, timeout_s=timeout_s, retries=retries,
                            connect_timeout_s=1.0) as (sim, proxy, dev):
        assert (await dev.write({"heartbeat": 1})).ok
        await proxy.set_mode("latency", latency_ms=600)  # round trip 1.2 s > timeout
        t = time.monotonic()
        with pytest.raises(DeviceTimeout):
            await dev.write({"heartbeat": 2})
        took = time.monotonic() - t
        budget = timeout_s * (retries + 1) if protocol == "modbus" else timeout_s
        assert took < budget + SLACK_S, took
        assert not dev.connected
        await _recovers(sim, proxy, dev, 3)


@PROTOCOLS
@pytest.mark.asyncio
async def test_blackhole_times_out_quickly_then_recovers(protocol):
    async with behind_proxy(protocol, timeout_s=0.5, retries=1,
                            connect_timeout_s=1.0) as (sim, proxy, dev):
        assert (await dev.write({"heartbeat": 1})).ok
        await proxy.set_mode("blackhole")
        t = time.monotonic()
        with pytest.raises(DeviceTimeout):
            await dev.write({"heartbeat": 2})
        assert time.monotonic() - t < 1.0 + SLACK_S
        assert not dev.connected
        assert await sim_value(sim, "heartbeat") == 1  # nothing got through
        # still blackholed: a new connection is accepted but never answered → timeout again
        with pytest.raises(DeviceUnavailable):
            await dev.write({"heartbeat": 2})
        await _recovers(sim, proxy, dev, 3)


@PROTOCOLS
@pytest.mark.asyncio
async def test_reset_is_unavailable_not_timeout_then_reconnects(protocol):
    async with behind_proxy(protocol, timeout_s=2.0, connect_timeout_s=2.0) as (sim, proxy, dev):
        assert (await dev.write({"heartbeat": 1})).ok
        n = proxy.connections
        await proxy.set_mode("reset")  # RSTs the open (idle) connection
        await asyncio.sleep(0.1)  # the client sees it (for a reset mid-request see below)
        t = time.monotonic()
        with pytest.raises(DeviceUnavailable) as err:
            await dev.write({"heartbeat": 2})
        assert not isinstance(err.value, DeviceTimeout), err.value
        assert time.monotonic() - t < 1.0  # an RST is seen at once, no timeout wait
        with pytest.raises(DeviceUnavailable) as err:  # new connections are reset too
            await dev.write({"heartbeat": 2})
        assert not isinstance(err.value, DeviceTimeout), err.value
        assert proxy.connections > n
        await _recovers(sim, proxy, dev, 3)  # the next call reconnects


@PROTOCOLS
@pytest.mark.asyncio
async def test_refuse_is_unavailable_quickly_then_reconnects(protocol):
    async with behind_proxy(protocol, timeout_s=2.0, connect_timeout_s=2.0) as (sim, proxy, dev):
        assert (await dev.write({"heartbeat": 1})).ok
        await proxy.set_mode("refuse")
        with pytest.raises(ConnectionRefusedError):
            await asyncio.open_connection("127.0.0.1", proxy.port)
        await asyncio.sleep(0.1)  # the client sees the reset of its session
        t = time.monotonic()
        for _ in range(2):  # the lost session, then connect refused
            with pytest.raises(DeviceUnavailable) as err:
                await dev.write({"heartbeat": 2})
            assert not isinstance(err.value, DeviceTimeout), err.value
        assert time.monotonic() - t < 1.5
        await _recovers(sim, proxy, dev, 3)  # listens again on the same port


@pytest.mark.asyncio
async def test_proxy_is_local_and_bounded():
    with pytest.raises(ValueError, match="local only"):
        FaultProxy(1, host="0.0.0.0")
    with pytest.raises(ValueError, match="unknown mode"):
        FaultProxy(1, mode="drop")
    with pytest.raises(ValueError, match="latency_ms"):
        FaultProxy(1, mode="latency", latency_ms=-1)
    async with behind_proxy("modbus") as (_, proxy, dev):
        proxy.max_connections = 1
        assert (await dev.write({"heartbeat": 1})).ok
        reader, writer = await asyncio.open_connection("127.0.0.1", proxy.port)
        with pytest.raises(ConnectionResetError):  # over the bound: reset on accept
            await asyncio.wait_for(reader.read(1), 2.0)
        writer.close()
        assert (await dev.write({"heartbeat": 2})).ok
        assert proxy.active == 1


@pytest.mark.parametrize("protocol", [
    "modbus", "opcua"])
@pytest.mark.asyncio
async def test_reset_mid_request_is_unavailable_at_once(protocol):
    async with behind_proxy(protocol, timeout_s=2.0, connect_timeout_s=2.0) as (sim, proxy, dev):
        assert (await dev.write({"heartbeat": 1})).ok
        await proxy.set_mode("latency", latency_ms=300)  # the request is in flight …

        async def reset_soon():
            await asyncio.sleep(0.1)
            await proxy.set_mode("reset")  # … when the RST arrives

        task = asyncio.ensure_future(reset_soon())
        t = time.monotonic()
        with pytest.raises(DeviceUnavailable) as err:
            await dev.write({"heartbeat": 2})
        took = time.monotonic() - t
        await task
        assert not isinstance(err.value, DeviceTimeout) and took < 1.0, (err.value, took)
        await _recovers(sim, proxy, dev, 3)
