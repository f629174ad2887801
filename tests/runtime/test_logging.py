"""structlog configuration: JSON lines, secrets redacted."""

import json
import logging

import pytest
import structlog

from prosumer_daemon.runtime import logging as rlog


@pytest.fixture(autouse=True)
def _restore_logging():
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
    structlog.reset_defaults()


def test_json_lines_and_redaction(capsys):
    rlog.configure(json=True)
    try:
        structlog.get_logger("t").info("connect", host="plc1", password="hunter2",
                                       opts={"api_token": "abc", "port": 4840})
        line = capsys.readouterr().err.strip().splitlines()[-1]
        doc = json.loads(line)
        assert doc["event"] == "connect" and doc["host"] == "plc1" and doc["level"] == "info"
        assert doc["password"] == "***" and doc["opts"] == {"api_token": "***", "port": 4840}
        assert "hunter2" not in line and "timestamp" in doc
    finally:
        structlog.reset_defaults()


def test_console_mode_and_level(capsys):
    rlog.configure(json=False, level="WARNING")
    try:
        log = structlog.get_logger("t")
        log.info("hidden")
        log.warning("shown", secret="s3")
        err = capsys.readouterr().err
        assert "hidden" not in err and "shown" in err and "s3" not in err
    finally:
        structlog.reset_defaults()
