"""The DSO messages: round trips, rejections naming the field, and the committed schema."""

import json
from datetime import UTC, datetime, timedelta, timezone
from uuid import uuid4

import numpy as np
import pytest
from pydantic import ValidationError

from prosumer_daemon.errors import InputError
from prosumer_daemon.flex.bands import compute_bands, cumulative_kwh, grid_form
from prosumer_daemon.flex.messages import (
    SCHEMA_PATH,
    SCHEMA_VERSION,
    FlexActivationStatus,
    FlexDeliveryReport,
    FlexEnvelope,
    FlexRequest,
    FlexRequestResponse,
    FlexRequestRevocation,
)
from prosumer_daemon.flex.wire import export_schema, message_schema, parse_message, schema_text

T0 = datetime(2025, 1, 15, tzinfo=UTC)
MODELS = {m.__name__: m for m in (FlexEnvelope, FlexRequest, FlexRequestResponse,
                                  FlexRequestRevocation, FlexActivationStatus,
                                  FlexDeliveryReport)}
N = 8
SITE = "871234567890123456"


def envelope_dict() -> dict:
    dt = np.full(N, 0.25)
    p = np.linspace(1.0, 2.0, N)
    base = cumulative_kwh(p, dt)
    up = base + np.concatenate([[0.0], np.cumsum(np.full(N, 1.0))])
    low = base - np.concatenate([[0.0], np.cumsum(np.full(N, 0.5))])
    p_min, p_max = np.full(N, -5.0), np.full(N, 11.0)
    bands = compute_bands(up, low, base, p_min, p_max, dt)
    levels = [-2.0, 0.0, 2.0, 4.0]
    return {
        "type": "FlexEnvelope", "schema_version": SCHEMA_VERSION, "message_id": str(uuid4()),
        "sent_at": "2025-01-15T00:59:00+01:00", "site_id": SITE,
        "sender": {"role": "BUILDING", "id": "ven-building-42"},
        "envelope_id": str(uuid4()), "sequence": 3,
        "valid_from": "2025-01-15T00:00:00Z", "valid_until": "2025-01-15T00:15:00Z",
        "resolution": "PT15M", "min_lead_time": "PT15M", "trajectory_independent": False,
        "steps": [{"start": (T0 + timedelta(minutes=15 * k)).isoformat(), "dt_h": 0.25}
                  for k in range(N)],
        "baseline_kw": p.tolist(),
        "energy_bounds": {"upper_kwh": up.tolist(), "lower_kwh": low.tolist()},
        "power_limits_kw": {"min": p_min.tolist(), "max": p_max.tolist()},
        "bands": [[list(b) for b in row] for row in bands.bands],
        "grid": {"power_levels_kw": levels,
                 "max_duration_steps": grid_form(bands, levels).tolist()},
        "bounds_clamped": {"clamped": True, "boundaries": [3]},
    }


def request_dict(**over) -> dict:
    d = {"type": "FlexRequest", "schema_version": "1.0", "message_id": str(uuid4()),
         "sent_at": "2025-01-15T00:01:00Z", "site_id": SITE, "request_id": str(uuid4()),
         "revision": 1, "window_start": "2025-01-15T01:00:00+01:00",
         "window_end": "2025-01-15T00:30:00Z", "power_kw": 2.0, "tolerance_kw": 0.3,
         "envelope_id": str(uuid4())}
    d.update(over)
    return d


def other_messages() -> list[dict]:
    head = {"schema_version": "1.0", "sent_at": "2025-01-15T00:02:00Z", "site_id": SITE,
            "request_id": str(uuid4()), "revision": 2}
    interval = {"baseline_kw": 0.5, "requested_kw": 2.0, "measured_kw": 1.9,
                "delivered_kw": 1.4, "deficiency_kw": 0.0}
    return [
        {**head, "type": "FlexRequestResponse", "result": "ACCEPTED",
         "envelope_id": str(uuid4()), "envelope_sequence": 3,
         "committed_baseline_kw": [0.5, 0.6]},
        {**head, "type": "FlexRequestResponse", "result": "REJECTED",
         "reason_code": "OUTSIDE_ENVELOPE", "reason": "requested 6 steps > f(tau_s, P) = 2",
         "feasible": {"start": "2025-01-15T00:15:00Z", "band_steps": 6, "power_lo_kw": -1.3,
                      "power_hi_kw": 1.5, "max_duration_steps": 2, "max_duration_h": 0.5}},
        {**head, "type": "FlexRequestRevocation", "reason": "congestion resolved"},
        {**head, "type": "FlexActivationStatus", "status": "STARTED",
         "status_time": "2025-01-15T00:15:00Z",
         "last_interval": {"start": "2025-01-15T00:15:00Z", "target_kw": 2.0,
                           "measured_kw": 1.9}},
        {**head, "type": "FlexDeliveryReport", "resolution": "PT15M", "meter_id": SITE,
         "intervals": [{**interval, "start": "2025-01-15T00:15:00Z"},
                       {**interval, "start": "2025-01-15T00:30:00Z"}],
         "rebound_intervals": [{**interval, "start": "2025-01-15T00:45:00Z",
                                "requested_kw": 0.5, "quality": "ESTIMATED"}],
         "summary": {"requested_kwh": 0.75, "delivered_kwh": 0.7, "deficiency_kwh": 0.0}},
    ]


