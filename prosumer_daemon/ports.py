"""Ports: the protocols the core uses to reach the outside world. Adapters implement them; only
the composition root (``app.py``) wires an adapter to a port. Plain typing, no IO here.

Values crossing a port are in the canonical units of DESIGN §3 (kW, kWh, °C, %, UTC datetimes);
adapters convert (scale, word order, engineering units) at the edge.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Protocol, runtime_checkable

from prosumer_daemon.domain.signals import EvSession
from prosumer_daemon.errors import ProsumerError


class Clock(Protocol):
    """Time source; tests move it."""

    def now_utc(self) -> datetime: ...


# --- field devices (PLCs over OPC UA or Modbus) ------------------------------------------------


@dataclass(frozen=True)
class PointStatus:
    """The outcome for one logical point of a write or read. ``ok`` False carries ``error``."""

    point: str
    ok: bool
    value: float | bool | int | None = None
    error: str = ""


@dataclass(frozen=True)
class WriteResult:
    """A batch write with read-back: per-point status; ``verified`` when every written point read
    back equal (float32 comparison for REAL points)."""

    statuses: tuple[PointStatus, ...]
    verified: bool
    duration_s: float = 0.0

    @property
    def ok(self) -> bool:
        return all(s.ok for s in self.statuses) and self.verified


@runtime_checkable
class FieldDevice(Protocol):
    """One PLC or inverter, addressed by logical point names from a YAML point map."""

    name: str

    async def connect(self) -> None: ...

    async def close(self) -> None: ...

    async def read(self, points: Sequence[str]) -> dict[str, PointStatus]: ...

    async def write(self, values: Mapping[str, float | bool | int]) -> WriteResult:
        """Write all values as one batch (typed, no timestamps), then read back and compare."""
        ...

    @property
    def connected(self) -> bool: ...


# --- historian and audit store ----------------------------------------------------------------


@dataclass(frozen=True)
class Sample:
    """One signal's latest value with its time; ``problem`` says why it was rejected, if so."""

    signal: str
    t_utc: datetime | None
    value: float | None
    problem: str = ""

    @property
    def ok(self) -> bool:
        return not self.problem and self.value is not None


class Historian(Protocol):
    """Measurements from the building's SQL historian, by logical signal name."""

    def latest(self, signals: Sequence[str], now_utc: datetime) -> dict[str, Sample]: ...

    def history(self, signal: str, start_utc: datetime, end_utc: datetime
                ) -> list[tuple[datetime, float]]: ...


@dataclass(frozen=True)
class AuditRecord:
    """One cycle as recorded: ids, times, and JSON-serialisable payloads."""

    cycle_id: str
    t_utc: datetime
    payload: dict = field(default_factory=dict)


class AuditStore(Protocol):
    """Append-only store of cycle records that survives restarts."""

    def append(self, record: AuditRecord) -> None: ...

    def last(self, n: int = 1) -> list[AuditRecord]: ...


class WriteJournal(Protocol):
    """Write-ahead note of the write batch in progress, kept where a killed process leaves it.

    ``begin`` before the first device is written, ``written`` after each device answered,
    ``end`` once the cycle is recorded. ``interrupted`` returns what a previous process left
    between ``begin`` and ``end`` (``cycle_id``, ``t0_utc``, ``devices``, ``written``, ``values``)
    or None; an unreadable note is reported as interrupted too (with ``error``)."""

    def begin(self, cycle_id: str, t0_utc: datetime, devices: Sequence[str],
              values: Mapping[str, float | bool | int]) -> None: ...

    def written(self, device: str) -> None: ...

    def end(self) -> None: ...

    def interrupted(self) -> dict | None: ...


class StateStore(Protocol):
    """A small JSON document kept across restarts (e.g. the DSO commitments). ``load``: None
    when nothing was saved; raises ``errors.StateUnreadable`` (the document set aside) when it
    cannot be read or parsed; ``set_aside`` moves a document its reader refused out of the way
    (returns where to, or None). ``save`` raises OSError when it cannot write."""

    def load(self) -> dict | None: ...

    def save(self, doc: dict) -> None: ...

    def set_aside(self) -> str | None: ...


