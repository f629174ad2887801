"""Versioned DSO ⇄ building messages (pydantic v2), their JSON Schema and a safe parser.

Conventions (DESIGN §3, §5; sketch ``design/flex-messages.sketch.*.json``):

* Every message has ``type`` (the discriminator), ``schema_version`` (:data:`SCHEMA_VERSION`),
  ``message_id`` (UUID), ``sent_at``, an optional ``sender`` and the ``site_id``.
* Times are RFC 3339 / ISO 8601 with an explicit offset (OpenADR 3 style); a naive time is
  rejected, every time is normalised to UTC. Durations (``resolution``) are ISO 8601 (``PT15M``).
* Units are in the field names (kW, kWh, h); signs are the paper's: consumption positive. A power
  ``power_kw`` is the *absolute* aggregate power of all assets except the uncontrolled loads.
* Lifecycle states follow S2 (``FlexActivationStatus``); ``(request_id, revision)`` is the
  idempotency key and a higher revision replaces a lower one (USEF/UFTP).
* Arrays on the envelope's grid of N steps: per-step series have N entries, cumulative energies
  N + 1 (at the step boundaries, first 0 at ``valid_from``), ``bands[i][j] = [lo_kw, hi_kw]`` is the
  constant-power band for a start at boundary i held j + 1 steps (see :mod:`.bands`).
* Every number is finite. Business checks (alignment to the 15-min grid, lead time, horizon) are
  *not* validation errors: such requests parse and are answered ``REJECTED`` with a reason code.

:func:`prosumer_daemon.flex.wire.parse_message` turns raw JSON (bytes, str or an
already-decoded dict) into the right model or raises :class:`~prosumer_daemon.errors.InputError`
naming the field and value; it never lets another exception escape.
:func:`~prosumer_daemon.flex.wire.export_schema` writes the JSON Schema of all messages
(regenerate the committed file with ``python -m prosumer_daemon.flex.wire``).
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Literal
from uuid import UUID, uuid4

from pydantic import (
    AfterValidator,
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    NonNegativeInt,
    ValidationInfo,
    field_validator,
    model_validator,
)

SCHEMA_VERSION = "1.0"
SCHEMA_PATH = Path(__file__).parent / "schema" / "flex-messages.v1.schema.json"
MAX_STEPS = 288
MAX_STEP_H = 24.0  # an envelope step longer than a day is not a control step
"""At most three days of 15-min steps in one envelope or report."""
MAX_MESSAGE_BYTES = 4_000_000

_TOL = 1e-6  # [kW] / [kWh] slack for orderings that rounding may blur
_TIME_TOL = timedelta(milliseconds=1)


def _to_utc(value: datetime) -> datetime:
    return value.astimezone(UTC)


UtcDatetime = Annotated[AwareDatetime, AfterValidator(_to_utc)]
"""An ISO 8601 time with an explicit offset, normalised to UTC."""
Id = Annotated[str, Field(min_length=1, max_length=128)]
REASON_MAX = 512  # characters of a reason text (the schema's limit)
Text = Annotated[str, Field(max_length=REASON_MAX)]


def cut_reason(text: str) -> str:
    """A reason text cut to the schema's limit (with an ellipsis when cut)."""
    text = str(text)
    return text if len(text) <= REASON_MAX else text[:REASON_MAX - 1] + "…"


class ReasonCode(StrEnum):
    """Why a request was rejected or an activation stopped (USEF/UFTP-like)."""

    OUTSIDE_ENVELOPE = "OUTSIDE_ENVELOPE"
    POWER_LIMIT = "POWER_LIMIT"
    ENVELOPE_UNKNOWN = "ENVELOPE_UNKNOWN"
    ENVELOPE_EXPIRED = "ENVELOPE_EXPIRED"
    NOT_ALIGNED = "NOT_ALIGNED"
    OUTSIDE_HORIZON = "OUTSIDE_HORIZON"
    LEAD_TIME_TOO_SHORT = "LEAD_TIME_TOO_SHORT"
    OVERLAPS_ACTIVE_REQUEST = "OVERLAPS_ACTIVE_REQUEST"
    LOCAL_CONSTRAINT = "LOCAL_CONSTRAINT"
    DUPLICATE_CONFLICT = "DUPLICATE_CONFLICT"
    SUPERSEDED = "SUPERSEDED"              # an older revision than one already answered
    ALREADY_REVOKED = "ALREADY_REVOKED"    # the request was revoked before
    ALREADY_FINISHED = "ALREADY_FINISHED"  # the request's window has ended
    UNKNOWN_REQUEST = "UNKNOWN_REQUEST"    # a revocation of a request the building never had
    BUSY = "BUSY"                          # the inbox is full; send again later
    INTERNAL_ERROR = "INTERNAL_ERROR"      # the building failed on this message
    MALFORMED = "MALFORMED"
    UNAUTHORIZED = "UNAUTHORIZED"
    WRONG_SITE = "WRONG_SITE"