def all_messages() -> list[dict]:
    return [envelope_dict(), request_dict(), *other_messages()]


@pytest.mark.parametrize("raw", all_messages(), ids=lambda d: d["type"] + d.get("result", ""))
def test_round_trip_through_json(raw):
    msg = parse_message(raw)
    assert type(msg) is MODELS[raw["type"]]
    text = msg.model_dump_json()
    again = parse_message(text)
    assert again == msg
    assert parse_message(text.encode()) == msg
    assert json.loads(again.model_dump_json()) == json.loads(text)


def test_times_are_normalised_to_utc():
    msg = parse_message(request_dict())
    assert msg.window_start == datetime(2025, 1, 15, 0, 0, tzinfo=UTC)
    assert msg.window_start.utcoffset() == timedelta(0)
    assert '"window_start":"2025-01-15T00:00:00Z"' in msg.model_dump_json()
    env = parse_message(envelope_dict())
    assert env.sent_at == datetime(2025, 1, 14, 23, 59, tzinfo=UTC)
    assert env.resolution == timedelta(minutes=15)


def test_python_construction_and_frozen():
    req = FlexRequest(sent_at=datetime(2025, 1, 15, 1, tzinfo=timezone(timedelta(hours=1))),
                      site_id=SITE, request_id=uuid4(), revision=1,
                      window_start=T0, window_end=T0 + timedelta(hours=1), power_kw=2)
    assert req.sent_at == T0 and req.type == "FlexRequest"
    with pytest.raises(ValidationError):
        req.power_kw = 3.0


def _rejects(raw, *fragments):
    with pytest.raises(InputError) as info:
        parse_message(raw)
    text = str(info.value)
    for frag in fragments:
        assert frag in text, text
    return text


def test_rejects_wrong_types_naive_times_and_extra_keys():
    _rejects(request_dict(power_kw="2.0"), "FlexRequest.power_kw", "'2.0'")
    _rejects(request_dict(revision=0), "FlexRequest.revision", "0")
    _rejects(request_dict(revision=True), "FlexRequest.revision")
    _rejects(request_dict(window_end="2025-01-15T00:30:00"), "FlexRequest.window_end",
             "timezone", "2025-01-15T00:30:00")
    _rejects(request_dict(sent_at=1736899260), "FlexRequest.sent_at")
    _rejects(request_dict(colour="red"), "FlexRequest.colour", "Extra inputs", "'red'")
    _rejects(request_dict(request_id="not-a-uuid"), "FlexRequest.request_id", "not-a-uuid")
    _rejects(request_dict(tolerance_kw=-1), "FlexRequest.tolerance_kw", "-1")
    _rejects(request_dict(window_end="2025-01-14T23:00:00Z"), "FlexRequest.window_end",
             "not after window_start")
    _rejects(request_dict(schema_version="0.1"), "FlexRequest.schema_version", "'0.1'")
    bad = other_messages()[1]
    del bad["reason_code"]
    _rejects(bad, "FlexRequestResponse.reason_code", "required when result is 'REJECTED'")
    _rejects({**other_messages()[1], "reason_code": "BECAUSE"}, "reason_code", "'BECAUSE'")
    _rejects({**other_messages()[3], "status": "SUPERSEDED"}, "status", "'SUPERSEDED'")


