"""FlexService state across a restart: snapshot → JSON → restore, refused documents, pruning."""

import contextlib
import json
import uuid
from dataclasses import replace
from datetime import timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prosumer_daemon.errors import InputError
from prosumer_daemon.flex.service import FlexService
from tests.support.factories import FLEX_SITE as SITE
from tests.support.factories import FLEX_T0 as T0
from tests.support.factories import make_envelope, make_service, req, revocation

Q = timedelta(minutes=15)
HOURLY = [make_envelope(t0=T0 + timedelta(hours=h)) for h in range(11)]  # property test, shared


def with_sequence(env, sequence):
    return replace(env, message=env.message.model_copy(update={"sequence": sequence}))


@pytest.fixture
def busy():
    """A service with a reported (A), a started (D), a scheduled (B), a revised (F), a revoked
    (E) and a rejected (C) request, at T0 + 3.5 h; its envelope has sequence 5."""
    svc = make_service()
    svc.publish(with_sequence(make_envelope(), 5))
    ids = {k: uuid.uuid4() for k in "ABCDEF"}
    assert svc.handle(req(start_h=1.0, hours=1.0, rid=ids["A"], tolerance_kw=0.3),
                      T0).result == "ACCEPTED"
    assert svc.handle(req(start_h=6.5, hours=2.0, rid=ids["B"]), T0).result == "ACCEPTED"
    assert svc.handle(req(power=25.0, rid=ids["C"]), T0).reason_code.value == "POWER_LIMIT"
    assert svc.handle(req(start_h=3.0, hours=2.0, rid=ids["D"]), T0).result == "ACCEPTED"
    assert svc.handle(req(start_h=10.0, hours=1.0, rid=ids["E"]), T0).result == "ACCEPTED"
    svc.handle(revocation(ids["E"]), T0 + timedelta(minutes=1))
    assert svc.handle(req(start_h=12.0, hours=1.0, rid=ids["F"]), T0).result == "ACCEPTED"
    assert svc.handle(req(start_h=12.0, hours=1.0, rid=ids["F"], revision=2, power=0.5),
                      T0).result == "ACCEPTED"
    for k, m in enumerate([0.1, -0.2, 0.6, 0.0, 1.5, 1.4, 1.2, 1.0, 0.2, 0.1]):
        t = T0 + timedelta(hours=1) + k * Q  # A's window and rebound, then D's first half hour
        svc.record(t, m, t + Q)
    svc.drain()
    assert svc.commitments[ids["A"]].reported and svc.commitments[ids["D"]].state == "STARTED"
    return svc, ids


def round_trip(svc: FlexService) -> FlexService:
    doc = json.loads(json.dumps(svc.snapshot(), allow_nan=False))
    restored = make_service()
    restored.restore(doc)
    return restored


def plain(value):
    """Only JSON types, every time ISO 8601 UTC with Z."""
    if isinstance(value, dict):
        return all(isinstance(k, str) and plain(v) for k, v in value.items())
    if isinstance(value, list):
        return all(plain(v) for v in value)
    return value is None or isinstance(value, str | int | float | bool)


def test_snapshot_is_plain_json(busy):
    svc, ids = busy
    doc = svc.snapshot()
    assert plain(doc) and doc["version"] == 1 and doc["site_id"] == SITE
    assert doc["sequence"] == 5
    assert len(doc["responses"]) == 7 and len(doc["commitments"]) == 5
    d = next(c for c in doc["commitments"] if c["request"]["request_id"] == str(ids["D"]))
    assert d["state"] == "STARTED" and d["measured"][0] == ["2021-11-20T17:30:00Z", 0.2]
    assert d["request"]["window_start"].endswith("Z")
    assert all(r["response"]["sent_at"].endswith("Z") for r in doc["responses"])


