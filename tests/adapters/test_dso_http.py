"""The DSO HTTP API: auth, limits, polling, revocation, OpenAPI; one real uvicorn server."""

import json
import logging
import threading
import time
import uuid
from datetime import timedelta

import httpx
import pytest
from fastapi.testclient import TestClient

from adapters.dso.auth import TokenStore, load_tokens
from adapters.dso.http_api import HttpChannel, create_app, serve, stop
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.flex.pump import publish_envelope, pump
from tests.support.factories import FLEX_SITE as SITE
from tests.support.factories import FLEX_T0 as T0
from tests.support.factories import make_envelope, make_service, req

GOOD = "good-token-0123456789abcdef"
EXPIRED = "old-token-0123456789abcdef"
OTHER = "other-site-token-0123456789"
TOKENS = {"tokens": [
    {"name": "dso", "token": GOOD, "sites": [SITE]},
    {"name": "old", "token": EXPIRED, "sites": [SITE], "expires_at": "2021-11-20T12:00:00Z"},
    {"name": "neighbour", "token": OTHER, "sites": ["ch-other"]},
]}
H = {"Authorization": f"Bearer {GOOD}"}


@pytest.fixture
def api():
    ch = HttpChannel(SITE, clock=lambda: T0)
    svc = make_service()
    app = create_app(ch, TokenStore.from_json(json.dumps(TOKENS)), max_body_bytes=20_000)
    with TestClient(app) as client:
        yield client, ch, svc


def post(client, body, headers=H):
    return client.post("/v1/requests", content=json.dumps(body), headers={
        **headers, "Content-Type": "application/json"})


def answer(client, rid):
    r = client.get(f"/v1/requests/{rid}", headers=H)
    assert r.status_code == 200, r.text
    return r.json()


def code(msg: dict) -> str:
    return msg.get("reason_code") or msg["result"]


def test_envelope_404_until_published_then_served(api):
    client, ch, svc = api
    assert client.get("/v1/envelopes/latest", headers=H).status_code == 404
    env = publish_envelope(ch, svc, make_envelope())
    got = client.get("/v1/envelopes/latest", headers=H)
    assert got.status_code == 200 and got.json()["envelope_id"] == env["envelope_id"]
    assert client.get("/v1/health").json()["envelope_published"] is True


def test_valid_request_is_received_then_accepted_by_polling(api):
    client, ch, svc = api
    publish_envelope(ch, svc, make_envelope())
    body = req()
    r = post(client, body)
    assert r.status_code == 202 and r.json()["request_id"] == body["request_id"]
    received = r.json()["received_id"]
    assert answer(client, body["request_id"])["pending"] == 1
    assert client.get(f"/v1/receipts/{received}", headers=H).json()["state"] == "PENDING"
    pump(ch, svc, T0)
    view = answer(client, body["request_id"])
    assert view["response"]["result"] == "ACCEPTED" and view["status"]["status"] == "SCHEDULED"
    assert view["pending"] == 0
    receipt = client.get(f"/v1/receipts/{received}", headers=H).json()
    assert receipt["state"] == "ANSWERED" and receipt["answers"][0]["result"] == "ACCEPTED"
    st = client.get(f"/v1/requests/{body['request_id']}/status", headers=H).json()
    assert [s["status"] for s in st["statuses"]] == ["SCHEDULED"]
    assert client.get(f"/v1/requests/{uuid.uuid4()}", headers=H).status_code == 404
    assert client.get("/v1/requests/not-a-uuid", headers=H).status_code == 404


@pytest.mark.parametrize("headers, why", [
    ({}, "missing"), ({"Authorization": "Bearer nope-nope-nope"}, "invalid"),
    ({"Authorization": f"Bearer {EXPIRED}"}, "expired"),
    ({"Authorization": f"Basic {GOOD}"}, "missing"),
])
def test_missing_wrong_or_expired_tokens_get_401(api, headers, why):
    client, _, _ = api
    for r in (client.get("/v1/envelopes/latest", headers=headers), post(client, req(), headers)):
        assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
        assert r.json()["detail"]["reason_code"] == "UNAUTHORIZED"
        assert why in r.json()["detail"]["reason"] or why == "invalid"


def test_other_site_gets_403(api):
    client, ch, svc = api
    publish_envelope(ch, svc, make_envelope())
    r = client.get("/v1/envelopes/latest", headers={"Authorization": f"Bearer {OTHER}"})
    assert r.status_code == 403
    r = post(client, req(site_id="ch-other"))  # our token, a body for another site
    assert r.status_code == 403 and r.json()["detail"]["reason_code"] == "WRONG_SITE"
    assert ch.queued() == 0


