"""Simulated field devices for tests and the demo: a TwinCAT-like PLC (asyncua server) and a
battery / EV / PV inverter (pymodbus server), both built from a point map.

Each listens on 127.0.0.1 behind a ``FaultProxy`` on a free port (``.port``, ``.point_map``
points a client at it) and is an async context manager. Fault hooks: ``freeze()``/``thaw()``
(stop answering, sockets stay open), ``kill()``/``restart()`` (server process gone: connections
reset, port refused; the register / variable state survives like a PLC's retained memory),
``reboot()`` (the server restarts: sessions lost, state kept), ``await network(mode)`` (the
proxy's pass/latency/blackhole/reset/refuse: the network between client and device) and
``override(name, value)`` (the device's own logic pins a value, so a read-back differs).
Both behave like real servers, not like the daemon's wishes (per-node or per-request status,
no rollback, type and unit-id checks): see each class.
Touches only local sockets and, with ``secure=True``, a temporary PKI folder.
"""

from __future__ import annotations

import socket
from pathlib import Path

from adapters.modbus.codec import decode, encode
from adapters.points import PointMap, from_raw, to_raw
from adapters.sim.fault_proxy import FaultProxy
from adapters.sim.proxy import free_port


class _SimBase:
    """Common lifecycle: backend server + proxy; subclasses implement ``_start``/``_stop``."""

    def __init__(self, point_map: PointMap):
        self.map = point_map
        self.proxy: FaultProxy | None = None
        self.backend_port = 0
        self.running = False
        self.refusals: dict[str, object] = {}  # point → how the device refuses writes to it
        self.write_counts: dict[str, int] = {}  # accepted writes per point
        self.refused_writes = 0  # writes (nodes; Modbus: requests) answered with an error

    def accept(self, name: str | None = None) -> None:
        """Stop refusing writes to ``name`` (to every point when None); see ``refuse``."""
        if name is None:
            self.refusals.clear()
        else:
            self.refusals.pop(name, None)

    @property
    def port(self) -> int:
        return self.proxy.port

    async def start(self) -> None:
        self.backend_port = free_port()
        await self._start()
        if self.proxy is None:
            self.proxy = FaultProxy(self.backend_port)
            await self.proxy.start()
        else:
            self.proxy.upstream_port = self.backend_port
            self.proxy.thaw()
            await self.proxy.start(self.proxy.port)
        self.running = True

    async def stop(self) -> None:
        if self.proxy is not None:
            await self.proxy.stop()
        if self.running:
            await self._stop()
        self.running = False

    async def kill(self) -> None:
        """The device goes away: connections reset, port refused until ``restart()``. Only the
        proxy goes down: the backend keeps running with its state (a PLC's retained memory), so
        a kill/restart does not rebuild the server (an asyncua address space is ~30 MB)."""
        if self.proxy is not None:
            await self.proxy.stop()

    async def reboot(self) -> None:
        """The device restarts: connections reset, the server is rebuilt (sessions and
        subscriptions gone, values kept like retained memory), the port answers again."""
        await self.proxy.stop()
        await self._stop()
        await self._start()
        self.proxy.thaw()
        await self.proxy.start(self.proxy.port)

    async def restart(self) -> None:
        if not self.running:
            await self.start()
            return
        self.proxy.thaw()
        await self.proxy.start(self.proxy.port)

    def freeze(self) -> None:
        self.proxy.freeze()

    async def network(self, mode: str, latency_ms: float | None = None) -> None:
        """The network to the device: ``FaultProxy.set_mode`` (``pass`` restores it)."""
        await self.proxy.set_mode(mode, latency_ms)

    def thaw(self) -> None:
        self.proxy.thaw()

    async def __aenter__(self):
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    async def _start(self) -> None:
        raise NotImplementedError

    async def _stop(self) -> None:
        raise NotImplementedError


# --- Modbus -------------------------------------------------------------------------------------


