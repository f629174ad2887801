"""Pydantic models of the OpenADR 3.1.0 objects the VEN reads, with only the fields it uses.

Whatever else a VTN sends is ignored (``extra="ignore"``); what is used is validated (ids by
the spec's ``objectID`` pattern, times RFC 3339 with an offset). ``modificationNumber`` is not
in 3.1.0: it is read when a VTN adds it (see :func:`.mapping.event_revision`). Pure: no IO.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field

ObjectId = Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[a-zA-Z0-9_-]*$")]


class _Obj(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)


class IntervalPeriod(_Obj):
    start: str | None = None
    duration: str | None = None
    randomizeStart: str | None = None


class ValuesMap(_Obj):
    type: str = Field(min_length=1, max_length=128)
    values: list[Any]


class Interval(_Obj):
    id: int
    intervalPeriod: IntervalPeriod | None = None
    payloads: list[ValuesMap]


class PayloadDescriptor(_Obj):
    payloadType: str
    units: str | None = None


class ReportDescriptor(_Obj):
    payloadType: str


class Event(_Obj):
    id: ObjectId
    programID: ObjectId
    eventName: str | None = None
    createdDateTime: AwareDatetime
    modificationDateTime: AwareDatetime
    modificationNumber: int | None = Field(default=None, ge=0)  # not in 3.1.0
    targets: list[str] | None = None
    payloadDescriptors: list[PayloadDescriptor] | None = None
    reportDescriptors: list[ReportDescriptor] | None = None
    intervalPeriod: IntervalPeriod | None = None
    intervals: list[Interval] | None = None


class Program(_Obj):
    id: ObjectId
    programName: str
    payloadDescriptors: list[dict] | None = None


class Ven(_Obj):
    id: ObjectId
    venName: str
    targets: list[str] | None = None


class Resource(_Obj):
    id: ObjectId
    resourceName: str
    venID: ObjectId | None = None
    targets: list[str] | None = None


class Subscription(_Obj):
    id: ObjectId
    clientName: str
    programID: str | None = None
    objectOperations: list[dict]


class AuthServerInfo(_Obj):
    tokenURL: str


class TokenResponse(_Obj):
    access_token: str = Field(min_length=1, max_length=4096, repr=False)
    token_type: str
    expires_in: int | None = Field(default=None, ge=0)

    def __repr__(self) -> str:  # never show the token
        return f"TokenResponse(token_type={self.token_type!r}, expires_in={self.expires_in})"