class ActivationState(StrEnum):
    """Lifecycle of an accepted request (S2 InstructionStatus-like)."""

    SCHEDULED = "SCHEDULED"
    STARTED = "STARTED"
    SUCCEEDED = "SUCCEEDED"
    PARTIALLY_SUCCEEDED = "PARTIALLY_SUCCEEDED"
    ABORTED = "ABORTED"
    REVOKED = "REVOKED"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Party(_Model):
    role: Literal["BUILDING", "DSO", "AGGREGATOR"]
    id: Id


def _require_header(schema: dict[str, Any]) -> None:
    """On the wire ``type`` and ``schema_version`` are required (Python may omit them)."""
    required = schema.setdefault("required", [])
    for key in ("schema_version", "type"):
        if key not in required:
            required.insert(0, key)


class _Message(_Model):
    model_config = ConfigDict(json_schema_extra=_require_header)

    schema_version: Literal["1.0"] = SCHEMA_VERSION
    message_id: UUID = Field(default_factory=uuid4, description="unique per transmission")
    sent_at: UtcDatetime
    sender: Party | None = None
    site_id: Id = Field(description="grid connection point, e.g. EAN18 metering point id")


# ---------------------------------------------------------------------------------------------
# FlexEnvelope


class Step(_Model):
    """One step of the envelope's grid: its start and length [h]."""

    start: UtcDatetime
    dt_h: float = Field(gt=0, le=MAX_STEP_H)


class EnergyBounds(_Model):
    """Cumulative energy bounds [kWh] at the N + 1 step boundaries, first entry 0."""

    upper_kwh: list[float] = Field(min_length=2, max_length=MAX_STEPS + 1)
    lower_kwh: list[float] = Field(min_length=2, max_length=MAX_STEPS + 1)

    @model_validator(mode="after")
    def _consistent(self) -> EnergyBounds:
        if len(self.upper_kwh) != len(self.lower_kwh):
            raise ValueError(
                f"upper_kwh has {len(self.upper_kwh)} entries but lower_kwh "
                f"{len(self.lower_kwh)}"
            )
        for name, arr in (("upper_kwh", self.upper_kwh), ("lower_kwh", self.lower_kwh)):
            if abs(arr[0]) > _TOL:
                raise ValueError(f"{name}[0] = {arr[0]} must be 0 (cumulative from valid_from)")
        for k, (up, low) in enumerate(zip(self.upper_kwh, self.lower_kwh, strict=True)):
            if low > up + _TOL:
                raise ValueError(f"lower_kwh[{k}] = {low} exceeds upper_kwh[{k}] = {up}")
        return self


class PowerLimits(_Model):
    """Per-step aggregate power limits [kW] (N each)."""

    min: list[float] = Field(min_length=1, max_length=MAX_STEPS)
    max: list[float] = Field(min_length=1, max_length=MAX_STEPS)

    @model_validator(mode="after")
    def _consistent(self) -> PowerLimits:
        if len(self.min) != len(self.max):
            raise ValueError(f"min has {len(self.min)} entries but max {len(self.max)}")
        for k, (lo, hi) in enumerate(zip(self.min, self.max, strict=True)):
            if lo > hi + _TOL:
                raise ValueError(f"min[{k}] = {lo} exceeds max[{k}] = {hi}")
        return self