class SimModbusServer(_SimBase):
    """Holding registers 0 … (last point + 1) of one unit id, all zero at first.

    Like a real device it answers only its own unit id: as a gateway (``gateway=True``, the
    default) with exception 0x0B (target device failed to respond) for any other, or silently
    (no answer, as a plain device). ``missing`` addresses answer exception 0x02 (illegal data
    address) to any request that touches them; ``refuse(name, code)`` makes every write that
    touches the point's registers answer that exception (the whole request is refused, as
    Modbus does); the PLC's own registers (``writable: false`` in the map) refuse writes with
    0x02 as well."""

    def __init__(self, point_map: PointMap, gateway: bool = True,
                 missing: tuple[int, ...] = ()):
        super().__init__(point_map)
        last = max(p.address + p.n_registers for p in point_map.points.values())
        self.registers = [0] * (last + 1)
        self.pins: dict[int, int] = {}  # register → value the device forces
        self.fc16: list[tuple[int, int]] = []  # (address, count) of every FC16 received
        self.gateway = gateway
        self.missing = frozenset(missing)
        self._read_only = {a for p in point_map.points.values() if not p.writable
                           for a in range(p.address, p.address + p.n_registers)}
        self._server = None

    def refuse(self, name: str, code: int = 0x03) -> None:
        """Writes touching ``name`` answer exception ``code`` until ``accept(name)``."""
        self.refusals[name] = code

    def _touches(self, name: str, address: int, count: int) -> bool:
        p = self.map.points[name]
        return address < p.address + p.n_registers and p.address < address + count

    @property
    def point_map(self) -> PointMap:
        return self.map.with_device(host="127.0.0.1", port=self.port)

    async def _action(self, fc, start, address, count, registers, set_values):
        from pymodbus.constants import ExcCodes

        span = set(range(address, address + count))
        refusal = None
        if span & self.missing or set_values is not None and span & self._read_only:
            refusal = ExcCodes.ILLEGAL_ADDRESS
        elif set_values is not None:
            refusal = next((ExcCodes(code) for name, code in self.refusals.items()
                            if self._touches(name, address, count)), None)
        if refusal is not None:
            self.refused_writes += set_values is not None
            return refusal
        if set_values is not None:
            for name in self.map.points:
                if self._touches(name, address, count):
                    self.write_counts[name] = self.write_counts.get(name, 0) + 1
        if fc == 16:
            self.fc16.append((address, count))
        for reg, value in self.pins.items():
            registers[reg - start] = value
        if set_values is not None:
            for i, _ in enumerate(set_values):
                if address + i in self.pins:
                    set_values[i] = self.pins[address + i]
        return None

    async def _start(self) -> None:
        from pymodbus.server import ModbusTcpServer
        from pymodbus.simulator import DataType, SimData, SimDevice

        block = SimData(0, values=list(self.registers), datatype=DataType.REGISTERS)
        device = SimDevice(id=self.map.device.unit_id, simdata=[block], action=self._action)
        self._server = ModbusTcpServer(device, address=("127.0.0.1", self.backend_port),
                                       ignore_missing_devices=not self.gateway)
        self._answer_only_my_unit(self._server.context)
        await self._server.serve_forever(background=True)
        self.registers = self._server.context.devices[self.map.device.unit_id].block["x"][2]

    def _answer_only_my_unit(self, core) -> None:
        """pymodbus' SimCore answers an unknown unit id from its device 0; a real device does
        not. Raise NoSuchIdException instead: the server then answers 0x0B (gateway) or stays
        silent (``ignore_missing_devices``)."""
        from pymodbus.exceptions import NoSuchIdException

        unit, lookup = self.map.device.unit_id, core._SimCore__get_device

        def only_mine(device_id: int):
            if device_id != unit:
                raise NoSuchIdException(f"unit id {device_id}")
            return lookup(device_id)
        core._SimCore__get_device = only_mine

    async def _stop(self) -> None:
        self.registers = list(self.registers)
        await self._server.shutdown()
        self._server = None

    def get(self, name: str):
        p = self.map.points[name]
        return decode(p, self.registers[p.address:p.address + p.n_registers])

    def set(self, name: str, value) -> None:
        p = self.map.points[name]
        self.registers[p.address:p.address + p.n_registers] = encode(p, value)

    def override(self, name: str, value) -> None:
        """Pin the point to ``value``: writes are ignored and reads return it."""
        p = self.map.points[name]
        for i, reg in enumerate(encode(p, value)):
            self.pins[p.address + i] = reg
        self.set(name, value)


# --- OPC UA -------------------------------------------------------------------------------------

SERVER_URI = "urn:prosumer-daemon:sim:plc"