def test_round_trip_keeps_windows_answers_sequence_and_settlement(busy):
    svc, ids = busy
    restored = round_trip(svc)
    assert restored.windows() == svc.windows()
    assert {w[3] for w in restored.windows()} == {str(ids[k]) for k in "BDF"}
    assert restored.snapshot() == svc.snapshot()
    # every answered (request_id, revision) gets the very same answer again, except a replay
    # of a revision older than the newest: that one is superseded (issue 11)
    later = T0 + timedelta(hours=4)
    newest = {}
    for rid, rev in svc.responses:
        newest[rid] = max(newest.get(rid, 0), rev)
    for (rid, rev), (request, response) in svc.responses.items():
        again = restored.handle(request.model_dump(mode="json"), later)
        if rev < newest[rid]:
            assert again.reason_code.value == "SUPERSEDED", (rid, rev)
        else:
            assert again == response, (rid, rev)
    changed = req(start_h=12.0, hours=1.0, rid=ids["F"], power=0.2)  # revision 1, other power
    assert restored.handle(changed, later).reason_code.value == "SUPERSEDED"
    assert any(rev < newest[rid] for rid, rev in svc.responses)  # the case is covered
    # envelope numbering continues above the restored sequence, before and after publishing
    assert restored.next_sequence() == svc.next_sequence() == 6
    assert make_service().next_sequence() == 1
    restored.publish(with_sequence(make_envelope(), restored.next_sequence()))
    assert restored.next_sequence() == 7
    # the reported request settles identically …
    a_now = T0 + timedelta(hours=5)
    reports = [s.delivery_report(s.commitments[ids["A"]], a_now).model_dump(
        exclude={"message_id"}) for s in (svc, restored)]
    assert reports[0] == reports[1] and len(reports[0]["intervals"]) == 4
    # … and the started one finishes and settles the same way on both
    assert isinstance(restored.commitments[ids["D"]].committed_kw, np.ndarray)
    for s in (svc, restored):
        s.drain()
        for k in range(2, 12):
            t = T0 + timedelta(hours=3) + k * Q
            s.record(t, 0.1 if k < 8 else 1.3, t + Q)
    out = [[m.model_dump(exclude={"message_id"}) for m in s.drain()] for s in (svc, restored)]
    assert out[0] == out[1]
    assert [m["type"] for m in out[0]] == ["FlexActivationStatus", "FlexDeliveryReport"]
    assert out[0][0]["status"] == "SUCCEEDED"


def test_restore_replaces_the_state_of_a_used_service(busy):
    svc, _ = busy
    other = make_service()
    other.publish(make_envelope())
    other.handle(req(start_h=20.0, hours=1.0), T0)
    other.restore(json.loads(json.dumps(svc.snapshot())))
    assert other.windows() == svc.windows()
    assert other.next_sequence() == 6


def _mutations():
    def version(d):
        d["version"] = 2

    def site(d):
        d["site_id"] = "other"

    def no_tolerance(d):
        del d["commitments"][0]["tolerance_kw"]

    def no_sequence(d):
        del d["sequence"]

    def no_window_end(d):
        del d["responses"][1]["request"]["window_end"]

    def baseline_text(d):
        d["commitments"][0]["baseline_kw"][1] = "lots"

    def baseline_nan(d):
        d["commitments"][1]["baseline_kw"] = [float("nan")] * 12

    def measured_time(d):
        d["commitments"][0]["measured"][0][0] = "yesterday"

    def naive_time(d):
        d["commitments"][0]["measured"][0][0] = "2021-11-20T15:30:00"

    def window_time(d):
        d["responses"][0]["request"]["window_start"] = "20.11.2021 15:30"

    def state(d):
        d["commitments"][2]["state"] = "HALF_DONE"

    def unknown_field(d):
        d["commitments"][0]["colour"] = "red"

    def orphan(d):  # a commitment without its ACCEPTED answer
        del d["responses"][0]

    def duplicate(d):
        d["commitments"].append(d["commitments"][0])

    def wrong_answer(d):
        d["responses"][2]["response"]["revision"] = 9

    return [
        (version, "version"), (site, "site_id"), (no_tolerance, "commitments[0].tolerance_kw"),
        (no_sequence, "sequence"), (no_window_end, "responses[1].request.window_end"),
        (baseline_text, "commitments[0].baseline_kw[1]"),
        (baseline_nan, "commitments[1].baseline_kw[0]"),
        (measured_time, "commitments[0].measured[0][0]"),
        (naive_time, "commitments[0].measured[0][0]"),
        (window_time, "responses[0].request.window_start"),
        (state, "commitments[2].state"), (unknown_field, "commitments[0].colour"),
        (orphan, "commitments[0].request"), (duplicate, "commitments[5]"),
        (wrong_answer, "responses[2].response"),
    ]


