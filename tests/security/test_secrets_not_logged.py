"""Secrets never appear in logs or exception texts (issue 6, item 4).

The production logging set-up (``prosumer_daemon.runtime.logging.configure(json=True)``, at
DEBUG here so that library chatter is included) is active while code paths that handle secrets
run: the historian engine from the environment with a password, credentials files, a failed
database connection, a point map with ``password_env``, a failed OPC UA login against a real
Basic256Sha256 SignAndEncrypt server (``adapters.sim.SimOpcUaServer``), DSO API tokens on good
and bad calls, bad token files, and a careless ``log.info(password=…)``. Every captured line and
every exception text is searched for each secret.

OPC UA transport security itself (SignAndEncrypt with user/password works; an untrusted client
certificate is refused with BadCertificateUntrusted and nothing is written) is asserted in
``tests/adapters/test_opcua_device.py::test_sign_and_encrypt_with_user_password`` and
``::test_untrusted_client_certificate_rejected``; the login here re-asserts the first over the
same fixtures (a secure session succeeds with the right password, fails with a wrong one).
"""

from __future__ import annotations

import io
import json
import logging
import sys
import uuid
from datetime import UTC, datetime
from pathlib import Path

import pytest
import structlog
from fastapi.testclient import TestClient

from adapters.dso.auth import TokenStore, load_tokens
from adapters.dso.http_api import HttpChannel, create_app
from adapters.errors import DeviceError
from adapters.historian_sql import SqlHistorian, StorageError, engine_from_env, parse_mapping
from adapters.historian_sql.connection import resolve_url
from adapters.opcua.device import OpcUaDevice
from adapters.points import load_point_map
from adapters.sim.plc_servers import SimOpcUaServer, make_certificate
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.flex.pump import publish_envelope, pump
from prosumer_daemon.runtime import logging as runtime_logging
from tests.support.factories import FLEX_SITE as SITE
from tests.support.factories import FLEX_T0 as T0
from tests.support.factories import make_envelope, make_service, req

ROOT = Path(__file__).resolve().parents[2]
DB_PW = "Db-S3cret-pw-7781"
FILE_PW = "File-S3cret-pw-9932"
PLC_PW = "Plc-S3cret-pw-4410"
WRONG_PW = "Wrong-S3cret-pw-0077"
TOKEN = "Dso-S3cret-token-0123456789"
BAD_TOKEN = "Dso-Guessed-token-987654321"
SECRETS = (DB_PW, FILE_PW, PLC_PW, WRONG_PW, TOKEN, BAD_TOKEN)
MAPPING = {"tables": {"meas": {"name": "measurements", "layout": "long"}},
           "signals": {"t_dhw_c": {"table": "meas", "tag": "DHW.T", "max_age": "30min"}}}


