"""The OpenADR 3 VEN channel against the VTN test double (real HTTP on 127.0.0.1).

The double checks every request the VEN sends against the OpenADR 3.1.0 specification's schemas
and the VEN/BL scopes; every test ends with no violation by the VEN. The FlexService behind the
channel is the real one (``flex.pump``) with a synthetic envelope (``tests.support.factories``):
baseline 1 kW, power limits ±10 kW, bounds ±6 kWh around the baseline.
"""

from __future__ import annotations

import json
import logging
import threading
import time
import uuid
from datetime import timedelta

import httpx
import pytest

from adapters.dso.openadr3.client import VtnClient, VtnError, renew_after_s
from adapters.dso.openadr3.mapping import NAMESPACE
from adapters.dso.openadr3.vtn_double import limit_event
from prosumer_daemon.flex.messages import ActivationState
from prosumer_daemon.flex.pump import publish_envelope, pump
from tests.support.factories import FLEX_SITE, FLEX_T0, make_envelope, make_service
from tests.support.openadr3 import (
    BL_ID,
    BL_SECRET,
    OTHER_ID,
    OTHER_SECRET,
    TARGET,
    VEN_ID,
    VEN_SECRET,
    start_vtn,
)

Q = timedelta(minutes=15)
W0 = FLEX_T0 + timedelta(hours=2)  # on the grid, inside the envelope's day, past the lead time


@pytest.fixture
def vtn():
    v = start_vtn()
    yield v
    v.bl.close()
    v.server.stop()


def _msgs(incomings) -> list[dict]:
    return [json.loads(i.raw) for i in incomings]


def _pending(ch) -> list[dict]:
    """What the next ``receive()`` will return, decoded (left in place for the pump)."""
    with ch._lock:
        return [json.loads(i.raw) for i in ch._inbox]


def _reports(vtn, event_id: str, prefix: str) -> list[dict]:
    return [r for r in vtn.bl.reports(eventID=event_id)
            if (r.get("reportName") or "").startswith(prefix + ":")]


def _values(interval: dict, kind: str):
    return next((p["values"] for p in interval["payloads"] if p["type"] == kind), None)


def _token(url: str, client_id: str, secret: str) -> str:
    return httpx.post(f"{url}/auth/token", data={
        "grant_type": "client_credentials", "client_id": client_id,
        "client_secret": secret}).json()["access_token"]


def _cycle(ch, svc, env=None):
    """One cycle of the envelope stage: envelope published, messages answered, reports sent."""
    publish_envelope(ch, svc, env or make_envelope())
    actions = pump(ch, svc, FLEX_T0)
    assert ch.run_once(poll=False), ch.status()
    return actions


def _accepted(vtn, tmp_path, n: int = 8):
    """A 5-kW import limit over ``n`` quarter hours from W0: created, handed over, answered."""
    body = limit_event(vtn.program["id"], W0, n, 5.0)
    ev = vtn.bl.create_event(body)
    ch = vtn.channel(tmp_path)
    svc = make_service()
    assert ch.run_once()
    _cycle(ch, svc)
    return body, ev, ch, svc


def test_registration_is_idempotent_by_name(vtn, tmp_path):
    for k in range(2):  # two processes, the second with an empty state folder
        ch = vtn.channel(tmp_path / f"p{k}")
        assert ch.run_once(), ch.status()
        ch.close(0)
    vens = vtn.double.objects("vens")
    resources = vtn.double.objects("resources")
    assert [(v["venName"], v["clientID"]) for v in vens] == [("building-1", VEN_ID)]
    assert [(r["resourceName"], r["venID"]) for r in resources] == [
        ("building-1-grid", vens[0]["id"])]
    assert vtn.ven_violations() == []


