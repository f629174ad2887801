"""The historian mapping: which table, column or tag holds each logical signal, and its checks.

Reads one YAML file (``load_mapping``) or an already-loaded dict (``parse_mapping``); touches
nothing else. Layout (see ``config/historian.example.yaml``)::

    connection: {url?, url_env, password_env, credentials_env, connect_timeout_s}
    future_tolerance: 60s          # samples up to now + this count as current
    tables:  {<key>: {name, schema?, layout: long|wide, time_column, time_type,
                      tag_column, value_column, tag_type, lookback?, max_rows}}
    signals: {<logical name>: {table, tag | column, unit?, scale, offset, max_age,
                               min?, max?, boolean, flatline?: {samples?, duration?, tolerance}}}
    audit:   {url?, url_env, table, retention_days?}

* A **long** table holds one row per (time, tag, value): each signal names its ``tag``. A **wide**
  table holds one row per time with one column per signal: each signal names its ``column``.
* Canonical value = ((raw · scale) + offset) converted from ``unit`` to the canonical unit that
  the signal's name ends in (``_kw``, ``_kwh``, ``_c``, ``_pct``, ``_l``, ``_w_per_m2``; the part
  after a ``.`` is an instance, as in ``t_room_c.272``). ``min``/``max`` and flat-line tolerance
  are in canonical units.
* Durations are numbers of seconds or text such as ``90s``, ``15min``, ``2h``, ``1d``.
* No secrets: a URL with a password anywhere in the file is rejected (the password goes into
  ``$PROSUMER_HISTORIAN_PASSWORD`` or the file named by ``$PROSUMER_HISTORIAN_CREDENTIALS``).

Errors: read and reported by the shared loader ``prosumer_daemon.yamlconfig``: one
``ConfigError`` listing every problem as ``<yaml.path> (line N): message (got value)``, with
passwords redacted; keys written twice are refused. Public API: ``HistorianMapping``,
``SignalConfig``, ``TableConfig``, ``load_mapping``, ``parse_mapping``, ``parse_duration``.
"""

from __future__ import annotations

import math
import re
from datetime import timedelta
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AllowInfNan,
    BeforeValidator,
    ConfigDict,
    Field,
    model_validator,
)

from adapters.historian_sql.connection import has_password, redact
from prosumer_daemon.yamlconfig import (
    Loc,
    Problem,
    StrictModel,
    YamlDocument,
    document,
    read_yaml,
    validate,
)

_UNITS = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(s|sec|min|m|h|d)?\s*$")
_SECONDS = {None: 1, "s": 1, "sec": 1, "min": 60, "m": 60, "h": 3600, "d": 86400}
_IDENT = r"^[A-Za-z_][A-Za-z0-9_$]*$"


def parse_duration(value: Any) -> timedelta:
    """``900``, ``"90s"``, ``"15min"``, ``"2h"``, ``"1d"`` → ``timedelta`` (must be > 0)."""
    if isinstance(value, timedelta):
        seconds = value.total_seconds()
    elif isinstance(value, bool):
        raise ValueError("expected a duration such as 15min")
    elif isinstance(value, int | float):
        seconds = float(value)
    elif isinstance(value, str) and (m := _UNITS.match(value)):
        seconds = float(m.group(1)) * _SECONDS[m.group(2)]
    else:
        raise ValueError("expected a duration: seconds or text such as 90s, 15min, 2h, 1d")
    if not math.isfinite(seconds) or seconds <= 0:
        raise ValueError("a duration must be > 0")
    return timedelta(seconds=seconds)


Duration = Annotated[timedelta, BeforeValidator(parse_duration)]
Num = Annotated[float, AllowInfNan(False)]
Ident = Annotated[str, Field(pattern=_IDENT, max_length=128)]