class Grid(_Model):
    """Classic grid form: ``max_duration_steps[i][l]`` = f(τ_i, power_levels_kw[l]) in steps."""

    power_levels_kw: list[float] = Field(min_length=1, max_length=1000)
    max_duration_steps: list[list[NonNegativeInt]]

    @field_validator("power_levels_kw")
    @classmethod
    def _increasing(cls, value: list[float]) -> list[float]:
        for k in range(1, len(value)):
            if value[k] <= value[k - 1]:
                raise ValueError(
                    f"power levels must increase strictly: [{k - 1}] = {value[k - 1]}, "
                    f"[{k}] = {value[k]}"
                )
        return value

    @field_validator("max_duration_steps")
    @classmethod
    def _rows(cls, value: list[list[int]], info: ValidationInfo) -> list[list[int]]:
        levels = info.data.get("power_levels_kw")
        if levels is not None:
            for i, row in enumerate(value):
                if len(row) != len(levels):
                    raise ValueError(
                        f"row [{i}] has {len(row)} entries, expected one per power level "
                        f"({len(levels)})"
                    )
        return value


class BoundsClamped(_Model):
    """Whether a bound crossed the baseline and was clamped to it (DESIGN §5), and where."""

    clamped: bool = False
    boundaries: list[NonNegativeInt] = Field(
        default_factory=list, description="boundary indices (0..N) where a bound was clamped"
    )

    @model_validator(mode="after")
    def _consistent(self) -> BoundsClamped:
        if self.clamped != bool(self.boundaries):
            raise ValueError(
                f"clamped = {self.clamped} contradicts boundaries = {self.boundaries}"
            )
        return self


