"""Fuzzing every DSO message path (issue 6, bad input): ``parse_message``, ``FlexService.handle``,
the file channel with ``pump``, and the HTTP API. Each input either works or is refused with a
clear error (``InputError``; a file in ``rejected/`` with a reason; HTTP 4xx with a reason code),
nothing else is raised (no 500), and after any stream of bad messages the accepted request and
the published envelope are unchanged.

Inputs: mutations (``tests.support.mutations``) of a valid FlexRequest, FlexRequestRevocation and
FlexEnvelope, serialised with NaN/Infinity literals allowed, broken JSON text, random bytes.
"""

from __future__ import annotations

import json
import tempfile
import uuid
from pathlib import Path

from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adapters.dso.auth import TokenStore
from adapters.dso.files import FileChannel
from adapters.dso.http_api import HttpChannel, create_app
from prosumer_daemon.errors import InputError
from prosumer_daemon.flex.messages import FlexActivationStatus, FlexRequestResponse
from prosumer_daemon.flex.pump import publish_envelope, pump
from prosumer_daemon.flex.wire import parse_message
from tests.support.factories import FLEX_SITE as SITE
from tests.support.factories import FLEX_T0 as T0
from tests.support.factories import make_envelope, make_service, req, revocation
from tests.support.mutations import broken_text, mutated