def test_rejects_malformed_input_without_crashing():
    _rejects("{", "not valid JSON")
    _rejects(b"\xff\xfe", "not valid JSON")
    _rejects("[1, 2]", "JSON object")
    _rejects(json.dumps(request_dict()).replace("2.0", "NaN", 1), "NaN")
    _rejects({"power_kw": 1}, "no 'type'")
    _rejects({"type": "FlexRequest"}, "no 'schema_version'")
    _rejects({"type": "Hello", "schema_version": "1.0"}, "'Hello'")
    _rejects({**request_dict(), "power_kw": float("inf")}, "not valid JSON")
    _rejects(object(), "cannot parse")
    _rejects("[" * 100_000 + "]" * 100_000, "not valid JSON")
    _rejects("x" * 20, "not valid JSON")
    with pytest.raises(InputError, match="exceeds the limit"):
        parse_message(" " * 100, max_bytes=10)


@pytest.mark.parametrize(
    ("path", "value", "fragments"),
    [
        (("baseline_kw",), [1.0] * (N - 1), ["FlexEnvelope.baseline_kw", "7 entries, expected 8"]),
        (("energy_bounds", "upper_kwh"), [0.0] * N,
         ["FlexEnvelope.energy_bounds", "upper_kwh has 8 entries"]),
        (("energy_bounds", "lower_kwh"), [0.0] * N,
         ["FlexEnvelope.energy_bounds", "lower_kwh 8"]),
        (("power_limits_kw", "max"), [1.0] * (N + 1), ["power_limits_kw", "max 9"]),
        (("power_limits_kw", "min"), [20.0] * N, ["power_limits_kw", "min[0] = 20.0 exceeds"]),
        (("bands",), [[[0.0, 1.0]]] * (N - 1), ["FlexEnvelope.bands", "7 entries, expected 8"]),
        (("bands", 0), [[2.0, 1.0]], ["FlexEnvelope.bands", "bands[0][0] = [2.0, 1.0]"]),
        (("bands", N - 1), [[0.0, 1.0], [0.0, 1.0]], ["bands[7] has 2 entries; at most 1"]),
        (("bands", 0), [[0.0, 1.0], [-1.0, 1.0]], ["bands[0][1]", "must shrink"]),
        (("grid", "max_duration_steps", N - 1), [0, 0, 2, 0], ["[7][2] = 2 runs past"]),
        (("grid", "max_duration_steps", 0), [0, 0], ["row [0] has 2 entries"]),
        (("grid", "power_levels_kw"), [1.0, 0.0], ["increase strictly"]),
        (("steps", 3, "start"), "2025-01-15T00:50:00Z", ["steps[3].start", "does not follow"]),
        (("steps", 0, "dt_h"), 0.1, ["steps[0].dt_h = 0.1 is not a multiple"]),
        (("steps", 4, "dt_h"), 1e308, ["steps.4.dt_h", "less than or equal to 24"]),
        (("valid_until",), "2025-01-14T00:00:00Z", ["valid_until", "not after valid_from"]),
        (("bounds_clamped", "clamped"), False, ["clamped = False contradicts"]),
        (("energy_bounds", "upper_kwh", 0), 1.0, ["upper_kwh[0] = 1.0 must be 0"]),
    ],
)
def test_envelope_rejects_inconsistent_arrays(path, value, fragments):
    raw = envelope_dict()
    node = raw
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    text = _rejects(raw, *fragments)
    assert "FlexEnvelope." in text


def test_times_past_the_calendar_are_rejected_not_raised():
    """A step ending after year 9999 overflows datetime arithmetic: an InputError, not an
    OverflowError escaping the channel (found by the fuzzer)."""
    raw = envelope_dict()
    raw["valid_from"] = raw["steps"][0]["start"] = "9999-12-31T23:59:00Z"
    raw["valid_until"] = "9999-12-31T23:59:30Z"
    _rejects(raw, "FlexEnvelope")


def test_schema_names_every_message_and_requires_the_header():
    schema = message_schema()
    assert schema["discriminator"]["propertyName"] == "type"
    names = {"FlexEnvelope", "FlexRequest", "FlexRequestResponse", "FlexRequestRevocation",
             "FlexActivationStatus", "FlexDeliveryReport"}
    assert set(schema["discriminator"]["mapping"]) == names
    for name in names:
        assert {"type", "schema_version", "sent_at", "site_id"} <= set(
            schema["$defs"][name]["required"])
    assert schema["$defs"]["FlexEnvelope"]["additionalProperties"] is False


def test_committed_schema_is_current():
    assert SCHEMA_PATH.read_text(encoding="utf-8") == schema_text(), (
        "regenerate with: python -m prosumer_daemon.flex.messages")


def test_export_schema_writes_the_file(tmp_path):
    path = export_schema(tmp_path / "s.json")
    assert json.loads(path.read_text()) == message_schema()