def test_the_double_refuses_what_a_strict_vtn_refuses(vtn):
    ven = {"Authorization": f"Bearer {_token(vtn.url, VEN_ID, VEN_SECRET)}"}
    report = {"eventID": vtn.envelope_event["id"], "clientName": "building-1",
              "resources": [{"resourceName": "r", "intervals": []}]}
    r = httpx.post(f"{vtn.url}/reports", json={**report, "programID": vtn.program["id"]},
                   headers=ven)  # 3.0's report field: not in 3.1.0's reportRequest
    assert r.status_code == 400 and "programID" in r.json()["detail"]
    r = httpx.post(f"{vtn.url}/reports", content=json.dumps(report),
                   headers={**ven, "Content-Type": "text/plain"})
    assert r.status_code == 415
    bl_form = {"objectType": "BL_VEN_REQUEST", "clientID": VEN_ID, "venName": "v",
               "targets": ["everything"]}  # a VEN may not give itself targets
    r = httpx.post(f"{vtn.url}/vens", json=bl_form, headers=ven)
    assert r.status_code == 400 and "VEN_" in r.json()["detail"]
    hidden = vtn.bl.create_event({**limit_event(vtn.program["id"], W0, 4, 3.0),
                                  "targets": ["another-building"]})
    assert httpx.get(f"{vtn.url}/events/{hidden['id']}", headers=ven).status_code == 404
    r = httpx.post(f"{vtn.url}/reports", json={**report, "eventID": hidden["id"]}, headers=ven)
    assert r.status_code == 409
    assert httpx.post(f"{vtn.url}/reports", json=report, headers=ven).status_code == 201


def test_the_double_enforces_ven_and_bl_scopes(vtn):
    ven = {"Authorization": f"Bearer {_token(vtn.url, VEN_ID, VEN_SECRET)}"}
    other = {"Authorization": f"Bearer {_token(vtn.url, OTHER_ID, OTHER_SECRET)}"}
    bl = {"Authorization": f"Bearer {_token(vtn.url, BL_ID, BL_SECRET)}"}
    ev = limit_event(vtn.program["id"], W0, 4, 3.0)
    assert httpx.post(f"{vtn.url}/events", json=ev, headers=ven).status_code == 403
    assert httpx.post(f"{vtn.url}/programs", json={"programName": "x"},
                      headers=ven).status_code == 403
    report = {"eventID": vtn.envelope_event["id"], "clientName": "building-1",
              "resources": [{"resourceName": "r", "intervals": []}]}
    assert httpx.post(f"{vtn.url}/reports", json=report, headers=bl).status_code == 403
    assert httpx.post(f"{vtn.url}/reports", json=report, headers=ven).status_code == 201
    assert len(httpx.get(f"{vtn.url}/reports", headers=ven).json()) == 1
    assert httpx.get(f"{vtn.url}/reports", headers=other).json() == []  # not its own
    assert len(httpx.get(f"{vtn.url}/reports", headers=bl).json()) == 1  # read_all
    assert httpx.get(f"{vtn.url}/events").status_code == 401
    bad = {**report, "eventID": "not an id"}
    assert httpx.post(f"{vtn.url}/reports", json=bad, headers=ven).status_code == 400
    assert any("does not match" in v for v in vtn.double.violations)


def test_capacity_limit_event_becomes_one_request_and_is_acknowledged_per_interval(vtn,
                                                                                   tmp_path):
    ev = vtn.bl.create_event(limit_event(vtn.program["id"], W0, 8, 5.0))
    ch = vtn.channel(tmp_path)
    assert ch.run_once(), ch.status()
    got = _pending(ch)
    rid = str(uuid.uuid5(NAMESPACE, f"{vtn.url}|{ev['id']}|0"))
    assert [(m["type"], m["kind"], m["request_id"], m["power_kw"], m["revision"], m["site_id"])
            for m in got] == [("FlexRequest", "IMPORT_LIMIT", rid, 5.0, 1, FLEX_SITE)]
    assert (got[0]["window_start"], got[0]["window_end"]) == (
        W0.isoformat().replace("+00:00", "Z"), (W0 + 8 * Q).isoformat().replace("+00:00", "Z"))
    assert got[0]["envelope_id"] is None
    svc = make_service()
    actions = _cycle(ch, svc)
    assert [a.detail for a in actions if a.message_type == "FlexRequestResponse"] == [
        "ACCEPTED"]
    acks = _reports(vtn, ev["id"], "ack")
    assert len(acks) == 1
    ivs = acks[0]["resources"][0]["intervals"]
    assert [iv["id"] for iv in ivs] == [iv["id"] for iv in ev["intervals"]]
    assert [iv["intervalPeriod"]["start"] for iv in ivs] == [
        (W0 + k * Q).isoformat().replace("+00:00", "Z") for k in range(8)]
    assert {_values(iv, "X_FLEX_ACK")[0] for iv in ivs} == {"ACCEPTED"}
    assert _values(ivs[0], "X_FLEX_REQUEST") == [rid, 1]
    assert _values(ivs[0], "X_FLEX_EVENT_VERSION") == [ev["modificationDateTime"]]
    assert acks[0]["clientName"] == "building-1"
    assert acks[0]["resources"][0]["resourceName"] == "building-1-grid"
    statuses = _reports(vtn, ev["id"], "status")
    assert [_values(r["resources"][0]["intervals"][0], "X_FLEX_STATUS") for r in statuses] == [
        ["SCHEDULED"]]
    assert vtn.ven_violations() == []


