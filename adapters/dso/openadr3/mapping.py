"""OpenADR 3.1.0 objects ⇄ the building's flex messages: the pure mapping (README, "Connecting a
DSO over OpenADR 3", has the table).

In: an event's intervals on the 15-min grid → one :class:`Run` per contiguous stretch of equal
request values → a ``FlexRequest`` each (``kind`` from the payload type: the capacity limits or
the configured target type, ``power_kw`` in kW whatever the descriptor's units), or a
:class:`EventProblem` naming why the event cannot be a request. Out: reports (``reportRequest``
bodies) for the envelope, the answers, the lifecycle statuses and the delivery.

Private payload types (all prefixed ``X_FLEX_``) are listed in :data:`PRIVATE` with their
meaning. Pure: no IO, no clock (times come in as arguments).
"""

from __future__ import annotations

import math
import re
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from prosumer_daemon.flex.messages import FlexRequest, FlexRequestRevocation, cut_reason

from .models import Event

QUARTER = timedelta(minutes=15)
#: request ids are uuid5(NAMESPACE, "<vtn url>|<event id>|<id of the run's first interval>")
NAMESPACE = uuid.UUID("6f1c8a2e-3b1d-5c7e-9a41-0e2d5b7c9f13")
DEFAULT_PAYLOAD_TYPES: Mapping[str, str] = {"IMPORT_CAPACITY_LIMIT": "IMPORT_LIMIT",
                                            "EXPORT_CAPACITY_LIMIT": "EXPORT_LIMIT"}
UNITS_TO_KW = {"KW": 1.0, "W": 0.001, "MW": 1000.0}
MAX_INTERVALS = 2000
_NOW_YEAR = 1  # an intervalPeriod start of 0001-01-01 means "now" (User Guide)

ACK = "X_FLEX_ACK"
REASON_CODE = "X_FLEX_REASON_CODE"
REASON = "X_FLEX_REASON"
REQUEST = "X_FLEX_REQUEST"
EVENT_VERSION = "X_FLEX_EVENT_VERSION"
FEASIBLE_KW = "X_FLEX_FEASIBLE_KW"
MAX_DURATION_H = "X_FLEX_MAX_DURATION_H"
STATUS = "X_FLEX_STATUS"
BAND_LOW = "X_FLEX_BAND_LOW_KW"
BAND_HIGH = "X_FLEX_BAND_HIGH_KW"
ENVELOPE = "X_FLEX_ENVELOPE"
PRIVATE: Mapping[str, str] = {
    ACK: "the answer to the request in this interval: ACCEPTED or REJECTED",
    REASON_CODE: "why it was rejected (the building's reason codes: LOCAL_CONSTRAINT, "
                 "OUTSIDE_ENVELOPE, POWER_LIMIT, NOT_ALIGNED, MALFORMED, …)",
    REASON: "a human-readable explanation",
    REQUEST: "[request_id, revision]: the building's request this interval belongs to",
    EVENT_VERSION: "the event's modificationDateTime the answer refers to",
    FEASIBLE_KW: "[low, high] kW: the constant power the building could hold at the "
                 "requested start (a rejection's hint)",
    MAX_DURATION_H: "how long the requested power could be held from the requested start [h]",
    STATUS: "lifecycle of an accepted request: SCHEDULED, STARTED, SUCCEEDED, "
            "PARTIALLY_SUCCEEDED, ABORTED, REVOKED",
    BAND_LOW: "values[j]: the lowest constant power [kW] that can be held for j + 1 quarter "
              "hours from this interval's start (consumption positive)",
    BAND_HIGH: "values[j]: the highest constant power [kW] that can be held for j + 1 quarter "
               "hours from this interval's start",
    ENVELOPE: "[envelope_id, sequence, valid_until]: the envelope this report carries",
}

_DURATION = re.compile(r"^(-?)P(?=\d|T\d)(?:(\d+)Y)?(?:(\d+)M)?(?:(\d+)([DW]))?"
                       r"(?:T(?:(\d+)H)?(?:(\d+)M)?(?:(\d+(?:\.\d+)?)S)?)?$")


class EventProblem(ValueError):
    """An event that cannot be a request: ``reason`` for the DSO, ``interval_ids`` the intervals
    the rejection concerns (all of the event's that could be read)."""

    def __init__(self, reason: str, interval_ids: Sequence[int] = ()):
        super().__init__(reason)
        self.reason = reason
        self.interval_ids = tuple(interval_ids)


