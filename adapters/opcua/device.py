"""``OpcUaDevice``: a FieldDevice over OPC UA (asyncua ``Client``), e.g. a Beckhoff TwinCAT PLC.

Touches one long-lived client session to one server, addressed by a point map
(``adapters.points``). After every connect the namespace index of each point's namespace URI is
looked up (``ns=`` is never trusted from the YAML). A write is ONE ``Write`` service call of
``ua.DataValue(ua.Variant(v, VariantType))`` without timestamps; each status code is checked, then
the written nodes are read back and compared (as float32 for REAL). Values are range-checked per
point and refused, never clamped (the guard clamps).

Any transport failure or timeout disconnects and raises ``DeviceUnavailable``/``DeviceTimeout``;
the next call reconnects (asyncua's own reconnect supervisor is off, so that state is ours).
Security: Basic256Sha256 Sign/SignAndEncrypt with a client certificate and key (paths from the
map), user name from the map or an environment variable, password from an environment variable
or a credential file. Secrets are never logged.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import time
from collections.abc import Mapping, Sequence

import numpy as np
from asyncua import Client, ua
from asyncua.crypto import security_policies
from asyncua.ua.uaerrors import UaError

from adapters.errors import DeviceError, DeviceTimeout, DeviceUnavailable
from adapters.points import Point, PointMap, from_raw, split_refused, to_raw
from prosumer_daemon.ports import PointStatus, WriteResult

log = logging.getLogger(__name__)

VARIANT_TYPES = {"REAL": ua.VariantType.Float, "LREAL": ua.VariantType.Double,
                 "INT": ua.VariantType.Int16, "UINT": ua.VariantType.UInt16,
                 "DINT": ua.VariantType.Int32, "UDINT": ua.VariantType.UInt32,
                 "BOOL": ua.VariantType.Boolean}


def _same(point: Point, written, read) -> bool:
    """Read-back equality: float32 for REAL, exact otherwise."""
    if read is None:
        return False
    if point.type == "REAL":
        return bool(np.float32(written) == np.float32(read))
    if point.type == "LREAL":
        return float(written) == float(read) or (math.isnan(written) and math.isnan(read))
    return written == read


class OpcUaDevice:
    """FieldDevice for one OPC UA server."""

    def __init__(self, point_map: PointMap, env: Mapping[str, str] | None = None):
        if point_map.device.protocol != "opcua":
            raise ValueError(f"{point_map.source}: not an opcua point map")
        self.map = point_map
        self.name = point_map.device.name
        self._env = os.environ if env is None else env
        self._client: Client | None = None
        self._nodes: dict[str, ua.NodeId] = {}
        self._lock = asyncio.Lock()
        self._lost_logged = False
        self._cleanups: set[asyncio.Task] = set()

    @property
    def connected(self) -> bool:
        return self._client is not None

    # --- connection ---------------------------------------------------------------------------

    def _credentials(self) -> tuple[str | None, str | None]:
        sec = self.map.device.security
        user = sec.username or (self._env.get(sec.username_env) if sec.username_env else None)
        password = None
        if sec.password_env:
            password = self._env.get(sec.password_env)
            if password is None:
                raise DeviceError(f"{self.name}: environment variable {sec.password_env} is not "
                                  "set", self.name)
        elif sec.password_file:
            try:
                password = sec.password_file.read_text(encoding="utf-8").strip()
            except OSError as err:
                raise DeviceError(f"{self.name}: cannot read password file "
                                  f"{sec.password_file}: {err.strerror}", self.name) from err
        return user, password

    async def _new_client(self) -> Client:
        dev = self.map.device
        client = Client(dev.endpoint, timeout=dev.timeout_s, auto_reconnect=False,
                        watchdog_intervall=max(dev.timeout_s, 1.0))
        client.name = client.description = f"prosumer-daemon {self.name}"
        user, password = self._credentials()
        if user:
            client.set_user(user)
        if password:
            client.set_password(password)
        sec = dev.security
        if sec.policy == "Basic256Sha256":
            if sec.application_uri:
                client.application_uri = sec.application_uri
            mode = getattr(ua.MessageSecurityMode, sec.mode)
            await client.set_security(
                security_policies.SecurityPolicyBasic256Sha256, str(sec.certificate),
                str(sec.private_key),
                server_certificate=str(sec.server_certificate) if sec.server_certificate else None,
                mode=mode)
        return client

    async def connect(self) -> None:
        """Connect, open the session and resolve namespace indices (idempotent)."""
        if self._client is not None:
            return
        dev = self.map.device
        client = None
        try:
            async with asyncio.timeout(dev.connect_timeout_s):
                client = await self._new_client()
                await client.connect()
                ns_array = await client.get_namespace_array()
        except (TimeoutError, OSError, UaError, ConnectionError) as err:
            if client is not None:
                await self._quiet_disconnect(client)
            if isinstance(err, ua.UaStatusCodeError) and not _is_transport(err):
                raise DeviceError(f"{self.name}: {dev.endpoint} refused the session: "
                                  f"{type(err).__name__}", self.name) from err
            raise self._lost(f"cannot connect to {dev.endpoint}: {err!r}",
                             isinstance(err, TimeoutError)) from err
        nodes: dict[str, ua.NodeId] = {}
        missing = set()
        for name, p in self.map.points.items():
            uri = p.namespace_uri or dev.namespace_uri
            if uri not in ns_array:
                missing.add(uri)
                continue
            nodes[name] = ua.NodeId.from_string(f"ns={ns_array.index(uri)};{p.node}")
        if missing:
            await self._quiet_disconnect(client)
            raise DeviceError(f"{self.name}: server has no namespace {sorted(missing)}; it has "
                              f"{ns_array}", self.name)
        self._client, self._nodes = client, nodes
        if self._lost_logged:
            log.info("opcua device %s: connection recovered", self.name)
            self._lost_logged = False

    async def _quiet_disconnect(self, client: Client) -> None:
        with contextlib.suppress(Exception):
            async with asyncio.timeout(1.0):
                await client.disconnect()
        with contextlib.suppress(Exception):
            client.disconnect_socket()

    async def close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            await self._quiet_disconnect(client)

    def _abandon(self) -> None:
        """Drop a failed client now; its goodbye (CloseSession, ≤ 1 s) runs in the background."""
        client, self._client = self._client, None
        if client is not None:
            task = asyncio.ensure_future(self._quiet_disconnect(client))
            self._cleanups.add(task)
            task.add_done_callback(self._cleanups.discard)

    def _lost(self, message: str, timeout: bool = False) -> DeviceUnavailable:
        if not self._lost_logged:
            log.warning("opcua device %s: %s", self.name, message)
            self._lost_logged = True
        return (DeviceTimeout if timeout else DeviceUnavailable)(f"{self.name}: {message}",
                                                                 self.name)

    async def _service(self, what: str, coro):
        """Run one service call; on a transport failure drop the client and raise."""
        try:
            async with asyncio.timeout(self.map.device.timeout_s + 0.5):
                return await coro
        except (TimeoutError, OSError, ConnectionError, UaError) as err:
            bad_status = isinstance(err, ua.UaStatusCodeError) and not _is_transport(err)
            if bad_status:
                raise DeviceError(f"{self.name}: {what}: {err}", self.name) from err
            self._abandon()
            raise self._lost(f"{what}: {err!r}", isinstance(err, TimeoutError)) from err

    # --- read / write ------------------------------------------------------------------------

    async def _read_nodes(self, names: list[str]) -> list[ua.DataValue]:
        return await self._service("read", self._client.uaclient.read_attributes(
            [self._nodes[n] for n in names], ua.AttributeIds.Value))

    async def read(self, points: Sequence[str]) -> dict[str, PointStatus]:
        async with self._lock:
            await self.connect()
            known = [n for n in points if n in self._nodes]
            out = {n: PointStatus(n, False, error=f"{n}: unknown point") for n in points}
            for n, dv in zip(known, await self._read_nodes(known) if known else [], strict=True):
                if dv.StatusCode is not None and not dv.StatusCode.is_good():
                    out[n] = PointStatus(n, False, error=f"{n}: {dv.StatusCode.name}")
                else:
                    out[n] = PointStatus(n, True, from_raw(self.map.points[n], dv.Value.Value))
            return out

    async def write(self, values: Mapping[str, float | bool | int]) -> WriteResult:
        """One batched Write of the valid values, then read back and compare."""
        t0 = time.monotonic()
        async with self._lock:
            statuses, raws = split_refused(self.map, values, to_raw)
            if not raws:
                return WriteResult(tuple(statuses.values()), False, time.monotonic() - t0)
            await self.connect()
            names = list(raws)
            dvs = [ua.DataValue(ua.Variant(raws[n], VARIANT_TYPES[self.map.points[n].type]))
                   for n in names]
            codes = await self._service("write", self._client.uaclient.write_attributes(
                [self._nodes[n] for n in names], dvs, ua.AttributeIds.Value))
            written = [n for n, code in zip(names, codes, strict=True) if code.is_good()]
            for n, code in zip(names, codes, strict=True):
                if not code.is_good():
                    statuses[n] = PointStatus(n, False, values[n], f"{n}: write {code.name}")
            back = await self._read_nodes(written) if written else []
            verified = bool(written) and len(written) == len(names)
            for n, dv in zip(written, back, strict=True):
                point = self.map.points[n]
                got = dv.Value.Value if dv.Value is not None else None
                value = from_raw(point, got) if got is not None else None
                if _same(point, raws[n], got):
                    statuses[n] = PointStatus(n, True, value)
                else:
                    verified = False
                    statuses[n] = PointStatus(
                        n, False, value, f"{n}: read-back mismatch: wrote {values[n]!r}, "
                        f"read {value!r}")
            return WriteResult(tuple(statuses[n] for n in values), verified,
                               time.monotonic() - t0)


_TRANSPORT_CODES = {ua.StatusCodes.BadTimeout, ua.StatusCodes.BadConnectionClosed,
                    ua.StatusCodes.BadSecureChannelClosed, ua.StatusCodes.BadSessionIdInvalid,
                    ua.StatusCodes.BadSessionClosed, ua.StatusCodes.BadCommunicationError,
                    ua.StatusCodes.BadServerNotConnected}


def _is_transport(err: ua.UaStatusCodeError) -> bool:
    return getattr(err, "code", None) in _TRANSPORT_CODES