def test_infeasible_event_is_rejected_with_reason_code_and_hint(vtn, tmp_path):
    ev = vtn.bl.create_event(limit_event(vtn.program["id"], W0, 4, 50.0, payload_type=TARGET))
    ch = vtn.channel(tmp_path)
    assert ch.run_once()
    assert [(m["kind"], m["power_kw"]) for m in _pending(ch)] == [("POWER", 50.0)]
    svc = make_service()
    _cycle(ch, svc)
    acks = _reports(vtn, ev["id"], "ack")
    assert len(acks) == 1
    iv = acks[0]["resources"][0]["intervals"][0]
    assert _values(iv, "X_FLEX_ACK") == ["REJECTED"]
    assert _values(iv, "X_FLEX_REASON_CODE") == ["POWER_LIMIT"]
    assert "50 kW" in _values(iv, "X_FLEX_REASON")[0]
    lo, hi = _values(iv, "X_FLEX_FEASIBLE_KW")
    assert lo <= hi <= 10.0 + 1e-6  # the envelope's power limit
    assert vtn.ven_violations() == []


def test_a_version_not_answered_before_a_restart_is_handed_over_again(vtn, tmp_path):
    ev = vtn.bl.create_event(limit_event(vtn.program["id"], W0, 4, 5.0))
    ch = vtn.channel(tmp_path)
    assert ch.run_once()
    assert len(ch.receive()) == 1  # handed over, then the process dies before answering
    assert ch.run_once(poll=True) and ch.receive() == []  # once per process
    ch.close(0)
    ch = vtn.channel(tmp_path)
    assert ch.run_once()
    assert len(_pending(ch)) == 1
    _cycle(ch, make_service())
    assert len(_reports(vtn, ev["id"], "ack")) == 1
    ch.close(0)
    ch = vtn.channel(tmp_path)  # answered now: not again
    assert ch.run_once() and ch.receive() == []


def test_envelope_report_every_cycle(vtn, tmp_path):
    ch = vtn.channel(tmp_path)
    assert ch.run_once()
    svc = make_service()
    envs = [make_envelope(t0=FLEX_T0 + k * Q) for k in range(4)]
    for env in envs:
        _cycle(ch, svc, env)
    reports = _reports(vtn, vtn.envelope_event["id"], "envelope")
    assert [r["reportName"].split(":")[2] for r in reports] == [str(e.id) for e in envs]
    env, rep = envs[-1].message, reports[-1]
    ivs = rep["resources"][0]["intervals"]
    assert len(ivs) == len(env.steps) == 96
    for k in (0, 40, 95):
        lo, hi = env.bands[k][0]
        base = env.baseline_kw[k]
        assert ivs[k]["intervalPeriod"] == {
            "start": env.steps[k].start.isoformat().replace("+00:00", "Z"), "duration": "PT15M"}
        assert _values(ivs[k], "BASELINE") == [pytest.approx(base, abs=1e-4)]
        assert _values(ivs[k], "UP_REGULATION_AVAILABLE") == [pytest.approx(base - lo, abs=1e-4)]
        assert _values(ivs[k], "DOWN_REGULATION_AVAILABLE") == [
            pytest.approx(hi - base, abs=1e-4)]
        assert _values(ivs[k], "X_FLEX_BAND_LOW_KW") == pytest.approx(
            [b[0] for b in env.bands[k]], abs=1e-3)
        assert _values(ivs[k], "X_FLEX_BAND_HIGH_KW") == pytest.approx(
            [b[1] for b in env.bands[k]], abs=1e-3)
    assert _values(ivs[0], "X_FLEX_ENVELOPE")[:2] == [str(env.envelope_id), env.sequence]
    assert vtn.ven_violations() == []