def parse_duration(text: str) -> timedelta:
    """An ISO 8601 duration (the spec's pattern) as a timedelta; years and months only when 0
    (they have no fixed length), ``P9999Y`` (infinity) is refused likewise."""
    m = _DURATION.match(text or "")
    if not m:
        raise ValueError(f"duration {text!r} is not ISO 8601 (e.g. PT15M)")
    sign, years, months, days, unit, hours, minutes, seconds = m.groups()
    if int(years or 0) or int(months or 0):
        raise ValueError(f"duration {text!r} has years or months (no fixed length)")
    d = timedelta(days=int(days or 0) * (7 if unit == "W" else 1), hours=int(hours or 0),
                  minutes=int(minutes or 0), seconds=float(seconds or 0))
    return -d if sign else d


def iso_duration(d: timedelta) -> str:
    s = int(round(d.total_seconds()))
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return "PT" + (f"{h}H" if h else "") + (f"{m}M" if m else "") + (f"{sec}S" if sec else "") \
        if s else "PT0S"


def iso(t: datetime) -> str:
    return t.astimezone(UTC).isoformat().replace("+00:00", "Z")


def parse_time(text: str) -> datetime:
    t = datetime.fromisoformat(text.replace("Z", "+00:00").replace("z", "+00:00"))
    if t.tzinfo is None:
        raise ValueError(f"time {text!r} has no offset")
    return t.astimezone(UTC)


@dataclass(frozen=True)
class Span:
    """One event interval on the grid: [start, end) and its request payload (if any)."""

    interval_id: int
    start: datetime
    end: datetime
    payload_type: str | None = None
    value_kw: float | None = None


@dataclass(frozen=True)
class Run:
    """Contiguous intervals with the same request: one FlexRequest, named by the id of its
    first interval (a modification that splits or extends a run keeps the run's identity)."""

    kind: str
    payload_type: str
    power_kw: float
    spans: tuple[Span, ...]

    @property
    def key(self) -> int:
        return self.spans[0].interval_id

    @property
    def start(self) -> datetime:
        return self.spans[0].start

    @property
    def end(self) -> datetime:
        return self.spans[-1].end

    def content(self) -> list:
        """What a revision changes: kind, power, window."""
        return [self.kind, round(self.power_kw, 6), iso(self.start), iso(self.end)]


def _units(event: Event, program_descriptors: Sequence[Mapping] | None, ptype: str) -> str:
    for d in event.payloadDescriptors or []:
        if d.payloadType == ptype and d.units:
            return d.units
    for d in program_descriptors or []:
        if isinstance(d, Mapping) and d.get("payloadType") == ptype and d.get("units"):
            return str(d["units"])
    return "KW"


def request_types(event: Event, payload_types: Mapping[str, str]) -> set[str]:
    return {p.type for iv in event.intervals or [] for p in iv.payloads
            if p.type in payload_types}


def is_envelope_event(event: Event, name: str | None, payload_types: Mapping[str, str]
                      ) -> bool:
    """The program's envelope event: named ``name`` when given, else one whose
    reportDescriptors ask for BASELINE and that carries no request (a capacity-limit event
    asking for a baseline report stays a request)."""
    if name is not None:
        return event.eventName == name
    return any(d.payloadType == "BASELINE" for d in event.reportDescriptors or []) and \
        not request_types(event, payload_types)


def event_revision(event: Event) -> int:
    """The revision of an event's current version. OpenADR 3.1.0 has no modificationNumber:
    when a VTN adds one, ``modificationNumber + 1``; else 1 + the whole milliseconds from
    ``createdDateTime`` to ``modificationDateTime`` (every update moves it forward)."""
    if event.modificationNumber is not None:
        return event.modificationNumber + 1
    ms = (event.modificationDateTime - event.createdDateTime) // timedelta(milliseconds=1)
    return 1 + max(0, int(ms))


def request_id(vtn_url: str, event_id: str, run_key: int) -> uuid.UUID:
    """The request id of the run whose first interval has id ``run_key``."""
    return uuid.uuid5(NAMESPACE, f"{vtn_url.rstrip('/')}|{event_id}|{run_key}")


