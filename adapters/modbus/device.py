"""``ModbusDevice``: a FieldDevice over Modbus TCP (pymodbus 3.16 ``AsyncModbusTcpClient``).

Touches one TCP connection to a battery / EV charger / PV inverter, addressed by a point map
(``adapters.points``). Writes: values are range-checked per point (no clamping: the guard clamps),
encoded (scaled integers or float32/64 with word order), merged into contiguous blocks and sent as
one FC16 per block (≤ 123 registers); then every written block is read back with FC3 and compared
register by register. Writes are idempotent: a retry re-sends the same block.

Writes: an exception response to one block refuses every point of that block (with the
exception's name), the other blocks go on; nothing is clamped or retried into acceptance.

After every connect the map is verified (``MapMismatch``, one line per point): every mapped
register block must be readable from the configured unit id. A wrong unit id is told apart from
a frozen device (``WrongUnitId``): a gateway answers exception 0x0A/0x0B; a plain device stays
silent, and then other unit ids are probed on a fresh connection — if one answers, the device
is up and the unit id is wrong. ``connect()`` on an open connection reads one register first;
a connection that went stale (the device restarted) is reopened at once.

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

from adapters.errors import (
    DeviceError,
    DeviceTimeout,
    DeviceUnavailable,
    MapMismatch,
    WrongUnitId,
)
from adapters.modbus.codec import (
    MAX_READ_REGISTERS,
    MAX_WRITE_REGISTERS,
    decode,
    encode,
    plan_blocks,
)
from adapters.points import PointCheck, PointMap, split_refused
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
GATEWAY_CODES = {0x0A: "gateway path unavailable", 0x0B: "gateway target failed to respond"}
EXCEPTION_NAMES = {1: "illegal function", 2: "illegal data address", 3: "illegal data value",
                   4: "device failure", 5: "acknowledge", 6: "device busy", **GATEWAY_CODES}
PROBE_UNITS = (1, 0, 255)  # unit ids a TCP device commonly answers on


def _exception(response) -> str:
    code = getattr(response, "exception_code", None)
    return f"exception 0x{code:02X} ({EXCEPTION_NAMES.get(code, 'unknown')})" if code else \
        str(response)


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
        self.checks: list[PointCheck] = []  # the map check of the current connection
        #: the last FC16 requests sent as (address, count), for tests and diagnostics; bounded,
        #: the daemon writes every cycle for months
        self.write_log: deque[tuple[int, int]] = deque(maxlen=WRITE_LOG_KEEP)

    @property
    def connected(self) -> bool:
        return self._client is not None and self._client.connected

    # --- connection ---------------------------------------------------------------------------

    async def connect(self) -> None:
        """Open and verify the connection; on an open one, check it is alive first (one
        register) and reopen it once if it went stale. ``DeviceUnavailable`` if it cannot."""
        if self.connected:
            p = min(self.map.points.values(), key=lambda q: q.address)
            try:
                await self._call("liveness check", lambda c: c.read_holding_registers(
                    p.address, count=1, device_id=self.map.device.unit_id))
                return
            except DeviceTimeout:
                raise
            except DeviceUnavailable:  # stale connection: dropped by _call; open a new one
                pass
        await self._ensure()

    async def _open(self) -> None:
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

    async def _ensure(self) -> None:
        """Connect and verify the map unless connected (read/write use this)."""
        if self.connected:
            return
        await self._open()
        try:
            checks = await self._verify()
        except BaseException:
            await self._drop()
            raise
        self.checks = checks
        problems = tuple(f"{c.point}: {c.status}" for c in checks if not c.ok)
        if problems:
            await self._drop()
            raise MapMismatch(f"{self.name}: the point map does not match the device:\n  "
                              + "\n  ".join(problems), self.name, problems)
        if self._lost_logged:
            log.info("modbus device %s: connection recovered", self.name)
            self._lost_logged = False

    async def _verify(self) -> list[PointCheck]:
        """Read every mapped register block from the unit id; one row per point."""
        pts = self.map.points
        unit = self.map.device.unit_id
        rows: dict[str, PointCheck] = {}
        items = [(p.address, [0] * p.n_registers) for p in pts.values()]
        for start, block in plan_blocks(items, MAX_READ_REGISTERS):
            try:
                resp = await self._call(
                    f"FC3 read {start}+{len(block)}",
                    lambda c, s=start, n=len(block): c.read_holding_registers(
                        s, count=n, device_id=unit), errors=True)
            except DeviceTimeout as err:
                raise await self._silent_unit(err) from err
            inside = [n for n, p in pts.items() if start <= p.address < start + len(block)]
            code = getattr(resp, "exception_code", None) if resp.isError() else None
            if code in GATEWAY_CODES:
                raise WrongUnitId(f"{self.name}: unit id {unit} at {self.map.device.host}:"
                                  f"{self.map.device.port}: the gateway answers {_exception(resp)}"
                                  " — check device.unit_id", self.name)
            if resp.isError():
                for n in inside:  # find the culprit point by point
                    rows[n] = await self._verify_one(n, unit)
                continue
            regs = dict(zip(range(start, start + len(block)), resp.registers, strict=False))
            for n in inside:
                p = pts[n]
                value = decode(p, [regs[a] for a in range(p.address, p.address + p.n_registers)])
                rows[n] = self._row(n, value)
        return [rows[n] for n in pts]

    def _row(self, name: str, value, status: str = "ok") -> PointCheck:
        p = self.map.points[name]
        where = f"{p.address}+{p.n_registers}" + (f" {p.word_order}" if p.n_registers > 1
                                                  else "")
        return PointCheck(self.name, name, where, p.type, value, p.unit, status)

    async def _verify_one(self, name: str, unit: int) -> PointCheck:
        p = self.map.points[name]
        resp = await self._call(f"FC3 read {p.address}+{p.n_registers}",
                                lambda c: c.read_holding_registers(
                                    p.address, count=p.n_registers, device_id=unit), errors=True)
        if resp.isError():
            return self._row(name, None, f"registers {p.address}+{p.n_registers} not readable "
                             f"on unit {unit}: {_exception(resp)}")
        return self._row(name, decode(p, list(resp.registers)))

    async def _silent_unit(self, err: DeviceTimeout) -> DeviceError:
        """No answer from the unit id: probe other unit ids on a fresh connection. One answers:
        the device is up and the unit id is wrong; none: a frozen device (``err``)."""
        dev = self.map.device
        for unit in (u for u in PROBE_UNITS if u != dev.unit_id):
            client = AsyncModbusTcpClient(dev.host, port=dev.port,
                                          timeout=min(dev.timeout_s, 0.5), retries=0,
                                          reconnect_delay=0, name=f"modbus:{self.name}:probe")
            try:
                if not await asyncio.wait_for(client.connect(), dev.connect_timeout_s):
                    return err
                first = min(self.map.points.values(), key=lambda q: q.address)
                resp = await asyncio.wait_for(client.read_holding_registers(
                    first.address, count=1, device_id=unit), min(dev.timeout_s, 0.5) + 0.5)
            except (TimeoutError, OSError, ModbusException):
                continue
            finally:
                client.close()
            if resp is not None:
                return WrongUnitId(f"{self.name}: unit id {dev.unit_id} at {dev.host}:{dev.port} "
                                   f"does not answer, unit id {unit} does — check "
                                   "device.unit_id", self.name)
        return err

    async def inspect(self) -> list[PointCheck]:
        """Connect read-only and verify every point (``prosumer-daemon check``)."""
        async with self._lock:
            if not self.connected:
                await self._open()
            return await self._verify()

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

    async def _call(self, what: str, coro_fn, errors: bool = False):
        """Run one request; translate library errors, drop the connection on any failure. An
        exception response raises ``DeviceError`` unless ``errors`` (then it is returned)."""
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
        if response.isError() and not errors:
            raise DeviceError(f"{self.name}: {what}: {_exception(response)}", self.name)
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
            await self._ensure()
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
            await self._ensure()
            pts = self.map.points
            unit = self.map.device.unit_id
            items = [(pts[n].address, regs) for n, regs in encoded.items()]
            refused: dict[str, str] = {}
            for start, block in plan_blocks(items, MAX_WRITE_REGISTERS):
                self.write_log.append((start, len(block)))
                resp = await self._call(f"FC16 write {start}+{len(block)}",
                                        lambda c, s=start, b=block: c.write_registers(
                                            s, b, device_id=unit), errors=True)
                if resp.isError():
                    for n in encoded:
                        if start <= pts[n].address < start + len(block):
                            refused[n] = (f"{n}: write {start}+{len(block)} refused: "
                                          f"{_exception(resp)}")
            for name, why in refused.items():
                statuses[name] = PointStatus(name, False, None, why)
                del encoded[name]
            verified = not refused
            if not encoded:
                return WriteResult(tuple(statuses[n] for n in values), False,
                                   time.monotonic() - t0)
            back = await self._read_blocks([(pts[n].address, pts[n].n_registers) for n in encoded])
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