def test_limits_and_malformed_bodies(api):
    client, ch, _ = api
    big = req(reason="x" * 30_000)
    assert post(client, big).status_code == 413
    r = client.post("/v1/requests", content=json.dumps(req()),
                    headers={**H, "Content-Type": "text/plain"})
    assert r.status_code == 415
    cases = {
        "bad json": b"{not json",
        "wrong types": json.dumps(req(power_kw="lots")).encode(),
        "extra keys": json.dumps(req(colour="blue")).encode(),
        "not a request": json.dumps({"type": "FlexEnvelope", "schema_version": "1.0"}).encode(),
        "revocation": json.dumps({**req(), "type": "FlexRequestRevocation"}).encode(),
        "array": b"[]", "binary": b"\xff\xfe\x00",
    }
    for name, raw in cases.items():
        r = client.post("/v1/requests", content=raw,
                        headers={**H, "Content-Type": "application/json"})
        assert r.status_code == 422, name
        detail = r.json()["detail"]
        assert detail["reason_code"] == "MALFORMED" and detail["reason"], name
    assert "power_kw" in post(client, req(power_kw="lots")).json()["detail"]["reason"]
    assert ch.queued() == 0


def test_duplicate_conflict_late_overlap_and_nothing_lost(api):
    client, ch, svc = api
    publish_envelope(ch, svc, make_envelope())
    rid = str(uuid.uuid4())
    first = req(start_h=6.0, hours=2.0, rid=rid)
    late, overlap = req(start_h=0.0, hours=1.0), req(start_h=7.0, hours=2.0)
    for body in (first, first, req(start_h=6.0, hours=2.0, rid=rid, power=0.5), late, overlap):
        assert post(client, body).status_code == 202
    assert client.post("/v1/requests", content=b"{oops", headers={
        **H, "Content-Type": "application/json"}).status_code == 422
    pump(ch, svc, T0)
    view = answer(client, rid)
    assert view["response"]["result"] == "ACCEPTED"  # the conflict did not replace it
    assert code(view["last_answer"]) == "DUPLICATE_CONFLICT"
    assert code(answer(client, late["request_id"])["response"]) == "LEAD_TIME_TOO_SHORT"
    assert code(answer(client, overlap["request_id"])["response"]) == "OVERLAPS_ACTIVE_REQUEST"
    expired = req(start_h=10.0, hours=1.0)
    post(client, expired)
    pump(ch, svc, T0 + timedelta(minutes=31))
    assert code(answer(client, expired["request_id"])["response"]) == "ENVELOPE_EXPIRED"
    assert [w[3] for w in svc.windows()] == [rid]


def test_revocation_via_delete_and_the_delivery_report(api):
    client, ch, svc = api
    publish_envelope(ch, svc, make_envelope())
    rid, other = str(uuid.uuid4()), str(uuid.uuid4())
    post(client, req(rid=rid))
    post(client, req(start_h=1.0, hours=1.0, rid=other))
    pump(ch, svc, T0)
    r = client.request("DELETE", f"/v1/requests/{rid}", headers={
        **H, "Content-Type": "application/json"}, content=json.dumps({"reason": "solved"}))
    assert r.status_code == 202
    assert client.delete(f"/v1/requests/{uuid.uuid4()}", headers=H).status_code == 404
    pump(ch, svc, T0 + timedelta(minutes=5))
    statuses = client.get(f"/v1/requests/{rid}/status", headers=H).json()["statuses"]
    assert [s["status"] for s in statuses] == ["SCHEDULED", "REVOKED"]
    assert statuses[-1]["reason"] == "solved" and svc.windows()[0][3] == other
    client.delete(f"/v1/requests/{rid}", headers=H)  # again: nothing left to revoke
    pump(ch, svc, T0 + timedelta(minutes=6))
    statuses = client.get(f"/v1/requests/{rid}/status", headers=H).json()["statuses"]
    assert statuses[-1]["reason_code"] == "ALREADY_REVOKED"
    assert "cannot be revoked" in statuses[-1]["reason"]
    # the other request runs and settles; its report becomes available by polling
    assert client.get(f"/v1/requests/{other}/delivery", headers=H).status_code == 404
    start = T0 + timedelta(hours=1)
    for k in range(8):
        t = start + k * timedelta(minutes=15)
        svc.record(t, 0.0 if k < 4 else 1.0, t + timedelta(minutes=15))
    pump(ch, svc, T0 + timedelta(hours=3))
    rep = client.get(f"/v1/requests/{other}/delivery", headers=H)
    assert rep.status_code == 200 and rep.json()["type"] == "FlexDeliveryReport"
    assert answer(client, other)["status"]["status"] == "SUCCEEDED"


def test_openapi_and_docs_are_off_by_default(api):
    client, _, _ = api
    assert client.get("/openapi.json", headers=H).status_code == 404
    assert client.get("/docs", headers=H).status_code == 404