def spans(event: Event, program_descriptors: Sequence[Mapping] | None,
          payload_types: Mapping[str, str]) -> list[Span]:
    """The event's intervals in time order with their request payload; EventProblem when an
    interval has no start, is off the 15-min grid, overlaps another, repeats an id, or its
    payload cannot be read as one number in known units.

    Times as the specification has them: an interval's own ``intervalPeriod`` (start and/or
    duration) overrides the event's; the event's start applies to the first interval and every
    interval without its own start begins where the one before it (in the list) ends; the
    event's duration applies to every interval without its own."""
    ivs = event.intervals or []
    ids = [iv.id for iv in ivs]
    if len(ivs) > MAX_INTERVALS:
        raise EventProblem(f"{len(ivs)} intervals; at most {MAX_INTERVALS}", ids)
    if len(set(ids)) != len(ids):
        raise EventProblem("interval ids repeat; each interval needs its own id (the answers "
                           "name the intervals by id)", ids)
    base = event.intervalPeriod
    out, prev_end = [], None
    kinds = request_types(event, payload_types)
    if len(kinds) > 1:
        raise EventProblem(f"the event carries several request types {sorted(kinds)}; send "
                           "one event per type", ids)
    for pos, iv in enumerate(ivs):
        where = f"interval {iv.id} (#{pos})"
        own = iv.intervalPeriod
        start_text = (own.start if own and own.start else None) or (
            base.start if base and base.start and pos == 0 else None)
        dur_text = (own.duration if own and own.duration else None) or (
            base.duration if base else None)
        try:
            start = parse_time(start_text) if start_text else prev_end
            if start is None:
                raise ValueError("has no start (neither its own nor the event's intervalPeriod)")
            if start.year == _NOW_YEAR:
                raise ValueError("starts 'now' (0001-01-01); give an absolute start on the "
                                 "15-min grid")
            if dur_text is None:
                raise ValueError("has no duration")
            dur = parse_duration(dur_text)
        except ValueError as err:
            raise EventProblem(f"{where}: {err}", ids) from None
        if dur <= timedelta(0) or dur % QUARTER or (start - start.replace(
                minute=0, second=0, microsecond=0)) % QUARTER:
            raise EventProblem(f"{where}: {iso(start)} + {dur_text} is not on the 15-min grid",
                               ids)
        ptype, value = None, None
        for p in iv.payloads:
            if p.type in payload_types:
                ptype = p.type
                if len(p.values) != 1 or isinstance(p.values[0], bool) or not isinstance(
                        p.values[0], int | float) or not math.isfinite(p.values[0]):
                    raise EventProblem(f"{where}: {p.type} needs one number, got {p.values!r}"
                                       [:300], ids)
                units = _units(event, program_descriptors, p.type)
                factor = UNITS_TO_KW.get(units.upper())
                if factor is None:
                    raise EventProblem(f"{where}: {p.type} in units {units!r}; the building "
                                       f"takes {sorted(UNITS_TO_KW)}", ids)
                value = float(p.values[0]) * factor
                if payload_types[p.type] != "POWER" and value < 0:
                    raise EventProblem(f"{where}: {p.type} = {p.values[0]} is negative; a "
                                       "capacity limit is ≥ 0", ids)
        out.append(Span(iv.id, start, start + dur, ptype, value))
        prev_end = start + dur
    out.sort(key=lambda s: s.start)
    for a, b in zip(out, out[1:], strict=False):
        if b.start < a.end:
            raise EventProblem(f"intervals {a.interval_id} and {b.interval_id} overlap", ids)
    return out


def runs(event: Event, program_descriptors: Sequence[Mapping] | None,
         payload_types: Mapping[str, str]) -> list[Run]:
    """The requests an event carries: contiguous intervals of equal value, in time order."""
    out: list[list[Span]] = []
    for s in spans(event, program_descriptors, payload_types):
        if s.payload_type is None:
            continue
        last = out[-1][-1] if out else None
        if last is not None and last.end == s.start and abs(last.value_kw - s.value_kw) < 1e-9:
            out[-1].append(s)
        else:
            out.append([s])
    return [Run(payload_types[g[0].payload_type], g[0].payload_type, g[0].value_kw, tuple(g))
            for g in out]


# --- messages to the building -------------------------------------------------------------------

def flex_request(run: Run, *, rid: uuid.UUID, revision: int, site_id: str, sent_at: datetime,
                 sender: str) -> dict:
    """The FlexRequest of one run (validated by the message model; ValueError if it fails)."""
    msg = FlexRequest(sent_at=sent_at, sender={"role": "DSO", "id": sender[:128] or "vtn"},
                      site_id=site_id, request_id=rid, revision=revision, envelope_id=None,
                      window_start=run.start, window_end=run.end, kind=run.kind,
                      power_kw=run.power_kw)
    return msg.model_dump(mode="json")