@pytest.fixture
def json_logs(monkeypatch, request):
    """Production JSON logging into a buffer standing in for stderr (structlog and the standard
    library both write there), at the level given by indirect parametrisation (default DEBUG,
    so that library chatter is included); the previous set-up is restored after the test."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    buf = io.StringIO()
    monkeypatch.setattr(sys, "stderr", buf)
    runtime_logging.configure(json=True, level=getattr(request, "param", "DEBUG"))
    yield buf.getvalue
    structlog.reset_defaults()
    root.handlers[:], root.level = handlers, level


def _texts(err: BaseException) -> list[str]:
    """The exception, its cause/context chain and their reprs."""
    out, seen = [], set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        out += [str(err), repr(err), *map(str, getattr(err, "problems", []) or [])]
        err = err.__cause__ or err.__context__
    return out


def _assert_clean(texts: list[str]) -> None:
    for text in texts:
        for secret in SECRETS:
            assert secret not in text, f"secret {secret!r} leaked in: {text[:300]}"


def test_historian_password_paths(json_logs, tmp_path):
    texts: list[str] = []
    env = {"PROSUMER_HISTORIAN_URL": "postgresql+psycopg://prosumer@127.0.0.1:1/historian",
           "PROSUMER_HISTORIAN_PASSWORD": DB_PW}
    engine = engine_from_env(environ=env, connect_timeout_s=1)
    assert engine.url.password == DB_PW  # the password did reach the engine
    hist = SqlHistorian(engine, parse_mapping(MAPPING))
    now = datetime(2021, 11, 15, 12, tzinfo=UTC)
    for _ in range(2):  # failed connection: logged once, a problem per signal
        got = hist.latest(["t_dhw_c"], now)
        assert got["t_dhw_c"].problem.startswith("historian unavailable")
        texts += [got["t_dhw_c"].problem, repr(hist), str(engine.url), repr(engine)]
    with pytest.raises(StorageError) as exc:
        hist.history("t_dhw_c", now.replace(hour=0), now)
    texts += _texts(exc.value)
    cred = tmp_path / "historian-password"
    cred.write_text(FILE_PW + "\n")
    bad_envs = [
        {**env, "PROSUMER_HISTORIAN_CREDENTIALS": str(cred)},  # password given twice
        {"PROSUMER_HISTORIAN_URL": f"postgresql://u:{DB_PW}@db/h",
         "PROSUMER_HISTORIAN_CREDENTIALS": str(cred)},  # in the URL and in the file
        {"PROSUMER_HISTORIAN_URL": f"::not a url://u:{DB_PW}@db"},
    ]
    for bad in bad_envs:
        with pytest.raises(ConfigError) as exc:
            resolve_url(environ=bad)
        texts += _texts(exc.value)
    url = resolve_url(environ={"PROSUMER_HISTORIAN_URL": "postgresql://u@db/h",
                               "PROSUMER_HISTORIAN_CREDENTIALS": str(cred)})
    assert url.password == FILE_PW
    texts += [str(url), repr(url)]
    engine.dispose()
    logs = json_logs()
    assert "historian table measurements unavailable" in logs  # the failure was logged
    _assert_clean([*texts, logs])


async def _opcua_paths(json_logs, tmp_path) -> None:
    texts: list[str] = []
    pmap = load_point_map(ROOT / "config/points/plc-opcua.example.yaml")
    assert pmap.device.security.password_env == "PROSUMER_PLC1_PASSWORD"
    texts += [repr(pmap), str(pmap.model_dump())]
    # 1. the example map (password from the environment) against a port where nothing listens
    unreachable = pmap.with_device(endpoint="opc.tcp://127.0.0.1:1/", timeout_s=1.0,
                                   connect_timeout_s=1.0)
    dev = OpcUaDevice(unreachable, env={"PROSUMER_PLC1_USER": "daemon",
                                        "PROSUMER_PLC1_PASSWORD": PLC_PW})
    with pytest.raises(DeviceError) as exc:
        await dev.write({"heartbeat": 1})
    texts += [*_texts(exc.value), repr(dev)]
    await dev.close()
    # 2. a real Basic256Sha256 SignAndEncrypt server: right password works, wrong is refused
    plain = pmap.without_security()
    cert, key = make_certificate(tmp_path / "client", "client", "urn:test:client", True)
    async with SimOpcUaServer(plain, secure=True, pki=tmp_path / "server",
                              users={"daemon": PLC_PW}, trusted=(cert,)) as sim:
        sec = sim.point_map.device.security.model_copy(update={
            "policy": "Basic256Sha256", "mode": "SignAndEncrypt", "certificate": cert,
            "private_key": key, "application_uri": "urn:test:client", "username": "daemon",
            "username_env": None, "password_env": "PLC_PW"})
        secure = sim.point_map.with_device(security=sec, timeout_s=2.0, connect_timeout_s=4.0)
        good = OpcUaDevice(secure, env={"PLC_PW": PLC_PW})
        assert (await good.write({"heartbeat": 7})).ok and sim.values["heartbeat"] == 7
        await good.close()
        wrong = OpcUaDevice(secure, env={"PLC_PW": WRONG_PW})
        with pytest.raises(DeviceError, match="BadUserAccessDenied") as exc:
            await wrong.write({"heartbeat": 8})
        texts += [*_texts(exc.value), repr(wrong)]
        await wrong.close()
        assert sim.values["heartbeat"] == 7
    logs = json_logs()
    assert logs.strip()  # the failures were logged
    _assert_clean([*texts, logs])


@pytest.mark.asyncio
@pytest.mark.parametrize("json_logs", ["INFO"], indirect=True)
async def test_opcua_password_paths_and_failed_login(json_logs, tmp_path):
    """At the production level (INFO) no PLC password reaches the log or an exception."""
    await _opcua_paths(json_logs, tmp_path)


@pytest.mark.asyncio
@pytest.mark.parametrize("json_logs", ["DEBUG"], indirect=True)
async def test_opcua_password_not_logged_at_debug(json_logs, tmp_path):
    """At DEBUG too: asyncua logs whole ActivateSession requests (the password included) at
    DEBUG, so ``runtime.logging.configure`` holds its loggers at INFO."""
    await _opcua_paths(json_logs, tmp_path)


def test_dso_tokens_never_logged_or_echoed(json_logs, tmp_path):
    texts: list[str] = []
    tokens = {"tokens": [{"name": "dso", "token": TOKEN, "sites": [SITE]}]}
    store = TokenStore.from_json(json.dumps(tokens))
    texts += [repr(store.tokens), repr(store.tokens[0])]
    ch, svc = HttpChannel(SITE, clock=lambda: T0), make_service()
    with TestClient(create_app(ch, store, max_body_bytes=10_000)) as client:
        publish_envelope(ch, svc, make_envelope())
        for token in (TOKEN, BAD_TOKEN, ""):
            h = {"Authorization": f"Bearer {token}"}
            texts += [client.get("/v1/envelopes/latest", headers=h).text,
                      client.post("/v1/requests", json=req(), headers=h).text,
                      client.post("/v1/requests", json=req(power_kw=TOKEN), headers=h).text,
                      client.get(f"/v1/requests/{uuid.uuid4()}", headers=h).text]
        pump(ch, svc, T0)
    broken = tmp_path / "tokens.json"
    for text in (f'{{"tokens": [{{"token": "{TOKEN}", "sites": []}}]}}',
                 f'{{"tokens": [{{"token": "{TOKEN}" "sites": ["x"]}}]}}',  # bad JSON
                 f'{{"tokens": [{{"token": "{TOKEN}", "sites": ["x"], "colour": 1}}]}}',
                 f'{{"tokens": [{{"token": "{TOKEN}", "sites": ["x"], "expires_at": "soon"}}]}}'):
        broken.write_text(text)
        with pytest.raises(ConfigError) as exc:
            load_tokens(broken)
        texts += _texts(exc.value)
        with pytest.raises(ConfigError) as exc:
            load_tokens(env={"PROSUMER_DSO_TOKENS": text})
        texts += _texts(exc.value)
    logs = json_logs()
    assert "refused a call" in logs
    # the echo of a bad body may quote the field value a caller sent; our own token in the
    # power_kw field is the caller's doing, so check that one only outside the 422 bodies
    _assert_clean([t for t in texts if "power_kw" not in t] + [logs])


def test_structlog_redacts_secret_keys(json_logs):
    log = structlog.get_logger("test")
    log.info("connecting", password=DB_PW, api_token=TOKEN, nested={"db_password": FILE_PW},
             credentials_file=PLC_PW, user="daemon")
    logs = json_logs()
    line = json.loads(logs.strip().splitlines()[-1])
    assert line["event"] == "connecting" and line["user"] == "daemon"
    assert line["password"] == line["api_token"] == "***"
    assert line["nested"]["db_password"] == "***"
    _assert_clean([logs])
