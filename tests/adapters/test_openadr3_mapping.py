"""The OpenADR 3.1.0 mapping (pure) and the copied specification's validators.

Events are built as the VTN would send them; every report body the mapping makes is checked
against the specification's ``reportRequest`` schema and the enumerations' payload definitions.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from adapters.dso.openadr3 import mapping as m
from adapters.dso.openadr3.models import Event
from adapters.dso.openadr3.schema import SPEC_DIR, spec
from tests.support.factories import FLEX_SITE, FLEX_T0, make_envelope

T = datetime(2021, 11, 15, 16, 0, tzinfo=UTC)
TYPES = {**m.DEFAULT_PAYLOAD_TYPES, "X_FLEX_POWER_TARGET": "POWER"}


def event(values, ptype="IMPORT_CAPACITY_LIMIT", units="KW", start=T, duration="PT15M",
          **kw) -> Event:
    doc = {"id": "event-7", "programID": "program-1", "objectType": "EVENT",
           "createdDateTime": "2021-11-14T10:00:00Z",
           "modificationDateTime": "2021-11-14T10:00:00Z",
           "payloadDescriptors": [{"objectType": "EVENT_PAYLOAD_DESCRIPTOR",
                                   "payloadType": ptype, "units": units}],
           "intervalPeriod": {"start": start.isoformat(), "duration": duration},
           "intervals": [{"id": 10 + k, "payloads": [{"type": ptype, "values": [v]}]}
                         for k, v in enumerate(values)]}
    doc.update(kw)
    doc = {k: v for k, v in doc.items() if v is not None}  # None: the field left out
    assert spec().errors("event", doc) == []  # what a VTN may send
    return Event.model_validate(doc)


def _report_ok(body: dict) -> None:
    assert spec().errors("reportRequest", body) == []
    for r in body["resources"]:
        for k, iv in enumerate(r["intervals"]):
            assert spec().payload_errors("report", iv["payloads"], f"[{k}]") == []


def test_the_spec_files_ship_with_the_code_and_licence():
    assert (SPEC_DIR / "openadr3.yaml").is_file()
    assert "Apache License" in (SPEC_DIR / "LICENSE").read_text()
    assert "OpenADR" in (SPEC_DIR / "NOTICE").read_text()
    assert "Apache" in (SPEC_DIR / "README.md").read_text()
    assert not Path(SPEC_DIR).is_relative_to(Path(__file__).resolve().parents[3] / "shared")


def test_the_validators_refuse_what_the_spec_refuses():
    good = {"eventID": "e-1", "clientName": "b1",
            "resources": [{"resourceName": "r", "intervals": []}]}
    assert spec().errors("reportRequest", good) == []
    errors = spec().errors("reportRequest", {**good, "eventID": "e 1", "clientName": ""})
    assert any("eventID" in e for e in errors) and any("clientName" in e for e in errors)
    assert spec().errors("intervalPeriod", {"start": "2021-11-15 16:00"})  # no offset
    assert spec().errors("intervalPeriod", {"duration": "15 min"})
    assert spec().payload_errors("event", [{"type": "IMPORT_CAPACITY_LIMIT", "values": [-1]}],
                                 "p")
    op, params = spec().operation("GET", "/events/event-1")
    assert (op.operation_id, params, op.scopes) == ("searchEventsByID", {"eventID": "event-1"},
                                                    ("read_targets",))
    op, _ = spec().operation("GET", "/events")
    assert spec().query_errors(op, {"limit": ["51"]}) and spec().query_errors(op, {"x": ["1"]})
    assert spec().query_errors(op, {"programID": ["p-1"], "skip": ["0"], "limit": ["50"]}) == []


def test_one_limit_one_request_with_its_window_and_kind():
    [run] = m.runs(event([2.0] * 12), [], TYPES)
    assert (run.kind, run.power_kw, run.start, run.end) == (
        "IMPORT_LIMIT", 2.0, T, T + timedelta(hours=3))
    assert [s.interval_id for s in run.spans] == list(range(10, 22))
    [run] = m.runs(event([3.0], ptype="EXPORT_CAPACITY_LIMIT", duration="PT1H"), [], TYPES)
    assert (run.kind, run.end - run.start) == ("EXPORT_LIMIT", timedelta(hours=1))


@pytest.mark.parametrize(("units", "value", "kw"), [("KW", 2.0, 2.0), ("W", 2500.0, 2.5),
                                                     ("MW", 0.004, 4.0), ("kw", 1.5, 1.5)])
def test_units_are_converted_to_kw(units, value, kw):
    [run] = m.runs(event([value], units=units), [], TYPES)
    assert run.power_kw == pytest.approx(kw)


def test_the_programs_descriptor_gives_the_units_when_the_event_has_none():
    ev = event([3000.0], payloadDescriptors=None)
    prog = [{"objectType": "EVENT_PAYLOAD_DESCRIPTOR", "payloadType": "IMPORT_CAPACITY_LIMIT",
             "units": "W"}]
    assert m.runs(ev, prog, TYPES)[0].power_kw == pytest.approx(3.0)
    assert m.runs(ev, [], TYPES)[0].power_kw == 3000.0  # no descriptor at all: kW


def test_different_values_split_into_runs_and_gaps_split_too():
    runs = m.runs(event([2.0, 2.0, 1.0, 1.0, 2.0]), [], TYPES)
    assert [(r.power_kw, len(r.spans), r.key) for r in runs] == [(2.0, 2, 10), (1.0, 2, 12),
                                                                  (2.0, 1, 14)]
    ev = event([2.0, 2.0], intervals=[
        {"id": 1, "intervalPeriod": {"start": T.isoformat(), "duration": "PT15M"},
         "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [2.0]}]},
        {"id": 2, "intervalPeriod": {"start": (T + timedelta(hours=1)).isoformat(),
                                     "duration": "PT15M"},
         "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [2.0]}]}])
    assert len(m.runs(ev, [], TYPES)) == 2


def test_request_ids_and_revisions():
    a, b = m.request_id("http://vtn/", "event-7", 10), m.request_id("http://vtn", "event-7", 10)
    assert a == b == uuid.uuid5(m.NAMESPACE, "http://vtn|event-7|10")
    ev = event([2.0])
    assert m.event_revision(ev) == 1
    later = ev.model_copy(update={"modificationDateTime": ev.createdDateTime
                                  + timedelta(seconds=2, milliseconds=5)})
    assert m.event_revision(later) == 2006
    assert m.event_revision(ev.model_copy(update={"modificationNumber": 4})) == 5


@pytest.mark.parametrize(("ev", "words"), [
    (lambda: event([2.0], start=T + timedelta(minutes=5)), "15-min grid"),
    (lambda: event([2.0], duration="PT10M"), "15-min grid"),
    (lambda: event([2.0], duration="P1M"), "months"),
    (lambda: event([2.0], start=datetime(1, 1, 1, tzinfo=UTC)), "now"),
    (lambda: event([2.0], units="PERCENT"), "PERCENT"),
    (lambda: event(["two"]), "one number"),
    (lambda: event([True]), "one number"),
    (lambda: event([-1.0], ptype="X_FLEX_POWER_TARGET", units="KW",
                   intervals=[{"id": 1, "payloads": [
                       {"type": "IMPORT_CAPACITY_LIMIT", "values": [-1.0]}]}]), "negative"),
    (lambda: event([2.0], intervalPeriod=None), "no start"),
    (lambda: event([2.0, 2.0], intervals=[
        {"id": 3, "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [1.0]}]},
        {"id": 3, "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [1.0]}]}]),
     "ids repeat"),
    (lambda: event([2.0], intervals=[
        {"id": 1, "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [1.0]}]},
        {"id": 2, "payloads": [{"type": "EXPORT_CAPACITY_LIMIT", "values": [1.0]}]}]),
     "several request types"),
    (lambda: event([2.0], intervals=[
        {"id": 1, "intervalPeriod": {"start": T.isoformat(), "duration": "PT30M"},
         "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [1.0]}]},
        {"id": 2, "intervalPeriod": {"start": (T + timedelta(minutes=15)).isoformat(),
                                     "duration": "PT15M"},
         "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [1.0]}]}]), "overlap"),
])
def test_events_that_cannot_be_requests_say_why(ev, words):
    with pytest.raises(m.EventProblem) as err:
        m.runs(ev(), [], TYPES)
    assert words in err.value.reason
    assert err.value.interval_ids  # the rejection names the intervals


def test_the_flex_request_is_the_building_message():
    [run] = m.runs(event([2.0] * 4), [], TYPES)
    rid = m.request_id("http://vtn", "event-7", run.key)
    msg = m.flex_request(run, rid=rid, revision=3, site_id=FLEX_SITE, sent_at=T,
                         sender="flex-north")
    assert (msg["type"], msg["request_id"], msg["revision"], msg["kind"], msg["power_kw"],
            msg["envelope_id"], msg["site_id"]) == (
        "FlexRequest", str(rid), 3, "IMPORT_LIMIT", 2.0, None, FLEX_SITE)
    assert (msg["window_start"], msg["window_end"]) == ("2021-11-15T16:00:00Z",
                                                        "2021-11-15T17:00:00Z")


def test_every_report_body_is_valid_openadr():
    env = make_envelope().message.model_dump(mode="json")
    body = m.envelope_report(env, "event-1", "building-1", "grid")
    _report_ok(body)
    assert len(body["resources"][0]["intervals"]) == 96
    target = m.ReportTarget("event-7", tuple(
        (10 + k, FLEX_T0 + k * timedelta(minutes=15), FLEX_T0 + (k + 1) * timedelta(minutes=15))
        for k in range(4)), "2021-11-14T10:00:00Z")
    rid = str(uuid.uuid4())
    rejected = {"request_id": rid, "revision": 2, "result": "REJECTED",
                "reason_code": "LOCAL_CONSTRAINT", "reason": "comfort",
                "feasible": {"power_lo_kw": -1.0, "power_hi_kw": 2.0, "max_duration_h": 0.5}}
    ack = m.ack_report(rejected, target, "building-1", "grid")
    _report_ok(ack)
    iv = ack["resources"][0]["intervals"][0]
    assert {p["type"]: p["values"] for p in iv["payloads"]}[m.FEASIBLE_KW] == [-1.0, 2.0]
    _report_ok(m.status_report({"request_id": rid, "revision": 2, "status": "STARTED"},
                               target, "building-1", "grid"))
    _report_ok(m.reject_report("event-7", target.intervals, target.version, "bad",
                               "building-1", "grid"))
    _report_ok(m.reject_report("event-7", [3, 4], "", "bad", "building-1", "grid"))
    ids = m.reject_report("event-7", [], "", "bad", "building-1", "grid")
    _report_ok(ids)
    assert [iv["id"] for iv in ids["resources"][0]["intervals"]] == [0]
    rows = [{"start": (FLEX_T0 + k * timedelta(minutes=15)).isoformat(), "measured_kw": v,
             "quality": q} for k, (v, q) in enumerate([(1.0, "DIRECT_READ"), (3.0, "MISSING"),
                                                       (2.0, "DIRECT_READ"),
                                                       (2.5, "DIRECT_READ")])]
    wide = m.ReportTarget("event-7", ((1, FLEX_T0, FLEX_T0 + timedelta(minutes=30)),
                                      (2, FLEX_T0 + timedelta(minutes=30),
                                       FLEX_T0 + timedelta(hours=1))))
    rep = m.delivery_report({"request_id": rid, "revision": 2, "resolution": "PT15M",
                             "intervals": rows}, wide, "building-1", "grid")
    _report_ok(rep)
    got = [{p["type"]: p["values"][0] for p in iv["payloads"]}
           for iv in rep["resources"][0]["intervals"]]
    assert got == [{"READING": 2.0, "DATA_QUALITY": "ESTIMATED"},
                   {"READING": 2.25, "DATA_QUALITY": "OK"}]


def test_durations_round_trip():
    for text, d in (("PT15M", timedelta(minutes=15)), ("PT1H30M", timedelta(minutes=90)),
                    ("P1D", timedelta(days=1)), ("P1W", timedelta(days=7)),
                    ("PT0.5S", timedelta(seconds=0.5))):
        assert m.parse_duration(text) == d
    assert m.iso_duration(timedelta(minutes=15)) == "PT15M"
    assert m.iso_duration(timedelta(hours=1, minutes=15)) == "PT1H15M"
    with pytest.raises(ValueError, match="ISO 8601"):
        m.parse_duration("15 minutes")


def test_interval_periods_inherit_from_the_event_and_override_it():
    """The event's start opens the first interval, each further interval starts where the one
    before it ends, the event's duration applies unless an interval has its own, and an
    interval's own start overrides (here: after a gap)."""
    limit = "IMPORT_CAPACITY_LIMIT"
    ev = event([2.0], duration="PT15M", intervals=[
        {"id": 1, "payloads": [{"type": limit, "values": [2.0]}]},
        {"id": 2, "intervalPeriod": {"duration": "PT30M"},
         "payloads": [{"type": limit, "values": [2.0]}]},
        {"id": 3, "payloads": [{"type": limit, "values": [1.0]}]},
        {"id": 4, "intervalPeriod": {"start": (T + timedelta(hours=2)).isoformat()},
         "payloads": [{"type": limit, "values": [1.0]}]}])
    got = [(s.interval_id, s.start - T, s.end - s.start) for s in m.spans(ev, [], TYPES)]
    q = timedelta(minutes=15)
    assert got == [(1, 0 * q, q), (2, q, 2 * q), (3, 3 * q, q), (4, 8 * q, q)]
    assert [(r.key, r.power_kw, r.start - T, r.end - T) for r in m.runs(ev, [], TYPES)] == [
        (1, 2.0, 0 * q, 3 * q), (3, 1.0, 3 * q, 4 * q), (4, 1.0, 8 * q, 9 * q)]