def flex_revocation(rid: str, revision: int, *, site_id: str, sent_at: datetime,
                    reason: str) -> dict:
    msg = FlexRequestRevocation(sent_at=sent_at, site_id=site_id, request_id=rid,
                                revision=revision, reason=cut_reason(reason))
    return msg.model_dump(mode="json")


# --- reports to the VTN ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ReportTarget:
    """Where a report goes: the event and its intervals ``(id, start, end)``."""

    event_id: str
    intervals: tuple[tuple[int, datetime, datetime], ...]
    version: str = ""  # the event's modificationDateTime


def _descriptor(ptype: str, units: str | None = None, reading: str | None = None) -> dict:
    d = {"objectType": "REPORT_PAYLOAD_DESCRIPTOR", "payloadType": ptype}
    if units:
        d["units"] = units
    if reading:
        d["readingType"] = reading
    return d


def _report(name: str, event_id: str, client: str, resource: str, intervals: list[dict],
            descriptors: list[dict]) -> dict:
    return {"eventID": event_id, "clientName": client, "reportName": name,
            "payloadDescriptors": descriptors,
            "resources": [{"resourceName": resource, "intervals": intervals}]}


def _interval(iid: int, start: datetime, end: datetime, payloads: list[dict]) -> dict:
    return {"id": int(iid), "intervalPeriod": {"start": iso(start),
                                               "duration": iso_duration(end - start)},
            "payloads": payloads}


_ANSWER_DESCRIPTORS = [_descriptor(t) for t in (ACK, REASON_CODE, REASON, REQUEST,
                                                EVENT_VERSION, FEASIBLE_KW, MAX_DURATION_H,
                                                STATUS)]


def ack_report(resp: Mapping[str, Any], target: ReportTarget, client: str, resource: str
               ) -> dict:
    """A FlexRequestResponse as an acknowledgement report: every interval of the request
    carries ACCEPTED/REJECTED, the reason code and text, the request and the event version."""
    common = [{"type": ACK, "values": [str(resp["result"])]}]
    if resp.get("reason_code"):
        common.append({"type": REASON_CODE, "values": [str(resp["reason_code"])]})
    if resp.get("reason"):
        common.append({"type": REASON, "values": [cut_reason(str(resp["reason"]))]})
    common.append({"type": REQUEST, "values": [str(resp["request_id"]), int(resp["revision"])]})
    if target.version:
        common.append({"type": EVENT_VERSION, "values": [target.version]})
    feas = resp.get("feasible") or {}
    if feas.get("power_lo_kw") is not None:
        common.append({"type": FEASIBLE_KW, "values": [float(feas["power_lo_kw"]),
                                                        float(feas["power_hi_kw"])]})
    if feas.get("max_duration_h") is not None:
        common.append({"type": MAX_DURATION_H, "values": [float(feas["max_duration_h"])]})
    name = f"ack:{resp['request_id']}:r{resp['revision']}:{target.version or '-'}"
    return _report(name, target.event_id, client, resource,
                   [_interval(i, s, e, common) for i, s, e in target.intervals],
                   _ANSWER_DESCRIPTORS)


def reject_report(event_id: str, intervals: Sequence[tuple[int, datetime, datetime] | int],
                  version: str, reason: str, client: str, resource: str) -> dict:
    """An event that is no usable request, answered REJECTED/MALFORMED on its intervals:
    ``(id, start, end)`` where their times could be read, else ids only (one interval id 0
    when not even ids could be read)."""
    payloads = [{"type": ACK, "values": ["REJECTED"]},
                {"type": REASON_CODE, "values": ["MALFORMED"]},
                {"type": REASON, "values": [cut_reason(reason)]}]
    if version:
        payloads.append({"type": EVENT_VERSION, "values": [version]})
    ivs = [_interval(*iv, payloads) if isinstance(iv, tuple) else
           {"id": int(iv), "payloads": payloads} for iv in intervals] or [
        {"id": 0, "payloads": payloads}]
    return _report(f"reject:{event_id}:{version or '-'}", event_id, client, resource, ivs,
                   _ANSWER_DESCRIPTORS)


