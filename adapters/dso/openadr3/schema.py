"""The OpenADR 3.1.0 specification as JSON Schema validators (the copy in ``spec/``).

Loaded once per process: ``openadr3.yaml``'s ``components.schemas`` converted from OpenAPI 3.0
to JSON Schema 2020-12 (``nullable`` → a ``null`` type, boolean ``exclusiveMaximum`` → numeric,
``discriminator``/``example`` dropped), its operations (path template and method → request body
schema and media type, query parameters, the OAuth2 scopes the operation requires) and the
enumerations' payload definitions (``enumerations/*.yaml``: what ``values`` a standard payload
type carries). Formats ``date-time`` (RFC 3339, offset required) and ``uri`` are checked.
``errors(…, strict=True)`` also refuses properties a schema does not declare (the specification
allows them; a server may drop them silently — for the bodies the VEN sends, a typo).

Used by the VTN test double (every request it gets) and by the VEN client (every body it sends,
before it is sent). Touches only the files in ``spec/``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from datetime import datetime
from functools import lru_cache
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import yaml
from jsonschema import Draft202012Validator, FormatChecker

from prosumer_daemon.yamlconfig import compose_and_load

SPEC_DIR = Path(__file__).parent / "spec"
SPEC_FILE = SPEC_DIR / "openadr3.yaml"
_DROP = {"discriminator", "example", "xml", "externalDocs", "$id", "$comment", "title"}
_RFC3339 = re.compile(r"^\d{4}-\d{2}-\d{2}[Tt]\d{2}:\d{2}:\d{2}(\.\d+)?([Zz]|[+-]\d{2}:\d{2})$")


def _spec_yaml(path: Path) -> Any:
    """A specification file as plain YAML 1.1 (the shared loader's parser, the plain SafeLoader:
    the spec is third-party text, not an operator's configuration)."""
    return compose_and_load(path.read_text(encoding="utf-8"), yaml.SafeLoader)[1]


def closed(node: Any) -> Any:
    """``node`` with ``additionalProperties: false`` on every object schema that lists its
    properties and composes nothing (for request bodies: no ``allOf`` among them)."""
    if isinstance(node, list):
        return [closed(x) for x in node]
    if not isinstance(node, dict):
        return node
    out = {k: closed(v) for k, v in node.items()}
    if "properties" in out and "additionalProperties" not in out and not (
            {"allOf", "anyOf", "oneOf"} & out.keys()):
        out["additionalProperties"] = False
    return out


def convert(node: Any) -> Any:
    """One OpenAPI 3.0 schema (or any node below) as JSON Schema 2020-12."""
    if isinstance(node, list):
        return [convert(x) for x in node]
    if not isinstance(node, dict):
        return node
    out = {k: convert(v) for k, v in node.items() if k not in _DROP and k != "nullable"}
    ref = out.get("$ref")
    if isinstance(ref, str) and ref.startswith("#/components/schemas/"):
        out["$ref"] = "#/$defs/" + ref.rsplit("/", 1)[1]
    for bound, limit in (("exclusiveMaximum", "maximum"), ("exclusiveMinimum", "minimum")):
        if out.get(bound) is True and limit in out:
            out[bound] = out.pop(limit)
        elif out.get(bound) is False:
            del out[bound]
    if node.get("nullable") is True:
        if isinstance(out.get("type"), str):
            out["type"] = [out["type"], "null"]
            if "enum" in out:
                out["enum"] = [*out["enum"], None]
        else:
            out = {"anyOf": [out, {"type": "null"}]}
    return out


_formats = FormatChecker(formats=())


@_formats.checks("date-time", raises=ValueError)
def _date_time(value: object) -> bool:
    if not isinstance(value, str):
        return True
    if not _RFC3339.match(value):
        raise ValueError(f"{value!r} is not an RFC 3339 date-time with an offset")
    datetime.fromisoformat(value.replace("z", "Z").replace("t", "T"))
    return True


@_formats.checks("uri", raises=ValueError)
def _uri(value: object) -> bool:
    if isinstance(value, str):
        u = urlparse(value)
        if not u.scheme or not (u.netloc or u.path):
            raise ValueError(f"{value!r} is not an absolute URI")
    return True


@dataclass(frozen=True)
class Operation:
    """One operation of the API: ``template`` like ``/events/{eventID}``."""

    method: str
    template: str
    operation_id: str
    body: str | None = None            # component schema name of the JSON request body
    body_type: str = "application/json"
    body_required: bool = False
    query: dict[str, dict] = field(default_factory=dict)   # name → converted schema
    path_params: dict[str, dict] = field(default_factory=dict)
    scopes: tuple[str, ...] = ()        # oAuth2ClientCredentials scopes (empty: no auth)

    def match(self, path: str) -> dict[str, str] | None:
        parts, want = path.strip("/").split("/"), self.template.strip("/").split("/")
        if len(parts) != len(want):
            return None
        params = {}
        for got, w in zip(parts, want, strict=True):
            if w.startswith("{") and w.endswith("}"):
                params[w[1:-1]] = got
            elif got != w:
                return None
        return params


def _schema_name(schema: dict | None) -> str | None:
    ref = (schema or {}).get("$ref", "")
    return ref.rsplit("/", 1)[1] if ref.startswith("#/components/schemas/") else None


class Spec:
    """The loaded specification (see the module docstring)."""

    def __init__(self, root: Path = SPEC_DIR):
        doc = _spec_yaml(root / "openadr3.yaml")
        self.defs: dict[str, Any] = convert(doc["components"]["schemas"])
        self._closed_defs = closed(self.defs)
        self._validators: dict[tuple[str, bool], Draft202012Validator] = {}
        self.operations: list[Operation] = []
        for template, item in doc["paths"].items():
            shared = item.get("parameters", [])
            for method, op in item.items():
                if method == "parameters":
                    continue
                params = [*shared, *op.get("parameters", [])]
                body, btype, required = None, "application/json", False
                rb = op.get("requestBody")
                if rb:
                    btype, media = next(iter(rb["content"].items()))
                    body, required = _schema_name(media.get("schema")), bool(rb.get("required"))
                scopes: tuple[str, ...] = ()
                for sec in op.get("security", []):
                    if "oAuth2ClientCredentials" in sec:
                        scopes = tuple(sec["oAuth2ClientCredentials"])
                self.operations.append(Operation(
                    method.upper(), template, op.get("operationId", ""), body, btype, required,
                    {p["name"]: convert(p.get("schema", {})) for p in params
                     if p["in"] == "query"},
                    {p["name"]: convert(p.get("schema", {})) for p in params
                     if p["in"] == "path"}, scopes))
        self.payloads: dict[str, dict[str, Any]] = {}
        for kind, name in (("event", "event-interval-payloads"), ("report", "report-payloads")):
            e = _spec_yaml(root / "enumerations" / f"{name}.schema.yaml")
            self.payloads[kind] = {k: convert(v) for k, v in e["definitions"].items()}

    # --- validation -------------------------------------------------------------------------------
    def validator(self, name: str, strict: bool = False) -> Draft202012Validator:
        """The validator of component schema ``name`` (e.g. ``reportRequest``); ``strict``:
        undeclared properties refused (only for schemas that compose nothing, like the request
        bodies)."""
        v = self._validators.get((name, strict))
        if v is None:
            if name not in self.defs:
                raise KeyError(f"no schema {name!r} in the specification")
            defs = self._closed_defs if strict else self.defs
            v = Draft202012Validator({"$ref": f"#/$defs/{name}", "$defs": defs},
                                     format_checker=_formats)
            self._validators[(name, strict)] = v
        return v

    def errors(self, name: str, doc: Any, *, strict: bool = False) -> list[str]:
        """Every violation of schema ``name`` by ``doc``, as ``<json path>: <message>``."""
        return [f"{_where(e.absolute_path)}: {e.message}" for e in sorted(
            self.validator(name, strict).iter_errors(doc), key=lambda e: e.path)]

    def value_errors(self, schema: dict, value: Any, where: str) -> list[str]:
        v = Draft202012Validator({**schema, "$defs": self.defs}, format_checker=_formats)
        return [f"{where}{_where(e.absolute_path, '')}: {e.message}" for e in v.iter_errors(value)]

    def payload_errors(self, kind: str, payloads: Any, where: str) -> list[str]:
        """``values`` of each valuesMap of a standard payload type against its enumeration
        definition (``kind``: ``event`` or ``report``); private types are not checked."""
        out = []
        for k, vm in enumerate(payloads if isinstance(payloads, list) else []):
            schema = self.payloads[kind].get(vm.get("type")) if isinstance(vm, dict) else None
            if schema is not None:
                out += self.value_errors(schema, vm.get("values"), f"{where}[{k}].values")
        return out

    def operation(self, method: str, path: str) -> tuple[Operation, dict[str, str]] | None:
        """The operation serving ``method path`` and its path parameters, or None. A literal
        segment wins over a template (``/notifiers/mqtt/...`` over ``/x/{id}``)."""
        found = [(op, p) for op in self.operations if op.method == method.upper()
                 and (p := op.match(path)) is not None]
        found.sort(key=lambda x: len(x[1]))
        return found[0] if found else None

    def query_errors(self, op: Operation, query: dict[str, list[str]]) -> list[str]:
        """Query parameters against the operation's: unknown names, then each value coerced to
        the schema's type (integer, boolean; arrays from repeated parameters)."""
        out = []
        for name, values in query.items():
            schema = op.query.get(name)
            if schema is None:
                out.append(f"query {name}: not a parameter of {op.method} {op.template}")
                continue
            value: Any = values if schema.get("type") == "array" else values[-1]
            if schema.get("type") == "array":
                value = [_coerce(schema.get("items", {}), v, self.defs) for v in values]
            else:
                value = _coerce(schema, value, self.defs)
            out += self.value_errors(schema, value, f"query {name}")
        return out


def _coerce(schema: dict, text: str, defs: dict) -> Any:
    ref = schema.get("$ref", "")
    if ref.startswith("#/$defs/"):
        schema = defs.get(ref.rsplit("/", 1)[1], schema)
    kind = schema.get("type")
    if kind == "integer" and re.fullmatch(r"-?\d+", text):
        return int(text)
    if kind == "boolean" and text in ("true", "false"):
        return text == "true"
    return text


def _where(path, root: str = "$") -> str:
    out = root
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out


@lru_cache(maxsize=1)
def spec() -> Spec:
    """The specification shipped in ``spec/`` (parsed once per process)."""
    return Spec()