FUZZ = settings(max_examples=100, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
ENV = make_envelope()
ENV_DOC = ENV.message.model_dump(mode="json")
KEPT = str(uuid.UUID(int=1))  # the request accepted before the bad stream
KEPT_BODY = req(start_h=6.0, hours=2.0, rid=KEPT)
BASES = [KEPT_BODY, req(start_h=1.0, hours=1.0), revocation(uuid.uuid4()), ENV_DOC,
         {"type": "FlexActivationStatus", "schema_version": "1.0"}]


def _dumps(doc) -> bytes:
    return json.dumps(doc, allow_nan=True).encode("utf-8", errors="surrogatepass")


RAW = st.one_of(
    st.sampled_from(BASES).flatmap(mutated).map(_dumps),
    st.sampled_from(BASES[:3]).flatmap(lambda d: broken_text(json.dumps(d)))
    .map(lambda s: s.encode("utf-8", errors="surrogatepass")),
    st.binary(max_size=200),
    st.sampled_from([b"", b"null", b"[]", b"{}", b"1e999", b"NaN", b"\"x\"", b"[" * 5000,
                     b"{\"type\": \"FlexRequest\"}",
                     b"{\"type\": \"FlexRequest\", \"schema_version\": \"1.0\"}"]),
)
STREAM = st.lists(RAW, min_size=1, max_size=8)


def _service():
    svc = make_service()
    svc.publish(ENV)
    first = svc.handle(json.dumps(KEPT_BODY), T0)
    assert first.result == "ACCEPTED"
    svc.drain()
    return svc


def _kept(svc) -> list:
    return [w for w in svc.windows() if w[3] == KEPT]


@FUZZ
@given(RAW)
def test_parse_message_returns_a_model_or_raises_input_error(raw):
    try:
        msg = parse_message(raw)
    except InputError as err:
        assert str(err).strip()
    else:
        assert msg.type in {"FlexRequest", "FlexRequestRevocation", "FlexEnvelope",
                            "FlexRequestResponse", "FlexActivationStatus", "FlexDeliveryReport"}


@FUZZ
@given(STREAM)
def test_service_survives_a_stream_and_keeps_what_it_accepted(stream):
    svc = _service()
    kept = _kept(svc)
    for raw in stream:
        before = svc.windows()
        try:
            out = svc.handle(raw, T0)
        except InputError as err:
            assert str(err).strip()
            out = None
        if out is None or (isinstance(out, FlexRequestResponse) and out.result == "REJECTED"):
            assert svc.windows() == before  # a refused message changes nothing
            if out is not None:
                assert out.reason_code and out.reason
        else:
            assert isinstance(out, FlexRequestResponse | FlexActivationStatus)
        svc.drain()
    assert svc.latest is ENV and svc.latest.message.model_dump(mode="json") == ENV_DOC
    assert _kept(svc) == kept or _legitimately_changed(svc)


def _legitimately_changed(svc) -> bool:
    """The stream held a valid higher revision of the kept request, which replaces it (a valid
    revocation of it cannot arise: the revocation base names another request)."""
    return any(str(rid) == KEPT and rev > 1 and resp.result == "ACCEPTED"
               for (rid, rev), (_, resp) in svc.responses.items())


_ROOT = Path(tempfile.mkdtemp(prefix="fuzz-dso-"))
_N = iter(range(10**9))


@settings(FUZZ, max_examples=50)
@given(STREAM)
def test_file_channel_files_every_input_and_keeps_the_envelope(stream):
    ch = FileChannel(_ROOT / f"d{next(_N)}", settle_s=0.0, clock=lambda: T0)
    svc = make_service()
    publish_envelope(ch, svc, ENV)
    (ch.inbox / "kept.json").write_text(json.dumps(KEPT_BODY))
    pump(ch, svc, T0)
    latest = (ch.outbox / "envelope-latest.json").read_bytes()
    kept = _kept(svc)
    assert kept
    for k, raw in enumerate(stream):
        (ch.inbox / f"bad-{k}.json").write_bytes(raw)
    actions = pump(ch, svc, T0)  # never raises
    assert list(ch.inbox.iterdir()) == []  # every file was archived or rejected
    filed = {p.name for p in ch.archive.iterdir()} | {p.name for p in ch.rejected.iterdir()}
    for k in range(len(stream)):
        assert any(name.endswith(f"bad-{k}.json") or f"bad-{k}.json." in name
                   for name in filed), k
    for p in ch.rejected.glob("*.json*"):
        if not p.name.endswith(".reason.txt"):
            assert p.with_name(p.name + ".reason.txt").read_text().strip()
    assert all(a.kind in {"reply", "publish", "reject"} for a in actions)
    assert (ch.outbox / "envelope-latest.json").read_bytes() == latest
    assert _kept(svc) == kept or _legitimately_changed(svc)


GOOD = "fuzz-good-token-0123456789"
TOKENS = TokenStore.from_json(json.dumps({"tokens": [
    {"name": "dso", "token": GOOD, "sites": [SITE]},
    {"name": "other", "token": "fuzz-other-token-012345", "sites": ["ch-other"]}]}))
H = {"Authorization": f"Bearer {GOOD}", "Content-Type": "application/json"}
HEADERS = st.one_of(
    st.just(H),
    st.builds(lambda a, c: {"Authorization": a, "Content-Type": c},
              st.sampled_from([f"Bearer {GOOD}", "Bearer ", "Bearer x", f"bearer {GOOD}",
                               f"Bearer {GOOD} extra", "Bearer fuzz-other-token-012345",
                               f"Basic {GOOD}", ""]) | st.text(
                  st.characters(min_codepoint=32, max_codepoint=126), max_size=30),
              st.sampled_from(["application/json", "application/json; charset=utf-8",
                               "text/plain", "application/merge-patch+json", "", "*/*",
                               "application/x-www-form-urlencoded"])),
)


@settings(FUZZ, max_examples=60)
@given(st.lists(st.tuples(RAW, HEADERS), min_size=1, max_size=6), st.binary(max_size=80))
def test_http_api_answers_4xx_with_a_reason_and_loses_nothing(calls, delete_body):
    ch = HttpChannel(SITE, clock=lambda: T0)
    svc = make_service()
    app = create_app(ch, TOKENS, max_body_bytes=4_000)
    with TestClient(app) as client:  # server exceptions would be re-raised here
        env = publish_envelope(ch, svc, ENV)
        assert client.post("/v1/requests", content=json.dumps(KEPT_BODY),
                           headers=H).status_code == 202
        pump(ch, svc, T0)
        kept = _kept(svc)
        assert kept
        for raw, headers in calls:
            r = client.post("/v1/requests", content=raw, headers=headers)
            assert r.status_code in {202, 401, 403, 413, 415, 422}, (r.status_code, r.text)
            if r.status_code != 202:
                detail = r.json()["detail"]
                assert detail["reason_code"] and detail["reason"]
        other = str(uuid.uuid4())
        for rid in (other, "not-a-uuid", "%00", "../../etc/passwd"):
            r = client.request("DELETE", f"/v1/requests/{rid}", content=delete_body, headers=H)
            assert r.status_code in {404, 422}, (rid, r.status_code, r.text)
            r = client.get(f"/v1/requests/{rid}", headers=H)
            assert r.status_code == 404
        pump(ch, svc, T0)
        assert client.get("/v1/envelopes/latest", headers=H).json() == env
        assert _kept(svc) == kept or _legitimately_changed(svc)
        view = client.get(f"/v1/requests/{KEPT}", headers=H).json()
        assert view["response"]["result"] == "ACCEPTED"