# canonical unit by name suffix → {source unit: (factor, offset)}
_CANONICAL = {
    "_w_per_m2": ("W/m2", {"W/m2": (1.0, 0.0), "kW/m2": (1000.0, 0.0)}),
    "_kwh": ("kWh", {"kWh": (1.0, 0.0), "Wh": (0.001, 0.0), "MWh": (1000.0, 0.0)}),
    "_kw": ("kW", {"kW": (1.0, 0.0), "W": (0.001, 0.0), "MW": (1000.0, 0.0)}),
    "_pct": ("%", {"%": (1.0, 0.0), "fraction": (100.0, 0.0)}),
    "_c": ("degC", {"degC": (1.0, 0.0), "K": (1.0, -273.15), "degF": (5 / 9, -160 / 9)}),
    "_l": ("L", {"L": (1.0, 0.0), "m3": (1000.0, 0.0)}),
}


def canonical_unit(signal: str) -> tuple[str, dict[str, tuple[float, float]]] | None:
    """The canonical unit a signal name implies and the source units convertible to it."""
    base = signal.split(".", 1)[0]
    for suffix, spec in _CANONICAL.items():
        if base.endswith(suffix):
            return spec
    return None


class ConnectionConfig(StrictModel):
    """Where the database is; the URL here (if any) must not carry a password."""

    url: str | None = None
    url_env: Ident = "PROSUMER_HISTORIAN_URL"
    password_env: Ident = "PROSUMER_HISTORIAN_PASSWORD"
    credentials_env: Ident = "PROSUMER_HISTORIAN_CREDENTIALS"
    connect_timeout_s: Annotated[Num, Field(gt=0, le=120)] = 5.0


class AuditConfig(ConnectionConfig):
    """The audit store: usually a local SQLite file, since the historian is often read-only."""

    url_env: Ident = "PROSUMER_AUDIT_URL"
    password_env: Ident = "PROSUMER_AUDIT_PASSWORD"
    credentials_env: Ident = "PROSUMER_AUDIT_CREDENTIALS"
    table: Ident = "prosumer_audit"
    retention_days: Annotated[Num, Field(gt=0)] | None = None


class TableConfig(StrictModel):
    """One historian table, long (time, tag, value) or wide (time, one column per signal)."""

    model_config = ConfigDict(populate_by_name=True)  # db_schema= as well as YAML's schema:
    name: Ident
    db_schema: Ident | None = Field(None, alias="schema")
    layout: Literal["long", "wide"]
    time_column: Ident = "ts"
    time_type: Literal["timestamp", "timestamptz", "iso_text"] = "timestamp"
    tag_column: Ident = "tag"
    value_column: Ident = "value"
    tag_type: Literal["text", "integer"] = "text"
    lookback: Duration | None = None
    max_rows: Annotated[int, Field(ge=1, le=1_000_000)] = 5000


class FlatlineConfig(StrictModel):
    """Flat-lined: the same value (within ``tolerance``) for ``samples`` samples or ``duration``."""

    samples: Annotated[int, Field(ge=2, le=10_000)] | None = None
    duration: Duration | None = None
    tolerance: Annotated[Num, Field(ge=0)] = 0.0

    @model_validator(mode="after")
    def _one_criterion(self) -> FlatlineConfig:
        if self.samples is None and self.duration is None:
            raise ValueError("give samples, duration or both")
        return self


class SignalConfig(StrictModel):
    """Where one logical signal lives and how it is checked (limits in canonical units)."""

    table: str
    tag: str | int | None = None
    column: Ident | None = None
    unit: str | None = None
    scale: Num = 1.0
    offset: Num = 0.0
    max_age: Duration
    min: Num | None = None
    max: Num | None = None
    boolean: bool = False
    flatline: FlatlineConfig | None = None

    @model_validator(mode="after")
    def _limits(self) -> SignalConfig:
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"min {self.min} > max {self.max}")
        if self.scale == 0:
            raise ValueError("scale must not be 0")
        return self

    def factor_offset(self, name: str) -> tuple[float, float]:
        """``(a, b)`` with canonical = a · raw + b."""
        ua, ub = 1.0, 0.0
        if self.unit is not None:
            spec = canonical_unit(name)
            ua, ub = spec[1][self.unit] if spec else (1.0, 0.0)
        return self.scale * ua, self.offset * ua + ub