def test_a_run_keeps_its_key_when_the_event_is_split_or_extended():
    before = m.runs(event([2.0] * 4), [], TYPES)
    split = m.runs(event([2.0, 2.0, 1.0, 1.0]), [], TYPES)
    longer = m.runs(event([2.0] * 6), [], TYPES)
    assert [r.key for r in before] == [10] and [r.key for r in split] == [10, 12]
    assert [r.key for r in longer] == [10] and longer[0].content() != before[0].content()


def test_the_envelope_event_is_the_one_without_a_request():
    asks = [{"payloadType": "BASELINE", "readingType": "FORECAST"}]
    envelope = event([2.0], intervals=[], reportDescriptors=asks)
    limit_asking_a_baseline = event([2.0], reportDescriptors=asks)
    assert m.is_envelope_event(envelope, None, TYPES)
    assert not m.is_envelope_event(limit_asking_a_baseline, None, TYPES)
    assert not m.is_envelope_event(event([2.0]), None, TYPES)
    named = event([2.0], intervals=[], eventName="flex envelope")
    assert m.is_envelope_event(named, "flex envelope", TYPES)
    assert not m.is_envelope_event(envelope, "flex envelope", TYPES)


def test_strict_bodies_refuse_undeclared_properties():
    report = {"eventID": "e-1", "clientName": "b1",
              "resources": [{"resourceName": "r", "intervals": []}]}
    assert spec().errors("reportRequest", {**report, "programID": "p-1"}) == []  # the spec
    [err] = spec().errors("reportRequest", {**report, "programID": "p-1"}, strict=True)
    assert "programID" in err
    typo = {**report, "resources": [{"resourceName": "r", "intervals": [
        {"id": 0, "intervalPeriod": {"start": "2021-11-15T16:00:00Z", "duraton": "PT15M"},
         "payloads": []}]}]}
    assert any("duraton" in e for e in spec().errors("reportRequest", typo, strict=True))
    assert spec().errors("venRequest", {"objectType": "VEN_VEN_REQUEST", "venName": "v"},
                         strict=True) == []


def test_the_readme_lists_every_private_payload_type():
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    section = readme.split("### Connecting a DSO over OpenADR 3", 1)[1].split("\n## ", 1)[0]
    for name in m.PRIVATE:
        assert f"`{name}`" in section, name
