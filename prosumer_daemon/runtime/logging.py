"""structlog set-up: JSON lines in production, readable console lines for a terminal.

``configure(json=True)`` makes structlog print one JSON object per line to stderr (journald
picks it up under systemd); the standard library's ``logging`` (used by libraries) goes to
stderr too. A redaction processor replaces the value of any key that looks like a secret
(password, token, secret, api_key, credential, authorization) with "***", so a careless
``log.info(..., password=pw)`` never reaches the journal. Touches: global structlog and
``logging`` configuration only.
"""

from __future__ import annotations

import logging
import sys

import structlog

SECRET_WORDS = ("password", "passwd", "token", "secret", "api_key", "apikey", "credential",
                "authorization")
REDACTED = "***"


def redact_secrets(_logger, _method, event_dict: dict) -> dict:
    """structlog processor: mask values whose key names a secret (recursively in dicts)."""
    return _redact(event_dict)


def _redact(d: dict) -> dict:
    out = {}
    for key, value in d.items():
        if key != "event" and any(w in str(key).lower() for w in SECRET_WORDS):
            out[key] = REDACTED
        elif isinstance(value, dict):
            out[key] = _redact(value)
        else:
            out[key] = value
    return out


CHATTY_LOGGERS = ("asyncua",)


def configure(json: bool = True, level: str | int = "INFO") -> None:
    """Configure structlog (and stdlib logging) once at start-up.

    ``json``: one JSON object per line (production) or coloured console output (a terminal);
    ``level``: the minimum level, a name ("INFO") or a ``logging`` constant.
    """
    lvl = logging.getLevelName(level.upper()) if isinstance(level, str) else int(level)
    shared = [
        structlog.contextvars.merge_contextvars,
        structlog.stdlib.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        redact_secrets,
    ]
    renderer = (structlog.processors.JSONRenderer() if json
                else structlog.dev.ConsoleRenderer(colors=sys.stderr.isatty()))
    structlog.configure(
        processors=[*shared, structlog.processors.format_exc_info, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(lvl),
        logger_factory=structlog.PrintLoggerFactory(file=sys.stderr),
        cache_logger_on_first_use=False,
    )
    logging.basicConfig(level=lvl, stream=sys.stderr, format="%(message)s", force=True)
    # libraries that log whole protocol messages at DEBUG (asyncua: the ActivateSession request
    # with the user's password) are held at INFO whatever the daemon's level
    for name in CHATTY_LOGGERS:
        logging.getLogger(name).setLevel(max(lvl, logging.INFO))