@pytest.mark.parametrize("mutate, field", _mutations(), ids=lambda x: getattr(x, "__name__", x))
def test_bad_documents_are_refused_and_change_nothing(busy, mutate, field):
    svc, _ = busy
    doc = json.loads(json.dumps(svc.snapshot()))
    mutate(doc)
    target = round_trip(svc)
    target.handle(req(start_h=20.0, hours=1.0), T0)  # not a fresh service: state to keep
    target.publish(with_sequence(make_envelope(), 2))
    before, windows = target.snapshot(), target.windows()
    with pytest.raises(InputError) as err:
        target.restore(doc)
    assert str(err.value).startswith(f"{field}:") or f"; {field}:" in str(err.value), err.value
    assert target.snapshot() == before and target.windows() == windows
    assert target.next_sequence() == 6


@pytest.mark.parametrize("doc", [None, [], "snapshot", {"version": 1}, {"site_id": SITE}])
def test_documents_that_are_not_snapshots(doc):
    svc = make_service()
    with pytest.raises(InputError):
        svc.restore(doc)
    assert svc.responses == {} and svc.commitments == {} and svc.next_sequence() == 1


def test_a_wrong_site_repeat_does_not_replace_the_stored_answer():
    svc = make_service()
    svc.publish(make_envelope())
    rid = uuid.uuid4()
    first = svc.handle(req(rid=rid), T0)
    assert svc.handle(req(rid=rid, site_id="other"), T0).reason_code.value == "WRONG_SITE"
    assert round_trip(svc).handle(req(rid=rid), T0) == first


# --- pruning -------------------------------------------------------------------------------------

def test_prune_keeps_recent_and_unsettled_state(busy):
    svc, _ = busy
    before = svc.snapshot()
    assert svc.prune(T0 + timedelta(days=1)) == 0
    assert svc.snapshot() == before


def test_prune_drops_only_settled_old_entries(busy):
    svc, ids = busy
    scheduled = uuid.uuid4()  # never ticked: must stay
    svc.handle(req(start_h=20.0, hours=1.0, rid=scheduled), T0)
    svc.commitments[ids["D"]].state = "ABORTED"  # finished but not yet reported: must stay
    svc.commitments[ids["B"]].state, svc.commitments[ids["B"]].reported = "SUCCEEDED", True
    svc.commitments[ids["F"]].state = "STARTED"  # still running
    now = T0 + timedelta(days=30)
    n_before = len(svc.responses) + len(svc.commitments)
    removed = svc.prune(now)
    # gone: A, B (reported), E (revoked) and C (rejected) with their answers
    assert set(svc.commitments) == {ids["D"], ids["F"], scheduled}
    assert {rid for rid, _ in svc.responses} == {ids["D"], ids["F"], scheduled}
    assert sorted(rev for rid, rev in svc.responses if rid == ids["F"]) == [1, 2]
    assert removed == n_before - len(svc.responses) - len(svc.commitments) == 3 + 4
    # idempotency and revision ordering survive for what is kept
    d_req, d_resp = svc.responses[(ids["D"], 1)]
    assert svc.handle(d_req.model_dump(mode="json"), now) == d_resp
    # revision 1 of the kept F (revision 2 in force): superseded, with or without changes
    assert svc.handle(req(start_h=12.0, hours=1.0, rid=ids["F"]), now).reason_code.value == \
        "SUPERSEDED"
    older = svc.handle(req(start_h=12.0, hours=1.0, rid=ids["F"], revision=1, power=0.2), now)
    assert older.reason_code.value == "SUPERSEDED"
    assert svc.prune(now) == 0
    assert round_trip(svc).snapshot() == svc.snapshot()