def make_certificate(folder: Path, stem: str, app_uri: str, client: bool) -> tuple[Path, Path]:
    """A self-signed application certificate (DER) and key (PEM) for 127.0.0.1/localhost."""
    import ipaddress

    from asyncua.crypto.cert_gen import (
        dump_private_key_as_pem,
        generate_private_key,
        generate_self_signed_app_certificate,
    )
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = generate_private_key()
    names = [x509.UniformResourceIdentifier(app_uri), x509.DNSName("localhost"),
             x509.DNSName(socket.gethostname()),
             x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    use = [ExtendedKeyUsageOID.CLIENT_AUTH] if client else [ExtendedKeyUsageOID.SERVER_AUTH]
    cert = generate_self_signed_app_certificate(key, stem, {}, names, use)
    folder.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = folder / f"{stem}.der", folder / f"{stem}.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.DER))
    key_path.write_bytes(dump_private_key_as_pem(key))
    return cert_path, key_path


_VT = {"REAL": "Float", "LREAL": "Double", "INT": "Int16", "UINT": "UInt16", "DINT": "Int32",
       "UDINT": "UInt32", "BOOL": "Boolean"}


class SimOpcUaServer(_SimBase):
    """A TwinCAT-like PLC: variables of the point map in ``namespace_uri``.

    It behaves like a real server, not like the daemon's wishes: each node of a Write is applied
    on its own with its own status (no rollback); a Variant whose type differs from the node's
    DataType gets BadTypeMismatch, an unknown node BadNodeIdUnknown, a node without CurrentWrite
    BadNotWritable, a value outside the PLC's own ``plc_limits`` BadOutOfRange. The PLC's program
    is the truth, not the map: ``plc_types`` gives a variable another type than the map says
    (e.g. LREAL), ``missing`` leaves variables out, ``read_only`` makes mapped setpoints
    read-only; ``refuse(name, status)`` makes the PLC refuse writes to one node from now on.

    ``other_namespaces`` are registered first, so the PLC namespace index differs from a guess
    (TwinCAT: ``ns=4``). With ``secure=True`` only Basic256Sha256 SignAndEncrypt with
    user/password is offered, and client certificates must be in ``trusted/`` under ``pki``
    (``trust(cert_path)``).
    """

    def __init__(self, point_map: PointMap, other_namespaces: tuple[str, ...] = (),
                 secure: bool = False, pki: Path | None = None,
                 users: dict[str, str] | None = None, trusted: tuple[Path, ...] = (),
                 plc_types: dict[str, str] | None = None, missing: tuple[str, ...] = (),
                 read_only: tuple[str, ...] = (),
                 plc_limits: dict[str, tuple[float, float]] | None = None):
        super().__init__(point_map)
        self.plc_types = dict(plc_types or {})
        self.missing = frozenset(missing)
        self.read_only = frozenset(read_only)
        self.plc_limits = dict(plc_limits or {})
        self.other_namespaces = other_namespaces
        self.secure = secure
        self.pki = pki
        self.users = users or {}
        self.values = {n: from_raw(p, 0) for n, p in point_map.points.items()}
        self.pins: dict[str, float | bool] = {}
        self.last_written: dict[str, object] = {}  # name → ua.DataValue as received
        self.namespace_index: int | None = None
        self._server = None
        self._nodes = {}
        if secure:
            self.server_cert, self.server_key = make_certificate(pki, "server", SERVER_URI, False)
            (pki / "trusted").mkdir(exist_ok=True)
            for cert in (self.server_cert, *trusted):  # never empty: cryptography refuses that
                self.trust(cert)

    @property
    def endpoint(self) -> str:
        return f"opc.tcp://127.0.0.1:{self.port}/"

    @property
    def point_map(self) -> PointMap:
        return self.map.with_device(endpoint=self.endpoint)

    def trust(self, cert_path: Path) -> None:
        """Add a client certificate to the trust list (read at the next start)."""
        (self.pki / "trusted" / cert_path.name).write_bytes(cert_path.read_bytes())

    def plc_type(self, name: str) -> str:
        return self.plc_types.get(name, self.map.points[name].type)

    def _variant(self, name: str, value):
        from asyncua import ua

        p = self.map.points[name].model_copy(update={"type": self.plc_type(name)})
        raw = to_raw(p, value)
        return ua.Variant(raw, getattr(ua.VariantType, _VT[p.type]))

    def refuse(self, name: str, status: str = "BadOutOfRange") -> None:
        """The PLC refuses every write to ``name`` with ``status`` until ``accept(name)``."""
        self.refusals[name] = status

    def _strict_write(self, server, write):
        """Wrap the AttributeService's Write: per node, the checks a real PLC makes first."""
        from asyncua import ua
        from asyncua.crypto.permission_rules import UserRole

        by_node = {}

        async def checked(params, user=None):
            if user is not None and user.role == UserRole.Admin:  # the PLC program itself
                return await write(params, user=user)
            if not by_node:
                by_node.update({v.nodeid: n for n, v in self._nodes.items()})
            results: list = [None] * len(params.NodesToWrite)
            passed = []
            for i, wv in enumerate(params.NodesToWrite):
                name = by_node.get(wv.NodeId)
                code = self._refusal(name, wv) if name is not None else None
                if name is None and wv.NodeId not in server.iserver.aspace:
                    code = "BadNodeIdUnknown"
                if code is not None:
                    results[i] = ua.StatusCode(getattr(ua.StatusCodes, code))
                    self.refused_writes += 1
                else:
                    passed.append(i)
            if passed:
                sub = ua.WriteParameters()
                sub.NodesToWrite = [params.NodesToWrite[i] for i in passed]
                kwargs = {} if user is None else {"user": user}
                for i, code in zip(passed, await write(sub, **kwargs), strict=True):
                    results[i] = code
                    name = by_node.get(params.NodesToWrite[i].NodeId)
                    if name is not None and code.is_good():
                        self.write_counts[name] = self.write_counts.get(name, 0) + 1
                    elif not code.is_good():
                        self.refused_writes += 1
            return results
        return checked

    def _refusal(self, name: str, wv) -> str | None:
        from asyncua import ua

        if wv.AttributeId != ua.AttributeIds.Value:
            return None
        if name in self.refusals:
            return self.refusals[name]
        if not self.map.points[name].writable or name in self.read_only:
            return "BadNotWritable"
        vt = wv.Value.Value.VariantType if wv.Value and wv.Value.Value is not None else None
        if vt != getattr(ua.VariantType, _VT[self.plc_type(name)]):
            return "BadTypeMismatch"
        lo, hi = self.plc_limits.get(name, (None, None))
        raw = wv.Value.Value.Value
        if lo is not None and not lo <= float(raw) <= hi:
            return "BadOutOfRange"
        return None

    async def _start(self) -> None:
        from asyncua import Server, ua

        server = Server(user_manager=_Users(self.users) if self.secure else None)
        await server.init()
        server.set_endpoint(f"opc.tcp://127.0.0.1:{self.backend_port}/")
        await server.set_application_uri(SERVER_URI)
        for uri in self.other_namespaces:
            await server.register_namespace(uri)
        if self.secure:
            from asyncua.crypto.truststore import TrustStore
            from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions

            await server.load_certificate(str(self.server_cert))
            await server.load_private_key(str(self.server_key))
            server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
            server.set_identity_tokens([ua.UserNameIdentityToken])
            store = TrustStore([self.pki / "trusted"], [])
            await store.load()
            options = (CertificateValidatorOptions.TRUSTED_VALIDATION
                       | CertificateValidatorOptions.PEER_CLIENT)
            server.set_certificate_validator(CertificateValidator(options, store))
        else:
            server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        objects = server.nodes.objects
        self._nodes = {}
        for name, p in self.map.points.items():
            uri = p.namespace_uri or self.map.device.namespace_uri
            idx = await server.register_namespace(uri)
            if name in self.missing:
                continue
            nodeid = ua.NodeId.from_string(f"ns={idx};{p.node}")
            var = await objects.add_variable(nodeid, f"{idx}:{p.node[2:]}",
                                             self._variant(name, self.values[name]))
            if p.writable and name not in self.read_only:
                await var.set_writable()
            server.set_attribute_value_setter(nodeid, self._setter(name))
            self._nodes[name] = var
        self.namespace_index = await server.get_namespace_index(self.map.device.namespace_uri)
        service = server.iserver.attribute_service
        service.write = self._strict_write(server, service.write)
        await server.start()
        self._server = server

    def _setter(self, name: str):
        def store(node, attr, datavalue) -> None:
            from asyncua import ua

            self.last_written[name] = datavalue
            if name in self.pins:
                datavalue = ua.DataValue(self._variant(name, self.pins[name]))
            node.attributes[attr].value = datavalue
            p = self.map.points[name].model_copy(update={"type": self.plc_type(name)})
            self.values[name] = from_raw(p, datavalue.Value.Value)
        return store

    async def _stop(self) -> None:
        await self._server.stop()
        self._server = None

    async def get(self, name: str):
        raw = await self._nodes[name].read_value()
        return from_raw(self.map.points[name].model_copy(update={"type": self.plc_type(name)}),
                        raw)

    async def set(self, name: str, value) -> None:
        from asyncua import ua

        await self._nodes[name].write_value(ua.DataValue(self._variant(name, value)))

    async def override(self, name: str, value) -> None:
        """Pin the variable: client writes are answered Good but ``value`` is stored."""
        self.pins[name] = value
        await self.set(name, value)


class _Users:
    """asyncua user manager: username/password from a dict, anything else refused."""

    def __init__(self, users: dict[str, str]):
        self.users = users

    def get_user(self, iserver, username=None, password=None, certificate=None):
        from asyncua.crypto.permission_rules import User, UserRole

        if username in self.users and self.users[username] == password:
            return User(role=UserRole.User, name=username)
        return None