def status_report(st: Mapping[str, Any], target: ReportTarget, client: str, resource: str
                  ) -> dict:
    """A FlexActivationStatus on the request's intervals."""
    payloads = [{"type": STATUS, "values": [str(st["status"])]},
                {"type": REQUEST, "values": [str(st["request_id"]), int(st["revision"])]}]
    if st.get("reason_code"):
        payloads.append({"type": REASON_CODE, "values": [str(st["reason_code"])]})
    if st.get("reason"):
        payloads.append({"type": REASON, "values": [cut_reason(str(st["reason"]))]})
    name = f"status:{st['request_id']}:r{st['revision']}:{st['status']}"
    return _report(name, target.event_id, client, resource,
                   [_interval(i, s, e, payloads) for i, s, e in target.intervals],
                   _ANSWER_DESCRIPTORS)


def delivery_report(rep: Mapping[str, Any], target: ReportTarget, client: str, resource: str
                    ) -> dict | None:
    """A FlexDeliveryReport as READING (the measured mean power [kW] per event interval,
    consumption/import positive) with DATA_QUALITY (OK, ESTIMATED, MISSING); None when no
    event interval is covered."""
    rows = [(parse_time(x["start"]) if isinstance(x["start"], str) else x["start"], x)
            for x in rep.get("intervals", [])]
    out = []
    for iid, s, e in target.intervals:
        inside = [x for t, x in rows if s <= t < e]  # the report's rows: one resolution each
        if not inside:
            continue
        mean = sum(float(x["measured_kw"]) for x in inside) / len(inside)
        q = {x.get("quality", "DIRECT_READ") for x in inside}
        quality = ("OK" if q == {"DIRECT_READ"} else "MISSING" if q == {"MISSING"}
                   else "ESTIMATED")
        out.append(_interval(iid, s, e, [{"type": "READING", "values": [round(mean, 4)]},
                                         {"type": "DATA_QUALITY", "values": [quality]}]))
    if not out:
        return None
    return _report(f"delivery:{rep['request_id']}:r{rep['revision']}", target.event_id, client,
                   resource, out, [_descriptor("READING", "KW", "MEAN"),
                                   _descriptor("DATA_QUALITY"), _descriptor(REQUEST)])


def envelope_report(env: Mapping[str, Any], event_id: str, client: str, resource: str) -> dict:
    """A FlexEnvelope as a report: per step (15 min) BASELINE (the committed power),
    UP_REGULATION_AVAILABLE (how far the power can go below it for one step) and
    DOWN_REGULATION_AVAILABLE (how far above), and the duration-dependent bands as
    X_FLEX_BAND_LOW_KW / X_FLEX_BAND_HIGH_KW; interval 0 also carries X_FLEX_ENVELOPE."""
    out = []
    for k, step in enumerate(env["steps"]):
        start = parse_time(step["start"]) if isinstance(step["start"], str) else step["start"]
        end = start + timedelta(hours=float(step["dt_h"]))
        base = float(env["baseline_kw"][k])
        row = env["bands"][k] if k < len(env["bands"]) else []
        payloads = [{"type": "BASELINE", "values": [round(base, 4)]}]
        if row:
            lo, hi = float(row[0][0]), float(row[0][1])
            payloads += [{"type": "UP_REGULATION_AVAILABLE", "values": [round(max(0.0, base - lo),
                                                                              4)]},
                         {"type": "DOWN_REGULATION_AVAILABLE",
                          "values": [round(max(0.0, hi - base), 4)]},
                         {"type": BAND_LOW, "values": [round(float(b[0]), 3) for b in row]},
                         {"type": BAND_HIGH, "values": [round(float(b[1]), 3) for b in row]}]
        else:  # no constant power holds one step from here
            payloads += [{"type": "UP_REGULATION_AVAILABLE", "values": [0.0]},
                         {"type": "DOWN_REGULATION_AVAILABLE", "values": [0.0]}]
        if k == 0:
            payloads.append({"type": ENVELOPE, "values": [str(env["envelope_id"]),
                                                          int(env["sequence"]),
                                                          str(env["valid_until"])]})
        out.append(_interval(k, start, end, payloads))
    return _report(f"envelope:{env['sequence']}:{env['envelope_id']}", event_id, client,
                   resource, out,
                   [_descriptor("BASELINE", "KW", "FORECAST"),
                    _descriptor("UP_REGULATION_AVAILABLE", "KW", "FORECAST"),
                    _descriptor("DOWN_REGULATION_AVAILABLE", "KW", "FORECAST"),
                    _descriptor(BAND_LOW, "KW", "FORECAST"),
                    _descriptor(BAND_HIGH, "KW", "FORECAST"), _descriptor(ENVELOPE)])