class FlexEnvelope(_Message):
    """The building's self-reported flexibility on the DSO's grid (N steps from valid_from)."""

    type: Literal["FlexEnvelope"] = "FlexEnvelope"
    envelope_id: UUID
    sequence: NonNegativeInt = Field(description="monotonic per site; higher supersedes lower")
    supersedes: UUID | None = None
    valid_from: UtcDatetime = Field(description="t0: start of step 0; cumulative energies from t0")
    valid_until: UtcDatetime = Field(description="last moment a new request may reference this")
    resolution: timedelta = Field(description="alignment grid, ISO 8601 duration (PT15M)")
    min_lead_time: timedelta | None = Field(
        default=None, description="a request's window_start must be ≥ its arrival + this"
    )
    sign_convention: Literal["IMPORT_POSITIVE"] = "IMPORT_POSITIVE"
    power_reference: Literal["ABSOLUTE"] = "ABSOLUTE"
    trajectory_independent: bool = Field(
        default=False,
        description="false: bounds from min/max solves; not every trajectory inside is feasible",
    )
    steps: list[Step] = Field(min_length=1, max_length=MAX_STEPS)
    baseline_kw: list[float] = Field(description="the plan's aggregate power per step (N)")
    energy_bounds: EnergyBounds
    power_limits_kw: PowerLimits
    bands: list[list[tuple[float, float]]] = Field(
        description="bands[i][j] = [lo_kw, hi_kw] for a start at boundary i held j + 1 steps; "
        "row i ends at its last non-empty band"
    )
    grid: Grid | None = None
    bounds_clamped: BoundsClamped = Field(default_factory=BoundsClamped)
    accepted_requests: list[UUID] = Field(
        default_factory=list, description="commitments already folded into this envelope"
    )

    @field_validator("valid_until")
    @classmethod
    def _after_valid_from(cls, value: datetime, info: ValidationInfo) -> datetime:
        start = info.data.get("valid_from")
        if start is not None and value <= start:
            raise ValueError(f"valid_until {value.isoformat()} is not after valid_from "
                             f"{start.isoformat()}")
        return value

    @field_validator("resolution", "min_lead_time")
    @classmethod
    def _positive(cls, value: timedelta | None, info: ValidationInfo) -> timedelta | None:
        if value is not None and (value < timedelta(0) or
                                  (info.field_name == "resolution" and value == timedelta(0))):
            raise ValueError(f"{info.field_name} {value} must be positive")
        return value

    @field_validator("steps")
    @classmethod
    def _contiguous(cls, value: list[Step], info: ValidationInfo) -> list[Step]:
        start = info.data.get("valid_from")
        if start is not None and abs(value[0].start - start) > _TIME_TOL:
            raise ValueError(f"steps[0].start {value[0].start.isoformat()} is not valid_from "
                             f"{start.isoformat()}")
        resolution = info.data.get("resolution")
        for k, step in enumerate(value):
            if resolution:
                ratio = timedelta(hours=step.dt_h) / resolution
                if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
                    raise ValueError(
                        f"steps[{k}].dt_h = {step.dt_h} is not a multiple of the resolution "
                        f"{resolution}"
                    )
            if k + 1 < len(value):
                expected = step.start + timedelta(hours=step.dt_h)
                if abs(value[k + 1].start - expected) > _TIME_TOL:
                    raise ValueError(
                        f"steps[{k + 1}].start {value[k + 1].start.isoformat()} does not follow "
                        f"steps[{k}] (expected {expected.isoformat()})"
                    )
        return value

    @field_validator("baseline_kw")
    @classmethod
    def _n_baseline(cls, value: list[float], info: ValidationInfo) -> list[float]:
        _expect_len(value, _n(info), "one per step")
        return value

    @field_validator("energy_bounds")
    @classmethod
    def _n_bounds(cls, value: EnergyBounds, info: ValidationInfo) -> EnergyBounds:
        n = _n(info)
        if n is not None:
            _expect_len(value.upper_kwh, n + 1, "N + 1 boundaries", "upper_kwh")
        return value

    @field_validator("power_limits_kw")
    @classmethod
    def _n_limits(cls, value: PowerLimits, info: ValidationInfo) -> PowerLimits:
        _expect_len(value.min, _n(info), "one per step", "min")
        return value

    @field_validator("bands")
    @classmethod
    def _well_formed(cls, value: list[list[tuple[float, float]]], info: ValidationInfo):
        n = _n(info)
        _expect_len(value, n, "one row per start step")
        for i, row in enumerate(value):
            if n is not None and len(row) > n - i:
                raise ValueError(f"bands[{i}] has {len(row)} entries; at most {n - i} fit")
            for j, (lo, hi) in enumerate(row):
                if lo > hi:
                    raise ValueError(f"bands[{i}][{j}] = [{lo}, {hi}]: lo exceeds hi")
                if j and (lo < row[j - 1][0] - _TOL or hi > row[j - 1][1] + _TOL):
                    raise ValueError(
                        f"bands[{i}][{j}] = [{lo}, {hi}] is wider than bands[{i}][{j - 1}] = "
                        f"[{row[j - 1][0]}, {row[j - 1][1]}]; bands must shrink with j"
                    )
        return value

    @field_validator("grid")
    @classmethod
    def _n_grid(cls, value: Grid | None, info: ValidationInfo) -> Grid | None:
        n = _n(info)
        if value is not None and n is not None:
            _expect_len(value.max_duration_steps, n, "one row per start step",
                        "max_duration_steps")
            for i, row in enumerate(value.max_duration_steps):
                for level, k in enumerate(row):
                    if k > n - i:
                        raise ValueError(
                            f"max_duration_steps[{i}][{level}] = {k} runs past the horizon "
                            f"(at most {n - i})"
                        )
        return value

    @field_validator("bounds_clamped")
    @classmethod
    def _n_clamped(cls, value: BoundsClamped, info: ValidationInfo) -> BoundsClamped:
        n = _n(info)
        if n is not None and any(b > n for b in value.boundaries):
            raise ValueError(f"boundaries {value.boundaries} exceed N = {n}")
        return value


def _n(info: ValidationInfo) -> int | None:
    steps = info.data.get("steps")
    return None if steps is None else len(steps)


def _expect_len(value: list, n: int | None, what: str, name: str = "") -> None:
    if n is not None and len(value) != n:
        label = f"{name} " if name else ""
        raise ValueError(f"{label}has {len(value)} entries, expected {n} ({what})")


# ---------------------------------------------------------------------------------------------
# Requests and answers