def test_openapi_and_docs_need_a_token_and_load_nothing_from_outside():
    ch = HttpChannel(SITE, clock=lambda: T0)
    app = create_app(ch, TokenStore.from_json(json.dumps(TOKENS)), docs=True)
    with TestClient(app) as client:
        assert client.get("/openapi.json").status_code == 401
        assert client.get("/docs").status_code == 401
        doc = client.get("/openapi.json", headers=H).json()
        for path in ("/v1/envelopes/latest", "/v1/requests", "/v1/requests/{request_id}",
                     "/v1/requests/{request_id}/status", "/v1/requests/{request_id}/delivery"):
            assert path in doc["paths"]
        assert "HTTPBearer" in doc["components"]["securitySchemes"]
        body = doc["paths"]["/v1/requests"]["post"]["requestBody"]["content"][
            "application/json"]
        assert "power_kw" in body["schema"]["properties"]
        page = client.get("/docs", headers=H)
        assert page.status_code == 200 and "/v1/requests" in page.text
        assert "power_kw" in page.text
        assert "http://" not in page.text and "https://" not in page.text  # no CDN
        assert "<script" not in page.text


def test_a_full_inbox_answers_429_and_loses_nothing_queued():
    ch = HttpChannel(SITE, clock=lambda: T0, max_pending=3, retry_after_s=42)
    app = create_app(ch, TokenStore.from_json(json.dumps(TOKENS)))
    with TestClient(app) as client:
        codes = [post(client, req(rid=str(uuid.uuid4()))).status_code for _ in range(5)]
        assert codes == [202, 202, 202, 429, 429]
        r = post(client, req(rid=str(uuid.uuid4())))
        assert r.headers["Retry-After"] == "42" and r.json()["detail"]["reason_code"] == "BUSY"
        assert len(ch.receive()) == 3  # what was queued is all there
        assert post(client, req(rid=str(uuid.uuid4()))).status_code == 202  # room again


def test_tokens_never_reach_logs_or_error_bodies(api, caplog):
    client, ch, svc = api
    caplog.set_level(logging.DEBUG)
    publish_envelope(ch, svc, make_envelope())
    texts = []
    for token in (GOOD, EXPIRED, OTHER, "wrong-" + GOOD):
        h = {"Authorization": f"Bearer {token}"}
        texts += [client.get("/v1/envelopes/latest", headers=h).text,
                  post(client, req(), h).text, post(client, req(power_kw="lots"), h).text,
                  client.get(f"/v1/requests/{uuid.uuid4()}", headers=h).text]
    pump(ch, svc, T0)
    assert caplog.records  # something was logged (the refusals)
    for token in (GOOD, EXPIRED, OTHER):
        assert token not in caplog.text
        assert not any(token in t for t in texts[4:])  # bodies of the non-200 answers
    assert "power_kw" not in caplog.text  # no bodies either


def test_token_loading(tmp_path):
    f = tmp_path / "tokens.json"
    f.write_text(json.dumps(TOKENS))
    store = load_tokens(env={"PROSUMER_DSO_TOKENS_FILE": str(f)})
    assert store.check(GOOD, T0)[0].name == "dso" and store.check(EXPIRED, T0) == (None, "expired")
    assert load_tokens(env={"PROSUMER_DSO_TOKENS": json.dumps(TOKENS)}).check(OTHER, T0)[0]
    assert GOOD not in repr(store.tokens)
    for bad in ({"tokens": [{"token": "short", "sites": [SITE]}]},
                {"tokens": [{"token": GOOD, "sites": []}]},
                {"tokens": [{"token": GOOD, "sites": [SITE], "expires_at": "2021-01-01"}]}):
        with pytest.raises(ConfigError):
            TokenStore.from_json(json.dumps(bad))
    with pytest.raises(ConfigError):
        load_tokens(env={})


def test_real_server_with_a_daemon_thread(api):
    """uvicorn on 127.0.0.1 (free port); the daemon re-solves as soon as a request arrives."""
    _, ch, svc = api
    publish_envelope(ch, svc, make_envelope())
    app = create_app(ch, TokenStore.from_json(json.dumps(TOKENS)))
    server, thread, port = serve(app)
    done = threading.Event()

    def daemon():
        while not done.is_set():
            if ch.received.wait(0.05):
                pump(ch, svc, T0)

    worker = threading.Thread(target=daemon)
    worker.start()
    try:
        base = f"http://127.0.0.1:{port}"
        bodies = [req(start_h=1.0 + 0.5 * k, hours=0.5) for k in range(12)]

        def send(body):
            with httpx.Client(base_url=base, headers=H, timeout=5) as c:
                assert c.post("/v1/requests", json=body).status_code == 202

        senders = [threading.Thread(target=send, args=(b,)) for b in bodies]
        for t in senders:
            t.start()
        for t in senders:
            t.join()
        with httpx.Client(base_url=base, headers=H, timeout=5) as c:
            assert c.get("/v1/health").json()["status"] == "ok"
            assert httpx.get(f"{base}/v1/envelopes/latest").status_code == 401
            deadline, results = time.monotonic() + 10, {}
            while time.monotonic() < deadline and len(results) < len(bodies):
                for b in bodies:
                    view = c.get(f"/v1/requests/{b['request_id']}").json()
                    if view["response"]:
                        results[b["request_id"]] = view["response"]["result"]
                time.sleep(0.02)
        assert set(results.values()) == {"ACCEPTED"} and len(results) == len(bodies)
        assert len(svc.windows()) == len(bodies)
    finally:
        done.set()
        worker.join()
        stop(server, thread)
    assert not thread.is_alive()
