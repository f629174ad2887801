"""Point maps: the YAML file that maps logical point names to PLC / inverter addresses.

Shared by the OPC UA and Modbus adapters and by the simulated servers. Reads one YAML file, touches
nothing else. Layout (see ``config/points/*.example.yaml``)::

    device:   {name, protocol: opcua|modbus, ...connection and timeouts...}
    points:   {<logical name>: {node | address, type, scale, offset, unit, min, max, writable}}

* ``type``: REAL (float32), LREAL (float64), INT (int16), UINT (uint16), DINT (int32),
  UDINT (uint32), BOOL; the lower-case aliases in brackets are accepted.
* Engineering value = raw · ``scale`` + ``offset`` (integer types; a negative scale flips a sign
  convention); ``min``/``max`` are in engineering units (the canonical units of DESIGN §3).
* OPC UA ``node`` is written *without* a namespace index (``s=MAIN.fSetpoint``); the index of
  ``device.namespace_uri`` (or the point's own ``namespace_uri``) is looked up after every connect.
* Modbus ``address`` is a 0-based holding-register address; 32/64-bit values use ``word_order``
  (big: high word first; little: low word first); bytes within a register are big-endian.
* Secrets never sit in the map: the password comes from an environment variable or a file.

Errors: read and reported by the shared loader ``prosumer_daemon.yamlconfig``: one
``ConfigError`` listing every problem as ``<yaml.path> (line N): message (got value)``; keys
written twice are refused.
Public API: ``PointMap``, ``Point``, ``PointCheck``, ``load_point_map``, ``parse_point_map``,
``REGISTERS``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BeforeValidator, Field, model_validator

from prosumer_daemon.yamlconfig import StrictModel, YamlDocument, read_yaml, validate

_ALIASES = {"float32": "REAL", "float64": "LREAL", "int16": "INT", "uint16": "UINT",
            "int32": "DINT", "uint32": "UDINT", "bool": "BOOL"}
DataType = Literal["REAL", "LREAL", "INT", "UINT", "DINT", "UDINT", "BOOL"]
#: Holding registers per data type.
REGISTERS = {"REAL": 2, "LREAL": 4, "INT": 1, "UINT": 1, "DINT": 2, "UDINT": 2, "BOOL": 1}
#: Raw range of the integer types.
INT_RANGE = {"INT": (-(2**15), 2**15 - 1), "UINT": (0, 2**16 - 1),
             "DINT": (-(2**31), 2**31 - 1), "UDINT": (0, 2**32 - 1), "BOOL": (0, 1)}


def _type_name(value: Any) -> Any:
    if isinstance(value, str):
        return _ALIASES.get(value.lower(), value.upper())
    return value


def _finite(value: float | None) -> float | None:
    if value is not None and not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


class Point(StrictModel):
    """One logical point. Exactly one of ``node`` (OPC UA) or ``address`` (Modbus) is set."""

    type: Annotated[DataType, BeforeValidator(_type_name)]
    node: str | None = None
    namespace_uri: str | None = None
    address: int | None = Field(default=None, ge=0, le=65535)
    word_order: Literal["big", "little"] = "big"
    scale: float = 1.0
    offset: float = 0.0
    unit: str = ""
    min: float | None = None
    max: float | None = None
    writable: bool = False
    description: str = ""

    @model_validator(mode="after")
    def _check(self) -> Point:
        if (self.node is None) == (self.address is None):
            raise ValueError("give exactly one of node (OPC UA) or address (Modbus)")
        if self.node is not None:
            if self.node.startswith(("ns=", "nsu=")):
                raise ValueError("write the node without ns= (the index is resolved by "
                                 "namespace_uri after every connect), e.g. s=MAIN.fSetpoint")
            if not self.node.startswith(("s=", "i=", "g=", "b=")):
                raise ValueError("node must start with s=, i=, g= or b=")
        if self.scale == 0 or not math.isfinite(self.scale) or not math.isfinite(self.offset):
            raise ValueError("scale must be finite and non-zero, offset finite")
        for bound in (self.min, self.max):
            _finite(bound)
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"min {self.min} > max {self.max}")
        if self.address is not None and self.address + REGISTERS[self.type] > 65536:
            raise ValueError("the point runs past register 65535")
        return self

    @property
    def n_registers(self) -> int:
        return REGISTERS[self.type]

    @property
    def is_integer(self) -> bool:
        return self.type not in ("REAL", "LREAL")


class Security(StrictModel):
    """OPC UA security. Paths to PEM/DER files; the password only from the env or a file."""

    policy: Literal["None", "Basic256Sha256"] = "None"
    mode: Literal["Sign", "SignAndEncrypt"] = "SignAndEncrypt"
    certificate: Path | None = None
    private_key: Path | None = None
    server_certificate: Path | None = None
    application_uri: str | None = None  # must equal the URI in the client certificate's SAN
    username: str | None = None
    username_env: str | None = None
    password_env: str | None = None
    password_file: Path | None = None

    @model_validator(mode="after")
    def _check(self) -> Security:
        if self.policy != "None" and (self.certificate is None or self.private_key is None):
            raise ValueError(f"policy {self.policy} needs certificate and private_key")
        if self.policy == "None":
            ignored = sorted(k for k in ("mode", "certificate", "private_key",
                                         "server_certificate", "application_uri")
                             if k in self.model_fields_set)
            if ignored:
                raise ValueError(f"policy None (no security, lab only) would ignore "
                                 f"{', '.join(ignored)}: remove them or set policy "
                                 "Basic256Sha256")
        if self.password_env and self.password_file:
            raise ValueError("give password_env or password_file, not both")
        return self


class Device(StrictModel):
    """The connection. OPC UA: ``endpoint``, ``namespace_uri``; Modbus: ``host``, ``port``,
    ``unit_id``. Timeouts in seconds; ``retries`` applies to Modbus requests."""

    name: str = Field(min_length=1)
    protocol: Literal["opcua", "modbus"]
    endpoint: str | None = None
    namespace_uri: str | None = None
    host: str | None = None
    port: int | None = Field(default=None, ge=1, le=65535)
    unit_id: int = Field(default=1, ge=0, le=255)
    timeout_s: float = Field(default=2.0, gt=0, le=60)
    connect_timeout_s: float = Field(default=3.0, gt=0, le=60)
    retries: int = Field(default=1, ge=0, le=5)
    security: Security = Security()

    @model_validator(mode="after")
    def _check(self) -> Device:
        if self.protocol == "opcua":
            if not self.endpoint or not self.endpoint.startswith("opc.tcp://"):
                raise ValueError("opcua needs endpoint: opc.tcp://host:port")
            if not self.namespace_uri:
                raise ValueError("opcua needs namespace_uri, e.g. urn:BeckhoffAutomation:Ua:PLC1")
        elif not self.host or self.port is None:
            raise ValueError("modbus needs host and port")
        return self


class PointMap(StrictModel):
    """A device and its points; ``source`` is the file it came from (for messages)."""

    device: Device
    points: dict[str, Point] = Field(min_length=1)
    source: str = "<dict>"

    @model_validator(mode="after")
    def _check(self) -> PointMap:
        opcua = self.device.protocol == "opcua"
        for name, p in self.points.items():
            if opcua and p.node is None:
                raise ValueError(f"point {name}: an opcua device needs node, not address")
            if not opcua and p.address is None:
                raise ValueError(f"point {name}: a modbus device needs address, not node")
        if not opcua:
            used: dict[int, str] = {}
            for name, p in sorted(self.points.items(), key=lambda kv: kv[1].address):
                for reg in range(p.address, p.address + p.n_registers):
                    if reg in used:
                        raise ValueError(f"points {used[reg]} and {name} overlap at register {reg}")
                    used[reg] = name
        return self

    def with_device(self, **changes: Any) -> PointMap:
        """A copy with device fields replaced (tests: point a map at a simulator's port)."""
        return self.model_copy(update={"device": self.device.model_copy(update=changes)})

    def without_security(self) -> PointMap:
        """A copy with security policy None and no credentials (lab and simulated PLCs)."""
        return self.with_device(security=Security())


@dataclass(frozen=True)
class PointCheck:
    """One row of a device check (``prosumer-daemon check``): where the point is, what the
    device says it is, the value read, and ``status`` ("ok" or the problem)."""

    device: str
    point: str
    address: str
    type: str
    value: float | bool | None
    unit: str
    status: str = "ok"

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def to_raw(point: Point, value: float | bool | int) -> float | int | bool:
    """Engineering value → raw value of the point's type (scaled and rounded for integers)."""
    if point.type == "BOOL":
        return bool(value)
    raw = (float(value) - point.offset) / point.scale
    return int(round(raw)) if point.is_integer else raw


def from_raw(point: Point, raw: float | int | bool) -> float | bool:
    """Raw value → engineering value (inverse of ``to_raw``)."""
    if point.type == "BOOL":
        return bool(raw)
    return float(raw) * point.scale + point.offset if point.is_integer else float(raw)


def refusal(name: str, point: Point | None, value: Any) -> str:
    """Why ``value`` may not be written to the point ("" if it may). No clamping here."""
    if point is None:
        return f"{name}: unknown point"
    if not point.writable:
        return f"{name}: point is read-only"
    if point.type == "BOOL":
        ok = isinstance(value, bool) or value in (0, 1)
        return "" if ok else f"{name}: not a bool: {value!r}"
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return f"{name}: not a finite number: {value!r}"
    lo = -math.inf if point.min is None else point.min
    hi = math.inf if point.max is None else point.max
    if not lo <= value <= hi:
        return f"{name}: {value} {point.unit} out of range [{point.min}, {point.max}]".strip()
    if point.is_integer:
        raw = to_raw(point, value)
        r_lo, r_hi = INT_RANGE[point.type]
        if not r_lo <= raw <= r_hi:
            return f"{name}: raw {raw} does not fit {point.type} [{r_lo}, {r_hi}]"
    elif point.type == "REAL" and abs(value) > 3.4e38:
        return f"{name}: {value} does not fit REAL"
    return ""


# --- loading (the shared loader: YAML paths, line numbers, duplicate keys) ---------------------


def _validate(doc: YamlDocument) -> PointMap:
    if isinstance(doc.data, dict):  # the map remembers its file (for messages)
        doc = replace(doc, data={**doc.data, "source": doc.source})
    return validate(doc, PointMap, "point map")


def parse_point_map(data: Any, source: str = "<dict>", root: yaml.Node | None = None) -> PointMap:
    """Validate an already-loaded mapping; ``ConfigError`` lists every problem."""
    return _validate(YamlDocument(source, data, root))


def load_point_map(path: str | Path) -> PointMap:
    """Read and validate a point-map YAML file."""
    return _validate(read_yaml(path))


def split_refused(pmap: PointMap, values, encode):
    """Per point of a write: refused ones as failed ``PointStatus`` entries (see ``refusal``), the
    rest encoded with ``encode(point, value)``. Returns ``(statuses, encoded)``."""
    from prosumer_daemon.ports import PointStatus

    statuses, encoded = {}, {}
    for name, value in values.items():
        point = pmap.points.get(name)
        why = refusal(name, point, value)
        if why:
            statuses[name] = PointStatus(name, False, None, why)  # never sent, never read
        else:
            encoded[name] = encode(point, value)
    return statuses, encoded
