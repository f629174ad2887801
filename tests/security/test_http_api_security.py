"""Security of the DSO HTTP API (issue 6, item 4): every protected endpoint refuses missing,
malformed, wrong and expired tokens (401 + ``WWW-Authenticate: Bearer``) and tokens or bodies for
another site (403); request bodies are size-limited (413) whether or not a Content-Length is sent;
nothing is queued for the daemon by a refused call; error bodies never echo a token.

The functional API tests are in ``tests/adapters/test_dso_http.py``; this file sweeps the whole
surface.
"""

from __future__ import annotations

import json
import uuid
from datetime import timedelta

import pytest
from fastapi.testclient import TestClient

from adapters.dso.auth import TokenStore, digest
from adapters.dso.http_api import HttpChannel, create_app
from prosumer_daemon.flex.pump import publish_envelope, pump
from tests.support.factories import FLEX_SITE as SITE
from tests.support.factories import FLEX_T0 as T0
from tests.support.factories import make_envelope, make_service, req

GOOD = "sec-good-token-0123456789abcdef"
EXPIRED = "sec-expired-token-0123456789ab"
EXPIRES_NOW = "sec-expires-now-token-01234567"
OTHER = "sec-other-site-token-0123456789"
HASHED = "sec-hashed-token-0123456789abcd"
TOKENS = {"tokens": [
    {"name": "dso", "token": GOOD, "sites": [SITE]},
    {"name": "old", "token": EXPIRED, "sites": [SITE], "expires_at": "2021-11-20T12:00:00Z"},
    {"name": "edge", "token": EXPIRES_NOW, "sites": [SITE],
     "expires_at": T0.isoformat()},  # expires exactly at the server's now
    {"name": "neighbour", "token": OTHER, "sites": ["ch-other"]},
    {"name": "hashed", "sha256": digest(HASHED).hex(), "sites": [SITE]},
]}
LIMIT = 8_000


@pytest.fixture
def api():
    ch = HttpChannel(SITE, clock=lambda: T0)
    svc = make_service()
    app = create_app(ch, TokenStore.from_json(json.dumps(TOKENS)), max_body_bytes=LIMIT)
    with TestClient(app) as client:
        publish_envelope(ch, svc, make_envelope())
        rid = str(uuid.uuid4())
        r = client.post("/v1/requests", json=req(rid=rid),
                        headers={"Authorization": f"Bearer {GOOD}"})
        assert r.status_code == 202
        pump(ch, svc, T0)
        yield client, ch, svc, rid


def _calls(rid: str) -> list[tuple[str, str, dict]]:
    body = {"content": json.dumps(req()), "headers": {"Content-Type": "application/json"}}
    return [("GET", "/v1/envelopes/latest", {}), ("POST", "/v1/requests", body),
            ("GET", f"/v1/requests/{rid}", {}), ("DELETE", f"/v1/requests/{rid}", {}),
            ("GET", f"/v1/requests/{rid}/status", {}), ("GET", f"/v1/requests/{rid}/delivery", {}),
            ("GET", f"/v1/receipts/{uuid.uuid4()}", {})]


def _send(client, method, path, kw, auth: str | None):
    headers = dict(kw.get("headers", {}))
    if auth is not None:
        headers["Authorization"] = auth
    return client.request(method, path, content=kw.get("content"), headers=headers)


@pytest.mark.parametrize("auth", [
    None, "", "Bearer", "Bearer ", f"Basic {GOOD}", f"Token {GOOD}", GOOD,
    "Bearer wrong-token-0123456789abcdef", f"Bearer {GOOD[:-1]}", f"Bearer {GOOD}x",
    f"Bearer {GOOD.upper()}", f"Bearer {EXPIRED}", f"Bearer {EXPIRES_NOW}",
    f"Bearer {digest(HASHED).hex()}",  # the stored digest is not a token
])
def test_every_endpoint_refuses_bad_tokens_with_401(api, auth):
    client, ch, svc, rid = api
    queued = ch.queued()
    for method, path, kw in _calls(rid):
        r = _send(client, method, path, kw, auth)
        assert r.status_code == 401, (method, path, auth, r.status_code)
        assert r.headers["www-authenticate"].startswith("Bearer")
        assert r.json()["detail"]["reason_code"] == "UNAUTHORIZED"
        for secret in (GOOD, EXPIRED, EXPIRES_NOW, HASHED):
            assert secret not in r.text
    assert ch.queued() == queued and len(svc.windows()) == 1


def test_expired_token_reason_and_hashed_token_is_accepted(api):
    client, _, _, _ = api
    r = client.get("/v1/envelopes/latest", headers={"Authorization": f"Bearer {EXPIRED}"})
    assert "expired" in r.json()["detail"]["reason"]
    ok = client.get("/v1/envelopes/latest", headers={"Authorization": f"Bearer {HASHED}"})
    assert ok.status_code == 200


def test_a_token_for_another_site_gets_403_everywhere(api):
    client, ch, svc, rid = api
    queued = ch.queued()
    for method, path, kw in _calls(rid):
        r = _send(client, method, path, kw, f"Bearer {OTHER}")
        assert r.status_code == 403, (method, path, r.status_code)
        assert r.json()["detail"]["reason_code"] == "WRONG_SITE"
    assert ch.queued() == queued and len(svc.windows()) == 1


def test_a_body_for_another_site_gets_403(api):
    client, ch, _, _ = api
    queued = ch.queued()
    r = client.post("/v1/requests", json=req(site_id="ch-other"),
                    headers={"Authorization": f"Bearer {GOOD}"})
    assert r.status_code == 403 and r.json()["detail"]["reason_code"] == "WRONG_SITE"
    assert ch.queued() == queued


def test_bodies_are_size_limited_with_and_without_content_length(api):
    client, ch, _, rid = api
    queued = ch.queued()
    h = {"Authorization": f"Bearer {GOOD}", "Content-Type": "application/json"}
    big = json.dumps(req(reason="x" * (2 * LIMIT))).encode()
    assert client.post("/v1/requests", content=big, headers=h).status_code == 413

    def chunks():  # no Content-Length: the server must count while streaming
        for _ in range(4 * LIMIT // 1000):
            yield b" " * 1000

    r = client.post("/v1/requests", content=chunks(), headers=h)
    assert r.status_code == 413 and "exceeds" in r.json()["detail"]["reason"]
    r = client.post("/v1/requests", content=b"{}",
                    headers={**h, "Content-Length": str(10 * LIMIT)})
    assert r.status_code in (400, 413)  # a lying Content-Length never gets through
    r = client.request("DELETE", f"/v1/requests/{rid}", content=b" " * (2 * LIMIT), headers=h)
    assert r.status_code == 413
    assert ch.queued() == queued


def test_health_is_public_but_says_nothing_secret(api):
    client, _, _, rid = api
    r = client.get("/v1/health")
    assert r.status_code == 200
    assert set(r.json()) == {"status", "time", "envelope_published", "queued"}
    assert rid not in r.text and SITE not in r.text


def test_tokens_stop_working_when_they_expire(api):
    """The same token is valid before ``expires_at`` and refused from that instant on."""
    ch = HttpChannel(SITE, clock=lambda: T0)
    now = [T0 - timedelta(seconds=1)]
    app = create_app(ch, TokenStore.from_json(json.dumps(TOKENS)), clock=lambda: now[0])
    with TestClient(app) as client:
        h = {"Authorization": f"Bearer {EXPIRES_NOW}"}
        assert client.get("/v1/envelopes/latest", headers=h).status_code == 404  # authorised
        now[0] = T0
        assert client.get("/v1/envelopes/latest", headers=h).status_code == 401
