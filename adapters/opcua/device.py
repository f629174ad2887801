"""``OpcUaDevice``: a FieldDevice over OPC UA (asyncua ``Client``), e.g. a Beckhoff TwinCAT PLC.

Touches one long-lived client session to one server, addressed by a point map
(``adapters.points``). After every connect the namespace index of each point's namespace URI is
looked up (``ns=`` is never trusted from the YAML). A write is ONE ``Write`` service call of
``ua.DataValue(ua.Variant(v, VariantType))`` without timestamps; each status code is checked, then
the written nodes are read back and compared (as float32 for REAL). Values are range-checked per
point and refused, never clamped (the guard clamps).

After every connect the map is verified against the server in one Read (cached for the
session): every node exists, its DataType and ValueRank match the map's type, it is readable, and
setpoints are writable (AccessLevel and UserAccessLevel). A mismatch refuses the device
(``MapMismatch``, one line per point). ``connect()`` on an open session first reads
ServerStatus/State (bounded by ``timeout_s``): a session that went stale (the PLC restarted)
is dropped and a new one opened at once, so a PLC restart between two cycles costs no cycle.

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

from adapters.errors import DeviceError, DeviceTimeout, DeviceUnavailable, MapMismatch
from adapters.points import Point, PointCheck, PointMap, from_raw, split_refused, to_raw
from prosumer_daemon.ports import PointStatus, WriteResult

log = logging.getLogger(__name__)

VARIANT_TYPES = {"REAL": ua.VariantType.Float, "LREAL": ua.VariantType.Double,
                 "INT": ua.VariantType.Int16, "UINT": ua.VariantType.UInt16,
                 "DINT": ua.VariantType.Int32, "UDINT": ua.VariantType.UInt32,
                 "BOOL": ua.VariantType.Boolean}
#: the map's type ← the node's DataType (ns=0 built-in types; TwinCAT exposes these)
MAP_TYPE_OF = {ua.NodeId(int(vt.value), 0): t for t, vt in VARIANT_TYPES.items()}
SCALAR_RANKS = (-1, -2, -3)  # Scalar, Any, ScalarOrOneDimension
_SERVER_STATE = ua.NodeId(ua.ObjectIds.Server_ServerStatus_State, 0)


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
        self.checks: list[PointCheck] = []  # the map check of the current session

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
        """Open a session, resolve namespace indices and verify the map (``MapMismatch``); on
        an open session check that it is alive first and reopen it once if it is not."""
        if self._client is not None:
            try:
                await self._service("liveness check", self._client.uaclient.read_attributes(
                    [_SERVER_STATE], ua.AttributeIds.Value))
                return
            except DeviceTimeout:
                raise
            except DeviceUnavailable:  # stale session: _service dropped it; open a new one
                pass
        await self._ensure()

    async def _ensure(self) -> None:
        """Connect unless a session is open (no liveness check: read/write use this)."""
        if self._client is not None:
            return
        client, nodes = await self._open()
        self._client, self._nodes = client, nodes
        try:
            checks = await self._verify()
        except BaseException:
            self._abandon()
            raise
        self.checks = checks
        problems = tuple(f"{c.point}: {c.status}" for c in checks if not c.ok)
        if problems:
            self._abandon()
            raise MapMismatch(f"{self.name}: the point map does not match the PLC:\n  "
                              + "\n  ".join(problems), self.name, problems)
        if self._lost_logged:
            log.info("opcua device %s: connection recovered", self.name)
            self._lost_logged = False

    async def _open(self) -> tuple[Client, dict[str, ua.NodeId]]:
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
            raise MapMismatch(f"{self.name}: server has no namespace {sorted(missing)}; it has "
                              f"{ns_array}", self.name,
                              tuple(f"namespace {u}: not on the server" for u in sorted(missing)))
        return client, nodes

    async def _verify(self) -> list[PointCheck]:
        """One Read of DataType, ValueRank, AccessLevel, UserAccessLevel and Value per point."""
        attrs = (ua.AttributeIds.DataType, ua.AttributeIds.ValueRank, ua.AttributeIds.AccessLevel,
                 ua.AttributeIds.UserAccessLevel, ua.AttributeIds.Value)
        names = list(self._nodes)
        params = ua.ReadParameters()
        params.NodesToRead = [ua.ReadValueId(NodeId=self._nodes[n], AttributeId=a)
                              for n in names for a in attrs]
        dvs = await self._service("map check", self._client.uaclient.read(params))
        checks = []
        for i, name in enumerate(names):
            dtype, rank, access, user_access, value = dvs[i * len(attrs):(i + 1) * len(attrs)]
            checks.append(self._check_point(name, dtype, rank, access, user_access, value))
        return checks

    def _check_point(self, name, dtype, rank, access, user_access, value) -> PointCheck:
        p = self.map.points[name]
        where = p.node[2:] if p.node.startswith("s=") else p.node
        node = f"ns={self._nodes[name].NamespaceIndex};{p.node}"

        def row(status: str, got=None, plc_type: str = p.type) -> PointCheck:
            return PointCheck(self.name, name, node, plc_type, got, p.unit, status)

        if not _good(dtype):
            return row(f"PLC node {where} does not exist ({_code(dtype)})")
        dt = dtype.Value.Value
        plc = MAP_TYPE_OF.get(dt)
        vt_name = _type_name(dt)
        if plc != p.type:
            shown = f"{vt_name} ({plc})" if plc else vt_name
            return row(f"PLC node {where} is {shown}, map says {p.type}", plc_type=vt_name)
        if _good(rank) and rank.Value.Value not in SCALAR_RANKS:
            return row(f"PLC node {where} is an array (ValueRank {rank.Value.Value}), "
                       "map says a scalar")
        bits = [(d.Value.Value if _good(d) else 0) for d in (access, user_access)]
        if not all(b & ua.AccessLevel.CurrentRead.mask for b in bits):
            return row(f"PLC node {where} is not readable (AccessLevel {bits[0]}, "
                       f"UserAccessLevel {bits[1]})")
        if p.writable:
            if not bits[0] & ua.AccessLevel.CurrentWrite.mask:
                return row(f"PLC node {where} is read-only on the PLC (AccessLevel "
                           f"{bits[0]}), map says writable")
            if not bits[1] & ua.AccessLevel.CurrentWrite.mask:
                return row(f"PLC node {where} is not writable for this user "
                           f"(UserAccessLevel {bits[1]})")
        if not _good(value):
            return row(f"PLC node {where}: value unreadable ({_code(value)})")
        raw = value.Value.Value if value.Value is not None else None
        return row("ok", None if raw is None else from_raw(p, raw))

    async def inspect(self) -> list[PointCheck]:
        """Connect read-only and verify every point (``prosumer-daemon check``): one row per
        point, with what the PLC says; a device that cannot be reached raises."""
        async with self._lock:
            if self._client is None:
                client, nodes = await self._open()
                self._client, self._nodes = client, nodes
            return await self._verify()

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
            await self._ensure()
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
            await self._ensure()
            names = list(raws)
            dvs = [ua.DataValue(ua.Variant(raws[n], VARIANT_TYPES[self.map.points[n].type]))
                   for n in names]
            codes = await self._service("write", self._client.uaclient.write_attributes(
                [self._nodes[n] for n in names], dvs, ua.AttributeIds.Value))
            written = [n for n, code in zip(names, codes, strict=True) if code.is_good()]
            for n, code in zip(names, codes, strict=True):
                if not code.is_good():
                    statuses[n] = PointStatus(n, False, None, f"{n}: write {code.name}")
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


def _good(dv: ua.DataValue) -> bool:
    return (dv.StatusCode is None or dv.StatusCode.is_good()) and dv.Value is not None


def _code(dv: ua.DataValue) -> str:
    return dv.StatusCode.name if dv.StatusCode is not None else "no value"


def _type_name(dtype: ua.NodeId) -> str:
    """A DataType NodeId as its built-in name (Float, Double, …) where it is one."""
    if dtype.NamespaceIndex == 0 and isinstance(dtype.Identifier, int):
        with contextlib.suppress(ValueError):
            return ua.VariantType(dtype.Identifier).name
    return dtype.to_string()