def test_prune_ages_rejections_by_sent_at_and_acceptances_by_window(busy):
    svc, ids = busy
    now = T0 + timedelta(hours=13)  # cutoff T0 + 1 h with half a day kept
    svc.commitments[ids["A"]].state = "SUCCEEDED"
    # C was rejected at T0 (its window ends T0 + 8.5 h); A ended T0 + 2 h, its rebound T0 + 3 h
    assert svc.prune(now, keep_days=0.5) == 1
    assert (ids["C"], 1) not in svc.responses and ids["A"] in svc.commitments
    assert svc.prune(T0 + timedelta(hours=15, minutes=1), keep_days=0.5) == 2  # A and its answer
    assert ids["A"] not in svc.commitments and (ids["A"], 1) not in svc.responses


# --- property: snapshot → JSON → restore → snapshot is a fixed point ------------------------------

request_op = st.tuples(
    st.just("request"), st.integers(0, 3), st.integers(1, 3), st.integers(1, 8),
    st.integers(1, 6), st.sampled_from([-3.0, 0.0, 0.5, 1.0, 4.0, 25.0]),
    st.sampled_from([None, 0.3]), st.sampled_from([SITE, SITE, SITE, "other"]))
record_op = st.tuples(st.just("record"), st.one_of(st.sampled_from([0.0, 0.5, 1.0]),
                                                   st.floats(-2.0, 3.0, allow_nan=False)))
op = st.one_of(request_op, request_op, record_op, record_op, record_op, record_op,
               st.tuples(st.just("revoke"), st.integers(0, 3)), st.tuples(st.just("abort")))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(op, min_size=10, max_size=40), seq=st.integers(0, 1000))
def test_snapshot_restore_is_a_fixed_point(ops, seq):
    """Requests (some repeated, revised, for another site, impossible), hourly envelopes,
    measurements, revocations and fallbacks; then snapshot → JSON → restore → snapshot."""
    svc = make_service()
    svc.publish(with_sequence(HOURLY[0], seq))
    rids = [uuid.UUID(int=k + 1) for k in range(4)]
    now = T0
    for o in ops:
        if o[0] == "request":
            _, k, rev, start_q, n_q, power, tol, site = o
            body = req(start_h=(now - T0) / timedelta(hours=1) + start_q / 4, hours=n_q / 4,
                       power=power, rid=rids[k], revision=rev, site_id=site, tolerance_kw=tol)
            svc.handle(body, now)
        elif o[0] == "revoke":
            with contextlib.suppress(InputError):  # not revocable: nothing changes
                svc.handle(revocation(rids[o[1]]), now)
        elif o[0] == "record":
            svc.record(now, o[1], now + Q)
            now += Q
            hour, rest = divmod(now - T0, timedelta(hours=1))
            if not rest and hour < len(HOURLY):
                svc.publish(with_sequence(HOURLY[hour], seq + hour))
        else:
            svc.abort(now, "fallback")
    svc.drain()
    doc = json.loads(json.dumps(svc.snapshot(), allow_nan=False))
    restored = make_service()
    restored.restore(doc)
    assert restored.snapshot() == doc
    assert restored.windows() == svc.windows()
    assert restored.next_sequence() == svc.next_sequence() > seq
    # both settle what is left the same way
    for s in (svc, restored):
        s.tick(now + timedelta(hours=30))
    out = [[m.model_dump(exclude={"message_id"}) for m in s.drain()] for s in (svc, restored)]
    assert out[0] == out[1]
    assert restored.snapshot() == svc.snapshot()