def test_modification_is_a_new_revision_and_an_unchanged_run_keeps_its_own(vtn, tmp_path):
    body, ev, ch, svc = _accepted(vtn, tmp_path)
    ev2 = vtn.bl.update_event(ev["id"], {**body, "intervals": [
        {**iv, "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [4.0]}]}
        for iv in body["intervals"]]})
    assert ev2["modificationDateTime"] > ev["modificationDateTime"]
    assert ch.run_once(poll=True)
    [m] = _msgs(ch.receive())
    assert m["power_kw"] == 4.0 and m["revision"] > 1
    vtn.bl.update_event(ev["id"], {**body, "eventName": "renamed", "intervals": [
        {**iv, "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [4.0]}]}
        for iv in body["intervals"]]})
    assert ch.run_once(poll=True)
    [m3] = _msgs(ch.receive())
    assert (m3["power_kw"], m3["revision"]) == (4.0, m["revision"])  # content unchanged
    assert vtn.ven_violations() == []


def test_a_modified_event_is_answered_and_replaces_the_request(vtn, tmp_path):
    body, ev, ch, svc = _accepted(vtn, tmp_path)
    vtn.bl.update_event(ev["id"], {**body, "intervals": [
        {**iv, "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [4.0]}]}
        for iv in body["intervals"]]})
    assert ch.run_once(poll=True)
    actions = _cycle(ch, svc)
    assert [a.detail for a in actions if a.message_type == "FlexRequestResponse"] == [
        "ACCEPTED"]
    rid = uuid.uuid5(NAMESPACE, f"{vtn.url}|{ev['id']}|0")
    assert svc.commitments[rid].request.power_kw == 4.0
    acks = _reports(vtn, ev["id"], "ack")
    assert len(acks) == 2 and acks[0]["reportName"] != acks[1]["reportName"]
    assert vtn.ven_violations() == []


def test_split_values_give_one_request_per_run(vtn, tmp_path):
    ev = vtn.bl.create_event(limit_event(vtn.program["id"], W0, 6, 0.0,
                                         values=[5.0, 5.0, 3.0, 3.0, 3.0, 5.0]))
    ch = vtn.channel(tmp_path)
    assert ch.run_once()
    got = _msgs(ch.receive())
    assert [(m["power_kw"], m["window_start"][11:16], m["window_end"][11:16]) for m in got] == [
        (5.0, "16:30", "17:00"), (3.0, "17:00", "17:45"), (5.0, "17:45", "18:00")]
    assert [m["request_id"] for m in got] == [
        str(uuid.uuid5(NAMESPACE, f"{vtn.url}|{ev['id']}|{k}")) for k in (0, 2, 5)]


def test_deleted_event_revokes_its_request_and_sends_no_report(vtn, tmp_path):
    _, ev, ch, svc = _accepted(vtn, tmp_path)
    rid = uuid.uuid5(NAMESPACE, f"{vtn.url}|{ev['id']}|0")
    assert svc.commitments[rid].state == ActivationState.SCHEDULED
    n_reports = len(vtn.double.objects("reports"))
    vtn.bl.delete_event(ev["id"])
    assert ch.run_once(poll=True)
    assert [(m["type"], m["request_id"]) for m in _pending(ch)] == [
        ("FlexRequestRevocation", str(rid))]
    _cycle(ch, svc)
    assert svc.commitments[rid].state == ActivationState.REVOKED
    # only the envelope report was added: nothing on the deleted event
    added = vtn.double.objects("reports")[n_reports:]
    assert [r["reportName"].split(":")[0] for r in added] == ["envelope"]
    assert len(ch.outbox) == 0 and ch.state["events"].get(ev["id"]) is None
    assert vtn.ven_violations() == []


def test_cancelled_event_revokes_and_reports_the_status(vtn, tmp_path):
    body, ev, ch, svc = _accepted(vtn, tmp_path)
    vtn.bl.update_event(ev["id"], {**body, "intervals": []})
    assert ch.run_once(poll=True)
    _cycle(ch, svc)
    rid = uuid.uuid5(NAMESPACE, f"{vtn.url}|{ev['id']}|0")
    assert svc.commitments[rid].state == ActivationState.REVOKED
    statuses = [_values(r["resources"][0]["intervals"][0], "X_FLEX_STATUS")[0]
                for r in _reports(vtn, ev["id"], "status")]
    assert statuses == ["SCHEDULED", "REVOKED"]
    assert vtn.ven_violations() == []


def test_duplicate_and_replayed_events_are_idempotent(vtn, tmp_path):
    _, ev, ch, svc = _accepted(vtn, tmp_path)
    for _ in range(2):  # polled again: nothing new
        assert ch.run_once(poll=True)
        assert ch.receive() == []
    ch.close(0)
    ch = vtn.channel(tmp_path)  # a restart after the answer: nothing handed over again
    assert ch.run_once()
    assert ch.receive() == []
    # a replay of the older version (e.g. a stale cache): ignored
    stored = vtn.double.store["events"][ev["id"]]
    older = {**stored, "modificationDateTime": stored["createdDateTime"]}
    vtn.double.store["events"][ev["id"]] = older
    assert ch.run_once(poll=True)
    assert ch.receive() == []
    assert len(_reports(vtn, ev["id"], "ack")) == 1
    assert vtn.ven_violations() == []


def test_malformed_events_are_rejected_once_and_never_stop_the_others(vtn, tmp_path, caplog):
    pid = vtn.program["id"]
    good = vtn.bl.create_event(limit_event(pid, W0, 4, 5.0, name="good"))
    off = limit_event(pid, W0 + timedelta(minutes=7), 4, 5.0, name="off grid")
    off_grid = vtn.bl.create_event(off)
    pct = limit_event(pid, W0 + timedelta(hours=2), 4, 5.0, name="percent")
    pct["payloadDescriptors"][0]["units"] = "PERCENT"
    percent = vtn.bl.create_event(pct)
    word = limit_event(pid, W0 + timedelta(hours=3), 2, 5.0, name="word",
                       payload_type=TARGET)
    word["intervals"][0]["payloads"][0] = {"type": TARGET, "values": ["high"]}
    words = vtn.bl.create_event(word)
    broken = {**good, "id": "event-broken", "intervals": [{"id": "x", "payloads": None}]}
    vtn.double.store["events"]["event-broken"] = broken  # past the double's own checks
    ch = vtn.channel(tmp_path)
    caplog.set_level(logging.WARNING, logger="adapters.dso.openadr3")
    for _ in range(3):
        assert ch.run_once(poll=True), ch.status()
    got = _msgs(ch.receive())
    assert [m["window_start"] for m in got] == [W0.isoformat().replace("+00:00", "Z")]
    reasons = {}
    for ev in (off_grid, percent, words, broken):
        [rep] = _reports(vtn, ev["id"], "reject")
        iv = rep["resources"][0]["intervals"][0]
        assert _values(iv, "X_FLEX_ACK") == ["REJECTED"]
        assert _values(iv, "X_FLEX_REASON_CODE") == ["MALFORMED"]
        reasons[ev["id"]] = _values(iv, "X_FLEX_REASON")[0]
    assert "15-min grid" in reasons[off_grid["id"]]
    assert "PERCENT" in reasons[percent["id"]]
    assert "one number" in reasons[words["id"]]
    assert "intervals" in reasons["event-broken"]
    for eid in (off_grid["id"], percent["id"], words["id"], "event-broken"):
        assert sum(eid in r.getMessage() for r in caplog.records) == 1, eid
    assert vtn.ven_violations() == []


def test_outage_keeps_reports_in_order_across_a_restart(vtn, tmp_path):
    ev = vtn.bl.create_event(limit_event(vtn.program["id"], W0, 4, 5.0))
    ch = vtn.channel(tmp_path)
    svc = make_service()
    assert ch.run_once()
    envs = [make_envelope(t0=FLEX_T0 + k * Q) for k in range(3)]
    vtn.double.down = True  # 503 on every call
    publish_envelope(ch, svc, envs[0])
    pump(ch, svc, FLEX_T0)
    assert not ch.run_once(poll=False)
    vtn.server.stop()  # then the socket closes: connection refused
    for env in envs[1:]:
        publish_envelope(ch, svc, env)
        pump(ch, svc, FLEX_T0)
    assert not ch.run_once(poll=False)
    waiting = [e["name"] for _, e in ch.outbox.entries()]
    assert len(waiting) == 5  # envelope, ack, status, envelope, envelope
    ch.close(2.0)
    vtn.double.down = False
    vtn.server.start()
    ch = vtn.channel(tmp_path)  # a new process: the outbox from disk
    assert ch.run_once(), ch.status()
    assert len(ch.outbox) == 0
    names = [r["reportName"] for r in vtn.double.objects("reports")]
    assert names == waiting
    assert [n.split(":")[2] for n in names if n.startswith("envelope:")] == [
        str(e.id) for e in envs]
    assert len(_reports(vtn, ev["id"], "ack")) == 1
    assert vtn.ven_violations() == []


def test_a_report_whose_answer_was_lost_is_not_sent_twice(vtn, tmp_path):
    vtn.bl.create_event(limit_event(vtn.program["id"], W0, 4, 5.0))
    ch = vtn.channel(tmp_path)
    svc = make_service()
    assert ch.run_once()
    pump(ch, svc, FLEX_T0)
    seq, entry = ch.outbox.entries()[0]
    assert entry["kind"] == "ack"
    ch.client.call("POST", "/reports", body=entry["body"])  # it arrived, the answer was lost
    ch.outbox.update(seq, {**entry, "uncertain": True})
    assert ch.run_once(poll=False)
    names = [r["reportName"] for r in vtn.double.objects("reports")]
    assert names.count(entry["name"]) == 1
    assert vtn.ven_violations() == []


def test_tokens_are_renewed_on_expiry_and_before_it(vtn, tmp_path):
    now = [1000.0]
    ch = vtn.channel(tmp_path)
    ch.client.monotonic = lambda: now[0]
    assert ch.run_once()
    assert ch.client.tokens_fetched == 1
    vtn.double.expire_tokens()  # the VTN forgot it (expired): 401, one fresh token, done
    assert ch.run_once(poll=True)
    assert ch.client.tokens_fetched == 2
    assert len(vtn.double.unauthorized) == 1
    now[0] += 0.8 * 3600 + 1  # 80 % of its life: renewed before the VTN refuses it
    assert ch.run_once(poll=True)
    assert ch.client.tokens_fetched == 3 and len(vtn.double.unauthorized) == 1
    vtn.double.token_ttl_s = 30  # a short-lived token: renewed at half its life, not per call
    now[0] += 3600
    assert ch.run_once(poll=True) and ch.client.tokens_fetched == 4
    now[0] += 14
    assert ch.run_once(poll=True) and ch.client.tokens_fetched == 4
    now[0] += 2
    assert ch.run_once(poll=True) and ch.client.tokens_fetched == 5
    assert len(vtn.double.unauthorized) == 1
    assert vtn.ven_violations() == []


@pytest.mark.parametrize(("life_s", "after_s"), [(3600, 2880), (300, 240), (120, 60),
                                                  (30, 15), (1, 0.5)])
def test_when_a_token_is_renewed(life_s, after_s):
    assert renew_after_s(life_s) == pytest.approx(after_s)


def test_wrong_secret_is_an_error_and_nothing_else_happens(vtn, tmp_path):
    ch = vtn.channel(tmp_path, client_secret="Wrong-S3cret-9876543210")
    assert not ch.run_once()
    assert ch.status()["down"] == "unauthorized"
    assert vtn.double.objects("vens") == []


def test_a_slow_vtn_never_blocks_the_daemon(vtn, tmp_path):
    vtn.bl.create_event(limit_event(vtn.program["id"], W0, 4, 5.0))
    ch = vtn.channel(tmp_path, timeout_s=60.0)  # a call to the held VTN lasts 60 s or more
    assert ch.run_once()
    vtn.double.hold()  # from now on the VTN does not answer
    ch.start()  # the worker thread: it will sit in a call to the VTN
    svc = make_service()
    done = threading.Event()

    def cycle():
        publish_envelope(ch, svc, make_envelope())
        pump(ch, svc, FLEX_T0)
        done.set()

    t = threading.Thread(target=cycle)
    t.start()
    t.join(45)  # below the time-out: the cycle must not need the VTN at all
    assert done.is_set() and not vtn.double.gate.is_set()
    assert len(ch.outbox) >= 2  # the envelope and the answer wait
    vtn.double.release()
    ch.close(10.0)
    assert len(ch.outbox) == 0
    assert vtn.ven_violations() == []


def test_the_ven_never_sends_a_body_the_spec_refuses(vtn, tmp_path):
    ch = vtn.channel(tmp_path)
    assert ch.run_once()
    before = len(vtn.double.calls)
    with pytest.raises(VtnError) as err:
        ch.client.call("POST", "/reports", body={"eventID": "e-1", "resources": []})
    assert err.value.kind == "invalid_body" and "clientName" in str(err.value)
    assert len(vtn.double.calls) == before


def test_tokens_and_secrets_never_in_logs(tmp_path, caplog):
    v = start_vtn(token_ttl_s=3600)
    try:
        caplog.set_level(logging.DEBUG)
        ev = v.bl.create_event(limit_event(v.program["id"], W0, 4, 5.0))
        ch = v.channel(tmp_path / "a")
        svc = make_service()
        assert ch.run_once()
        _cycle(ch, svc)
        v.double.expire_tokens()
        assert ch.run_once(poll=True)
        bad = v.channel(tmp_path / "b", client_secret="Wrong-S3cret-9876543210")
        bad.run_once()
        texts = [caplog.text, repr(ch), repr(ch.cfg), repr(ch.client), repr(bad.cfg),
                 json.dumps(ch.status()), str(ch.state)]
        try:
            bad.client.call("GET", "/events")
        except VtnError as err:
            texts += [str(err), repr(err)]
        secrets = [VEN_SECRET, BL_SECRET, "Wrong-S3cret-9876543210", *v.double.issued]
        assert len(v.double.issued) >= 3
        for text in texts:
            for s in secrets:
                assert s not in text
        assert _reports(v, ev["id"], "ack")
        ch.close(0)
        bad.close(0)
    finally:
        v.bl.close()
        v.server.stop()


def test_retries_are_bounded_and_a_pass_keeps_its_deadline(vtn, tmp_path):
    ch = vtn.channel(tmp_path, retries=2, timeout_s=1.0)
    assert ch.run_once()
    vtn.double.down = True  # 503 on every call: retried twice, then given up
    before = len(vtn.double.calls)
    with pytest.raises(VtnError) as err:
        ch.client.call("GET", "/events", params={"programID": vtn.program["id"]})
    assert err.value.kind == "http" and err.value.status == 503
    assert len(vtn.double.calls) - before == 3
    vtn.double.down = False
    vtn.double.hold()  # no answer at all: the pass ends by its budget
    t = time.monotonic()
    assert not ch.run_once(budget_s=2.0, poll=True)
    assert time.monotonic() - t < 2.0 + 1.0 + 5.0  # budget + one call's time-out + slack
    vtn.double.release()
    assert ch.run_once(poll=True)
    assert vtn.ven_violations() == []


@pytest.mark.parametrize("status", [400, 413])  # 413: e.g. a proxy's body size limit
def test_a_report_the_vtn_refuses_for_good_is_filed_and_the_others_go_on(vtn, tmp_path,
                                                                         status):
    ev = vtn.bl.create_event(limit_event(vtn.program["id"], W0, 4, 5.0))
    ch = vtn.channel(tmp_path)
    assert ch.run_once()
    svc = make_service()
    publish_envelope(ch, svc, make_envelope())
    pump(ch, svc, FLEX_T0)
    assert [e["kind"] for _, e in ch.outbox.entries()] == ["envelope", "ack", "status"]
    vtn.double.fail_next = [status]  # the first report is refused for good: not retried
    assert ch.run_once(poll=False)
    failed = sorted(p.name for p in (tmp_path / "outbox" / "failed").iterdir())
    assert len(failed) == 2 and failed[1] == failed[0] + ".reason.txt"
    assert str(status) in (tmp_path / "outbox" / "failed" / failed[1]).read_text()
    assert len(ch.outbox) == 0
    assert [r["reportName"].split(":")[0] for r in vtn.double.objects("reports")] == [
        "ack", "status"]
    assert _reports(vtn, ev["id"], "ack")


def test_an_edit_within_the_same_modification_time_is_a_new_version(vtn, tmp_path):
    """A VTN whose modificationDateTime does not tell two quick updates apart: the content
    tells them apart."""
    _, ev, ch, svc = _accepted(vtn, tmp_path, 4)
    stored = vtn.double.store["events"][ev["id"]]
    vtn.double.store["events"][ev["id"]] = {**stored, "intervals": [
        {**iv, "payloads": [{"type": "IMPORT_CAPACITY_LIMIT", "values": [4.0]}]}
        for iv in stored["intervals"]]}
    assert ch.run_once(poll=True)
    [m] = _pending(ch)
    assert (m["power_kw"], m["revision"]) == (4.0, 2)  # the same stamp: revision 1 + 1
    _cycle(ch, svc)
    rid = uuid.uuid5(NAMESPACE, f"{vtn.url}|{ev['id']}|0")
    assert svc.commitments[rid].request.power_kw == 4.0
    assert ch.run_once(poll=True) and ch.receive() == []  # and only once
    assert vtn.ven_violations() == []


def test_events_for_other_vens_are_ignored_and_a_retargeted_one_is_revoked(
        vtn, tmp_path, monkeypatch):
    pid = vtn.program["id"]
    group = vtn.bl.create_event({**limit_event(pid, W0, 4, 5.0), "targets": ["group-north"]})
    ch = vtn.channel(tmp_path)
    svc = make_service()
    assert ch.run_once()
    assert _pending(ch) == []  # not (yet) in group-north: the VTN does not show it
    [ven] = vtn.double.objects("vens")
    vtn.bl._do("PUT", f"/vens/{ven['id']}", json={  # BL puts the building in the group
        "objectType": "BL_VEN_REQUEST", "clientID": VEN_ID, "venName": ven["venName"],
        "targets": ["group-north"]})
    assert ch.run_once(poll=True)
    assert [m["request_id"] for m in _pending(ch)] == [
        str(uuid.uuid5(NAMESPACE, f"{vtn.url}|{group['id']}|0"))]
    _cycle(ch, svc)
    # a VTN that does not filter by targets: the VEN tells by itself
    monkeypatch.setattr(vtn.double, "_visible", lambda *a: True)
    other = vtn.bl.create_event({**limit_event(pid, W0 + 4 * Q, 4, 5.0),
                                 "targets": ["another-building"]})
    body = {k: v for k, v in group.items() if k in limit_event(pid, W0, 1, 0.0)}
    vtn.bl.update_event(group["id"], {**body, "targets": ["group-south"]})
    assert ch.run_once(poll=True)
    got = _msgs(ch.receive())
    assert [(m["type"], m["request_id"]) for m in got] == [
        ("FlexRequestRevocation", str(uuid.uuid5(NAMESPACE, f"{vtn.url}|{group['id']}|0")))]
    assert other["id"] not in ch.state["events"]  # not ours: looked at again every poll
    assert ch.run_once(poll=True) and ch.receive() == []
    assert vtn.ven_violations() == []


def test_an_event_missing_from_one_listing_is_not_taken_for_deleted(vtn, tmp_path, monkeypatch):
    """Pages shift when another event is deleted between two of them: an event absent from
    the list but still there by id keeps its requests."""
    _, ev, ch, svc = _accepted(vtn, tmp_path, 4)
    search = vtn.double._search
    monkeypatch.setattr(vtn.double, "_search", lambda coll, q, c: [
        o for o in search(coll, q, c) if o["id"] != ev["id"]])
    assert ch.run_once(poll=True)
    assert _pending(ch) == [] and ch.state["events"][ev["id"]]["live"]
    monkeypatch.undo()
    vtn.bl.delete_event(ev["id"])  # really gone: revoked
    assert ch.run_once(poll=True)
    assert [m["type"] for m in _msgs(ch.receive())] == ["FlexRequestRevocation"]
    assert vtn.ven_violations() == []


def test_a_vtn_echoing_the_secret_or_the_token_does_not_put_them_in_errors():
    secret, token = "Echoed-S3cret-0123456789", "Echoed-T0ken-0123456789"

    def vtn(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/auth/server":
            return httpx.Response(200, json={"tokenURL": "http://vtn/auth/token"})
        if request.url.path == "/auth/token":
            return httpx.Response(200, json={"access_token": token, "token_type": "Bearer",
                                             "expires_in": 3600})
        return httpx.Response(400, json={"title": "Bad Request", "detail":
                                         f"token {token} / secret {secret} not liked"})

    client = VtnClient("http://vtn", "ven-1", secret, transport=httpx.MockTransport(vtn))
    with pytest.raises(VtnError) as err:
        client.call("GET", "/events")
    text = f"{err.value} {err.value!r}"
    assert "not liked" in text and secret not in text and token not in text
    client.close()