class FlexRequest(_Message):
    """The DSO asks for the constant absolute aggregate power ``power_kw`` over a window
    (``kind`` POWER), or caps the grid connection's import or export at ``power_kw`` over it
    (``IMPORT_LIMIT`` / ``EXPORT_LIMIT``: a limit, not a target; OpenADR 3's capacity limits)."""

    type: Literal["FlexRequest"] = "FlexRequest"
    request_id: UUID = Field(description="idempotency key chosen by the DSO")
    revision: int = Field(ge=1, description="a higher revision replaces the previous one")
    envelope_id: UUID | None = Field(default=None, description="the envelope the DSO relied on")
    window_start: UtcDatetime
    window_end: UtcDatetime
    kind: Literal["POWER", "IMPORT_LIMIT", "EXPORT_LIMIT"] = Field(
        default="POWER", description="POWER: hold power_kw; IMPORT_LIMIT / EXPORT_LIMIT: keep "
                                     "the grid import / export at most power_kw")
    power_kw: float = Field(description="POWER: absolute aggregate power of all assets except "
                                        "uncontrolled loads, consumption positive; a limit: "
                                        "the grid import or export cap, ≥ 0")
    tolerance_kw: float | None = Field(default=None, ge=0,
                                       description="per-interval tracking tolerance")

    @model_validator(mode="after")
    def _limit_not_negative(self) -> FlexRequest:
        if self.kind != "POWER" and self.power_kw < 0:
            raise ValueError(f"power_kw = {self.power_kw} is negative; an {self.kind} is a cap "
                             "on the grid power, ≥ 0")
        return self

    @field_validator("window_end")
    @classmethod
    def _after_start(cls, value: datetime, info: ValidationInfo) -> datetime:
        start = info.data.get("window_start")
        if start is not None and value <= start:
            raise ValueError(f"window_end {value.isoformat()} is not after window_start "
                             f"{start.isoformat()}")
        return value


class Feasible(_Model):
    """What the building could do at the requested start, so the DSO can re-ask."""

    start: UtcDatetime = Field(description="the requested window_start")
    band_steps: int | None = Field(
        default=None, ge=1,
        description="hold length [steps] the band refers to (the requested one when feasible)")
    power_lo_kw: float | None = None
    power_hi_kw: float | None = None
    max_duration_steps: NonNegativeInt = Field(description="f(τ_s, P) at the requested power")
    max_duration_h: float = Field(ge=0, description="f(τ_s, P) [h]")

    @model_validator(mode="after")
    def _band(self) -> Feasible:
        given = [x is not None for x in (self.band_steps, self.power_lo_kw, self.power_hi_kw)]
        if any(given) and not all(given):
            raise ValueError("band_steps, power_lo_kw and power_hi_kw go together: got "
                             f"{self.band_steps}, {self.power_lo_kw}, {self.power_hi_kw}")
        if all(given) and self.power_lo_kw > self.power_hi_kw:
            raise ValueError(f"power_lo_kw = {self.power_lo_kw} exceeds power_hi_kw = "
                             f"{self.power_hi_kw}")
        return self


class FlexRequestResponse(_Message):
    """ACCEPTED or REJECTED (with a reason code) for one (request_id, revision)."""

    type: Literal["FlexRequestResponse"] = "FlexRequestResponse"
    request_id: UUID
    revision: int = Field(ge=1)
    result: Literal["ACCEPTED", "REJECTED"]
    reason_code: ReasonCode | None = Field(default=None, validate_default=True,
                                           description="required iff REJECTED")
    reason: Text = Field(default="", description="human-readable explanation")
    envelope_id: UUID | None = Field(default=None, description="the envelope evaluated against")
    envelope_sequence: NonNegativeInt | None = None
    feasible: Feasible | None = None
    committed_baseline_kw: list[float] | None = Field(
        default=None, max_length=MAX_STEPS,
        description="frozen baseline per 15 min over the window and rebound horizon")

    @field_validator("reason_code")
    @classmethod
    def _with_result(cls, value: ReasonCode | None, info: ValidationInfo):
        result = info.data.get("result")
        if result == "REJECTED" and value is None:
            raise ValueError("reason_code is required when result is 'REJECTED'")
        if result == "ACCEPTED" and value is not None:
            raise ValueError(f"reason_code {value.value!r} is not allowed when result is "
                             "'ACCEPTED'")
        return value


