"""``ModbusDevice``: a FieldDevice over Modbus TCP (pymodbus 3.16 ``AsyncModbusTcpClient``).

Touches one TCP connection to a battery / EV charger / PV inverter, addressed by a point map
(``adapters.points``). Writes: values are range-checked per point (no clamping: the guard clamps),
encoded (scaled integers or float32/64 with word order), merged into contiguous blocks and sent as
one FC16 per block (≤ 123 registers); then every written block is read back with FC3 and compared
register by register. Writes are idempotent: a retry re-sends the same block.

A frozen server is detected after ``timeout_s · (retries + 1)``; a reset connection at once (the
request in flight is failed on disconnect). Any connection-level failure closes the client and
raises ``DeviceUnavailable``/``DeviceTimeout``; the next call reconnects. pymodbus' own
reconnect loop is disabled (``reconnect_delay=0``) so that state is ours.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Mapping, Sequence

from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException

from adapters.errors import DeviceError, DeviceTimeout, DeviceUnavailable
from adapters.modbus.codec import (
    MAX_READ_REGISTERS,
    MAX_WRITE_REGISTERS,
    decode,
    encode,
    plan_blocks,
)
from adapters.points import PointMap, split_refused
from prosumer_daemon.ports import PointStatus, WriteResult

log = logging.getLogger(__name__)


def _fail_pending_on_disconnect(client: AsyncModbusTcpClient) -> None:
    """Make a lost connection fail the request in flight at once.

    pymodbus 3.16 leaves the pending response future alone when the peer resets the connection,
    so the request would wait out ``timeout · (retries + 1)``; this fails it with
    ``ConnectionException``.
    """
    ctx = client.ctx
    on_disconnected = ctx.callback_disconnected

    def failing(exc: Exception | None) -> None:
        on_disconnected(exc)
        pending = ctx.response_future
        if not pending.done():
            pending.set_exception(ConnectionException(f"connection lost: {exc!r}"))
            pending.exception()  # retrieved: no "never retrieved" warning when nobody waits

    ctx.callback_disconnected = failing


WRITE_LOG_KEEP = 256  # FC16 requests kept in ModbusDevice.write_log


class ModbusDevice:
    """FieldDevice for one Modbus TCP server (one unit id)."""

    def __init__(self, point_map: PointMap):
        if point_map.device.protocol != "modbus":
            raise ValueError(f"{point_map.source}: not a modbus point map")
        self.map = point_map
        self.name = point_map.device.name
        self._client: AsyncModbusTcpClient | None = None
        self._lock = asyncio.Lock()
        self._lost_logged = False
        #: the last FC16 requests sent as (address, count), for tests and diagnostics; bounded,
        #: the daemon writes every cycle for months
        self.write_log: deque[tuple[int, int]] = deque(maxlen=WRITE_LOG_KEEP)

    @property
    def connected(self) -> bool:
        return self._client is not None and self._client.connected

    # --- connection ---------------------------------------------------------------------------

    async def connect(self) -> None:
        """Open the connection (idempotent); ``DeviceUnavailable`` if it cannot."""
        if self.connected:
            return
        await self._drop()
        dev = self.map.device
        client = AsyncModbusTcpClient(dev.host, port=dev.port, timeout=dev.timeout_s,
                                      retries=dev.retries, reconnect_delay=0,
                                      name=f"modbus:{self.name}")
        try:
            ok = await asyncio.wait_for(client.connect(), dev.connect_timeout_s)
        except (TimeoutError, OSError, ModbusException) as err:
            client.close()
            raise self._lost(f"cannot connect to {dev.host}:{dev.port}: {err!r}") from err
        if not ok:
            client.close()
            raise self._lost(f"cannot connect to {dev.host}:{dev.port}")
        client.set_max_no_responses(1)
        _fail_pending_on_disconnect(client)
        self._client = client
        if self._lost_logged:
            log.info("modbus device %s: connection recovered", self.name)
            self._lost_logged = False

    async def close(self) -> None:
        await self._drop()

    async def _drop(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def _lost(self, message: str, timeout: bool = False) -> DeviceUnavailable:
        if not self._lost_logged:
            log.warning("modbus device %s: %s", self.name, message)
            self._lost_logged = True
        cls = DeviceTimeout if timeout else DeviceUnavailable
        return cls(f"{self.name}: {message}", self.name)

    async def _call(self, what: str, coro_fn):
        """Run one request; translate library errors, drop the connection on any failure."""
        dev = self.map.device
        budget = dev.timeout_s * (dev.retries + 1) + 0.5
        try:
            response = await asyncio.wait_for(coro_fn(self._client), budget)
        except (TimeoutError, ModbusIOException) as err:
            await self._drop()
            raise self._lost(f"{what}: no answer within {dev.timeout_s} s: {err}", True) from err
        except (ConnectionException, OSError) as err:
            await self._drop()
            raise self._lost(f"{what}: connection lost: {err}") from err
        except ModbusException as err:
            await self._drop()
            raise DeviceError(f"{self.name}: {what}: {err}", self.name) from err
        if response.isError():
            raise DeviceError(f"{self.name}: {what}: exception response {response}", self.name)
        return response

    # --- read / write ------------------------------------------------------------------------

    async def _read_blocks(self, items: list[tuple[int, int]]) -> dict[int, int]:
        """Read registers covering (address, count) items; returns address → register."""
        unit = self.map.device.unit_id
        regs: dict[int, int] = {}
        for start, block in plan_blocks([(a, [0] * n) for a, n in items], MAX_READ_REGISTERS):
            resp = await self._call(
                f"FC3 read {start}+{len(block)}",
                lambda c, s=start, n=len(block): c.read_holding_registers(s, count=n,
                                                                          device_id=unit))
            regs.update(zip(range(start, start + len(block)), resp.registers, strict=False))
        return regs

    async def read(self, points: Sequence[str]) -> dict[str, PointStatus]:
        """Read points (FC3, contiguous blocks); unknown names get a failed status."""
        async with self._lock:
            await self.connect()
            known = [n for n in points if n in self.map.points]
            pts = self.map.points
            regs = await self._read_blocks([(pts[n].address, pts[n].n_registers) for n in known])
            out = {n: PointStatus(n, False, error=f"{n}: unknown point") for n in points}
            for n in known:
                p = pts[n]
                value = decode(p, [regs[a] for a in range(p.address, p.address + p.n_registers)])
                out[n] = PointStatus(n, True, value)
            return out

    async def write(self, values: Mapping[str, float | bool | int]) -> WriteResult:
        """Write valid values in FC16 blocks, read back with FC3 and compare registers."""
        t0 = time.monotonic()
        async with self._lock:
            statuses, encoded = split_refused(self.map, values, encode)
            if not encoded:
                return WriteResult(tuple(statuses.values()), False, time.monotonic() - t0)
            await self.connect()
            pts = self.map.points
            unit = self.map.device.unit_id
            items = [(pts[n].address, regs) for n, regs in encoded.items()]
            for start, block in plan_blocks(items, MAX_WRITE_REGISTERS):
                self.write_log.append((start, len(block)))
                await self._call(f"FC16 write {start}+{len(block)}",
                                 lambda c, s=start, b=block: c.write_registers(s, b,
                                                                               device_id=unit))
            back = await self._read_blocks([(pts[n].address, pts[n].n_registers) for n in encoded])
            verified = True
            for name, regs in encoded.items():
                p = pts[name]
                got = [back[a] for a in range(p.address, p.address + p.n_registers)]
                value = decode(p, got)
                if got == regs:
                    statuses[name] = PointStatus(name, True, value)
                else:
                    verified = False
                    statuses[name] = PointStatus(
                        name, False, value,
                        f"{name}: read-back mismatch: wrote {values[name]!r}, read {value!r}")
            ordered = tuple(statuses[n] for n in values)
            return WriteResult(ordered, verified, time.monotonic() - t0)
