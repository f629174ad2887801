"""The Electricity Maps token never reaches a log line, an exception text or the status (issue 14):
production JSON logging at DEBUG (httpx and httpcore chatter included) while the real client and
``ForecastInputs`` fetch through a local server — a good token, an expired one (401), a server
that echoes the token in its error, the token file missing. (``prosumer-daemon forecast``'s
output: ``tests/cli/test_forecast_cli.py``.)"""

from __future__ import annotations

import io
import json
import logging
import sys
from datetime import UTC, datetime, timedelta

import httpx
import pytest
import structlog

from adapters.forecast import ElectricityMapsCarbon
from prosumer_daemon.ports import ForecastFetchError
from prosumer_daemon.runtime import logging as runtime_logging
from prosumer_daemon.runtime.forecast_sources import ForecastInputs, SourcePolicy
from tests.runtime.test_forecast_inputs import Scripted, history_of, weather_fn
from tests.support.forecast_servers import ElectricityMapsServer

TOKEN = "Em-S3cret-token-6d2f81c0aa"
OTHER = "Em-Wrong-token-0f0f0f0f0f"


@pytest.fixture
def json_logs(monkeypatch):
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    buf = io.StringIO()
    monkeypatch.setattr(sys, "stderr", buf)
    runtime_logging.configure(json=True, level="DEBUG")
    yield buf.getvalue
    structlog.reset_defaults()
    root.handlers[:], root.level = handlers, level


def test_token_not_in_logs_errors_or_status(json_logs, tmp_path):
    from prosumer_daemon.simulation.reference_data import load_inputs

    data = load_inputs()
    now = datetime.now(UTC).replace(second=0, microsecond=0)
    data.index = data.index + (now - data.index[0]).days // 7 * timedelta(days=7)
    t0 = now.replace(minute=now.minute - now.minute % 15)
    tok = tmp_path / "token"
    tok.write_text(TOKEN)
    texts = []
    with ElectricityMapsServer(data, TOKEN) as em:
        em.now = t0
        src = ElectricityMapsCarbon("CH", tok, base_url=em.url, retries=0)
        src.fetch(t0, 6, t0, 5.0)  # a good call: the token did go out
        assert em.headers["auth-token"] == TOKEN
        inputs = ForecastInputs({
            "weather": (Scripted("wx", ("t_amb_c", "ghi_w_per_m2"), weather_fn),
                        SourcePolicy(timedelta(hours=1), timedelta(hours=6))),
            "carbon": (src, SourcePolicy(timedelta(minutes=15), timedelta(hours=3),
                                         history_every=timedelta(hours=1)))})
        inputs.table(t0, 96, history_of(t0=t0))
        tok.write_text(OTHER)  # a rotated-out token: 401
        inputs.table(t0 + timedelta(minutes=15), 96, history_of(t0=t0 + timedelta(minutes=15)))
        texts.append(json.dumps(inputs.status()))
        assert inputs.status()["carbon"]["problem"].startswith("unauthorized")
    for case in ("echo", "missing"):
        if case == "echo":
            tok.write_text(TOKEN)
            src = ElectricityMapsCarbon("CH", tok, transport=httpx.MockTransport(
                lambda r: httpx.Response(500, json={"error": r.headers["auth-token"]})),
                retries=0)
        else:
            src = ElectricityMapsCarbon("CH", tmp_path / "nope", retries=0)
        with pytest.raises(ForecastFetchError) as exc:
            src.fetch(t0, 6, t0, 2.0)
        texts += [str(exc.value), repr(exc.value), str(exc.value.__cause__ or "")]
    logs = json_logs()
    assert "source_lost" in logs  # the 401 was logged…
    for text in [logs, *texts]:
        for secret in (TOKEN, OTHER):
            assert secret not in text, text[:300]  # …without the token
