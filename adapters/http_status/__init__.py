"""The operator's status page and ``/metrics`` on the daemon's HTTP server (issue 15).

``add_status_routes(app, snapshot, metrics, access)`` adds to a FastAPI app (the DSO API's, or
``create_status_app``'s own when no DSO API runs)::

    GET  /status                 the page: HTML with the current data embedded, then its script
                                 refreshes it from /status/data.json every 30 s
    GET  /status/data.json       the data document (``StatusBoard.snapshot``)
    GET  /status/static/{name}   status.js, status.css (shipped in this package: no CDN)
    POST /status/login           form field ``token``: sets an HttpOnly, SameSite=Strict cookie
    POST /status/logout          clears it
    GET  /metrics                Prometheus text format

Access (``OperatorAccess``): ``loopback`` — only clients on 127.0.0.0/8 or ::1, no token; or
``token`` — a bearer token (``Authorization: Bearer …``, Prometheus' ``authorization`` block) or
the login cookie, checked against an operator token file in the DSO token format
(``adapters.dso.auth``: SHA-256 digests, constant-time comparison, re-read when it changes).
DSO tokens do not open the page, nor operator tokens the DSO API (separate files). Tokens are
never logged or echoed. Responses carry ``Cache-Control: no-store`` and a strict
Content-Security-Policy (scripts, styles and data only from this server).
"""

from adapters.http_status.routes import (
    COOKIE,
    OperatorAccess,
    add_status_routes,
    create_status_app,
    page_html,
)

__all__ = ["COOKIE", "OperatorAccess", "add_status_routes", "create_status_app", "page_html"]