class HistorianMapping(StrictModel):
    """The whole mapping file; ``signals`` keys are the controller's logical signal names."""

    version: Literal[1] = 1
    connection: ConnectionConfig = ConnectionConfig()
    future_tolerance: Duration = timedelta(seconds=60)
    tables: dict[str, TableConfig]
    signals: dict[str, SignalConfig]
    audit: AuditConfig | None = None

    def lookback(self, table_key: str) -> timedelta:
        """How far back ``latest`` reads a table: the table's ``lookback``, else the longest of
        2 · max_age and max_age + flat-line duration over its signals (at least 1 h)."""
        table = self.tables[table_key]
        if table.lookback is not None:
            return table.lookback
        out = timedelta(hours=1)
        for sig in self.signals.values():
            if sig.table == table_key:
                flat = sig.flatline.duration if sig.flatline and sig.flatline.duration else None
                out = max(out, 2 * sig.max_age, sig.max_age + (flat or timedelta(0)))
        return out


def cross_problems(mapping: HistorianMapping) -> list[Problem]:
    """Checks that span sections: tables exist, tag vs column by layout, units by name."""
    problems = []
    for name, sig in mapping.signals.items():
        where = ("signals", name)
        table = mapping.tables.get(sig.table)
        if table is None:
            problems.append(Problem((*where, "table"), "unknown table; defined: "
                                    f"{', '.join(mapping.tables) or 'none'}", sig.table))
            continue
        if table.layout == "long" and (sig.tag is None or sig.column is not None):
            problems.append(Problem(where, f"table {sig.table!r} is long: give tag, not column"))
        if table.layout == "wide" and (sig.column is None or sig.tag is not None):
            problems.append(Problem(where, f"table {sig.table!r} is wide: give column, not tag"))
        if table.layout == "wide" and sig.column == table.time_column:
            problems.append(Problem((*where, "column"), "is the time column", sig.column))
        if table.layout == "long" and table.tag_type == "integer" and sig.tag is not None \
                and not isinstance(sig.tag, int):
            problems.append(Problem((*where, "tag"), f"table {sig.table!r} has integer tags",
                                    sig.tag))
        if sig.unit is not None:
            spec = canonical_unit(name)
            if spec is None:
                problems.append(Problem((*where, "unit"), "the signal name implies no canonical "
                                        "unit; use scale/offset instead", sig.unit))
            elif sig.unit not in spec[1]:
                problems.append(Problem((*where, "unit"), f"unknown unit for {spec[0]}; "
                                        f"allowed: {', '.join(spec[1])}", sig.unit))
    return problems


# --- loading ---------------------------------------------------------------------------------


def _secret_urls(data: Any, loc: Loc = ()) -> list[Problem]:
    """Every string in ``data`` that holds a URL with a password (shown redacted)."""
    found = []
    if isinstance(data, dict):
        for key, value in data.items():
            found += _secret_urls(value, (*loc, str(key)))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            found += _secret_urls(value, (*loc, i))
    elif isinstance(data, str) and has_password(data):
        found.append(Problem(loc, "contains a URL with a password; put the password in "
                             "$PROSUMER_HISTORIAN_PASSWORD or a credentials file, never in YAML",
                             data))
    return found


def _validate(doc: YamlDocument) -> HistorianMapping:
    return validate(doc, HistorianMapping, "historian mapping",
                    problems=_secret_urls(doc.data), checks=cross_problems)


def parse_mapping(data: Any, source: str = "<dict>") -> HistorianMapping:
    """Validate a loaded mapping; ``ConfigError`` lists every problem with its YAML path."""
    return _validate(document(data, source, redact=redact))


def load_mapping(path: str | Path) -> HistorianMapping:
    """Read and validate the historian mapping YAML file (problems with their line numbers)."""
    return _validate(read_yaml(path, redact=redact))