class FlexRequestRevocation(_Message):
    """The DSO withdraws a request (a pending or an accepted one)."""

    type: Literal["FlexRequestRevocation"] = "FlexRequestRevocation"
    request_id: UUID
    revision: int = Field(ge=1)
    reason: Text = ""


class IntervalStatus(_Model):
    start: UtcDatetime
    target_kw: float
    measured_kw: float


class FlexActivationStatus(_Message):
    """Lifecycle update of an accepted request."""

    type: Literal["FlexActivationStatus"] = "FlexActivationStatus"
    request_id: UUID
    revision: int = Field(ge=1)
    status: ActivationState
    status_time: UtcDatetime
    reason_code: ReasonCode | None = None
    reason: Text = ""
    last_interval: IntervalStatus | None = None


class DeliveryInterval(_Model):
    """One settlement interval (15 min).

    ``requested_kw`` is the absolute requested power P, ``measured_kw`` the measured mean
    aggregate power, ``delivered_kw = measured_kw − baseline_kw`` the flexibility delivered and
    ``deficiency_kw = max(0, |requested_kw − measured_kw| − tolerance_kw) ≥ 0``. In rebound
    intervals (after the window) ``requested_kw`` is the baseline.
    """

    start: UtcDatetime
    baseline_kw: float
    requested_kw: float
    measured_kw: float
    delivered_kw: float
    deficiency_kw: float = Field(ge=0)
    quality: Literal["DIRECT_READ", "ESTIMATED", "MISSING"] = "DIRECT_READ"


class DeliverySummary(_Model):
    requested_kwh: float = Field(description="Σ (requested_kw − baseline_kw)·Δt over the window")
    delivered_kwh: float = Field(description="Σ delivered_kw·Δt over the window")
    deficiency_kwh: float = Field(ge=0, description="Σ deficiency_kw·Δt over the window")
    rebound_kwh: float | None = Field(default=None,
                                      description="Σ (measured − baseline)·Δt after the window")
    performance_ratio: float | None = None
    emission_delta_kg: float | None = Field(
        default=None, description="Σ (measured − baseline)·Δt·CI over window and rebound [kg "
        "CO₂-eq] at the planned carbon intensity: what the delivery cost in emissions against "
        "the committed baseline (positive: more)")


class FlexDeliveryReport(_Message):
    """Measured delivery of one request per interval, with rebound intervals and a summary."""

    type: Literal["FlexDeliveryReport"] = "FlexDeliveryReport"
    request_id: UUID
    revision: int = Field(ge=1)
    envelope_id: UUID | None = None
    meter_id: Id | None = None
    resolution: timedelta = Field(description="interval length, ISO 8601 duration (PT15M)")
    intervals: list[DeliveryInterval] = Field(min_length=1, max_length=MAX_STEPS)
    rebound_intervals: list[DeliveryInterval] = Field(default_factory=list,
                                                      max_length=MAX_STEPS)
    summary: DeliverySummary

    @field_validator("resolution")
    @classmethod
    def _positive(cls, value: timedelta) -> timedelta:
        if value <= timedelta(0):
            raise ValueError(f"resolution {value} must be positive")
        return value

    @field_validator("intervals", "rebound_intervals")
    @classmethod
    def _contiguous(cls, value: list[DeliveryInterval], info: ValidationInfo):
        resolution = info.data.get("resolution")
        if resolution is None or not value:
            return value
        if info.field_name == "rebound_intervals":
            intervals = info.data.get("intervals")
            if intervals:
                end = intervals[-1].start + resolution
                if value[0].start < end - _TIME_TOL:
                    raise ValueError(f"[0].start {value[0].start.isoformat()} is before the "
                                     f"end of the window {end.isoformat()}")
        for k in range(1, len(value)):
            expected = value[k - 1].start + resolution
            if abs(value[k].start - expected) > _TIME_TOL:
                raise ValueError(f"[{k}].start {value[k].start.isoformat()} does not follow "
                                 f"[{k - 1}] by the resolution (expected {expected.isoformat()})")
        return value