# --- weather and carbon-intensity forecast services ------------------------------------------


class ForecastFetchError(ProsumerError):
    """A forecast source could not deliver: ``kind`` is one of ``unreachable``, ``timeout``,
    ``http``, ``unauthorized``, ``rate_limited``, ``malformed``, ``units``, ``horizon``;
    ``retry_after_s`` (rate limits) says when to ask again. The message never carries a
    secret (no token, no header)."""

    def __init__(self, message: str, kind: str = "error", retry_after_s: float | None = None):
        super().__init__(message)
        self.kind = kind
        self.retry_after_s = retry_after_s


@dataclass(frozen=True)
class ForecastSeries:
    """One issued forecast (or observed history, ``kind="observed"``) from one source.

    ``valid_utc``: aware UTC interval starts on the 15-min grid, strictly increasing, one per
    value; ``values``: quantity name (unit in the name: ``t_amb_c``, ``ghi_w_per_m2``,
    ``ci_g_per_kwh``, ``gti_w_per_m2.<array>``) → one float per valid time, each the mean over
    its 15-min interval; ``units``: quantity → the unit as the service named it (kept for the
    record); ``issued_utc``: when the source issued it (the service's own time when it gives one,
    else the fetch time)."""

    source: str
    issued_utc: datetime
    valid_utc: tuple[datetime, ...]
    values: Mapping[str, tuple[float, ...]]
    units: Mapping[str, str] = field(default_factory=dict)
    kind: str = "forecast"
    fetched_utc: datetime | None = None

    @property
    def end_utc(self) -> datetime | None:
        """The end of the last interval (None when empty)."""
        if not self.valid_utc:
            return None
        return self.valid_utc[-1] + timedelta(minutes=15)


@runtime_checkable
class ForecastSource(Protocol):
    """A weather or carbon-intensity service (Open-Meteo, Electricity Maps, a CSV table).

    ``fetch(start_utc, horizon_h, now_utc, deadline_s)`` asks once for the forecast covering
    ``[start_utc, start_utc + horizon_h)`` and returns it resampled onto 15 min, validated
    (units, lengths, UTC, monotone times, finite values), or raises ``ForecastFetchError``;
    it never takes longer than ``deadline_s`` (timeouts and retries included). ``quantities``
    names what it provides. A source with recent observations (Electricity Maps' history) also
    has ``history(now_utc, deadline_s) -> ForecastSeries`` (``kind="observed"``)."""

    name: str
    quantities: tuple[str, ...]

    def fetch(self, start_utc: datetime, horizon_h: float, now_utc: datetime,
              deadline_s: float) -> ForecastSeries: ...


class ForecastArchive(Protocol):
    """Every issued forecast, kept by (source, quantity, issue time, valid time)."""

    def store(self, series: ForecastSeries) -> int: ...

    def rows(self, since_utc: datetime, until_utc: datetime, source: str | None = None,
             kind: str = "forecast") -> list[tuple[str, str, datetime, datetime, float]]:
        """(source, quantity, issued_utc, valid_utc, value) with valid_utc in the window."""
        ...


# --- driver input ---------------------------------------------------------------------------


class EvSchedule(Protocol):
    """The driver's EV plan: the connection windows it knows of (UTC, sorted)."""

    def sessions(self) -> list[EvSession]: ...


# --- DSO channel ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Incoming:
    """A raw message from the DSO as received (bytes or text), with where it came from."""

    source: str
    raw: bytes
    received_utc: datetime
    meta: dict = field(default_factory=dict)


class FlexChannel(Protocol):
    """How envelopes go out to the DSO and requests come in (file folder, HTTP API, …)."""

    def receive(self) -> list[Incoming]: ...

    def publish(self, message: dict) -> None: ...

    def reply(self, incoming: Incoming, message: dict) -> None: ...
