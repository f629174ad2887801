"""The status page's routes and their access rule (see the package doc)."""

from __future__ import annotations

import html
import ipaddress
import json
import logging
from collections.abc import Callable
from datetime import UTC, datetime
from importlib import resources
from typing import Literal
from urllib.parse import parse_qs

from fastapi import FastAPI, Request
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response

log = logging.getLogger(__name__)
COOKIE = "prosumer_operator"
COOKIE_MAX_AGE_S = 12 * 3600
METRICS_TYPE = "text/plain; version=0.0.4; charset=utf-8"
STATIC = {"status.js": "text/javascript; charset=utf-8", "status.css": "text/css; charset=utf-8"}
MAX_LOGIN_BYTES = 4096
_CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; form-action 'self'; base-uri 'none'; frame-ancestors 'none'")
_HEADERS = {"Cache-Control": "no-store", "Content-Security-Policy": _CSP,
            "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer",
            "X-Frame-Options": "DENY"}


class OperatorAccess:
    """Who may see the page and /metrics: ``mode`` "loopback" (clients on the loopback
    interface only) or "token" (``tokens``: an object with ``check(presented, now) ->
    (token or None, why)``, e.g. ``adapters.dso.auth.FileTokens``; the token must allow
    ``site_id``)."""

    def __init__(self, mode: Literal["loopback", "token"], tokens=None, site_id: str = "site",
                 clock: Callable[[], datetime] | None = None):
        if mode not in ("loopback", "token"):
            raise ValueError(f"access mode must be 'loopback' or 'token', not {mode!r}")
        if mode == "token" and tokens is None:
            raise ValueError("token access needs an operator token file")
        self.mode, self.tokens, self.site_id = mode, tokens, site_id
        self.clock = clock or (lambda: datetime.now(UTC))

    def check(self, request: Request) -> tuple[int, str]:
        """(0, "") when allowed, else (HTTP status, why) — 401 no/bad token, 403 not local."""
        if self.mode == "loopback":
            host = request.client.host if request.client else ""
            try:
                ip = ipaddress.ip_address(host.split("%")[0])
            except ValueError:
                ip = None
            mapped = getattr(ip, "ipv4_mapped", None)  # ::ffff:127.0.0.1 on a dual stack
            local = ip is not None and (ip.is_loopback or bool(mapped and mapped.is_loopback))
            return (0, "") if local else (403, "the status page is open to local clients only")
        return self.check_token(_presented(request))

    def check_token(self, presented: str | None) -> tuple[int, str]:
        token, why = self.tokens.check(presented, self.clock())
        if token is None:
            return 401, {"missing": "an operator token is needed", "invalid": "the token is "
                         "not valid", "expired": "the token has expired"}.get(why, why)
        if not token.allows(self.site_id):
            return 403, "the token is not valid for this site"
        return 0, ""


def _presented(request: Request) -> str | None:
    auth = request.headers.get("authorization", "")
    scheme, _, value = auth.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    return request.cookies.get(COOKIE) or None


def _asset(name: str) -> bytes:
    return resources.files("adapters.http_status").joinpath("static", name).read_bytes()


def _json_for_html(doc: dict) -> str:
    """JSON safe inside a <script type="application/json"> element."""
    return (json.dumps(doc, separators=(",", ":"), allow_nan=False)
            .replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026"))


def page_html(doc: dict) -> str:
    """The status page with ``doc`` embedded (rendered by status.js, no inline script)."""
    site = html.escape(str(doc.get("site_id", "")))
    return ("<!doctype html><html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>prosumer-daemon · {site}</title>"
            "<link rel='stylesheet' href='/status/static/status.css'></head><body>"
            f"<header><h1>prosumer-daemon <span class='site'>{site}</span></h1>"
            "<div id='headline' class='headline'>loading…</div></header>"
            "<main id='app'><noscript>The status page needs JavaScript (served by the daemon "
            "itself, no internet needed); the same data is at /status/data.json."
            "</noscript></main>"
            f"<script type='application/json' id='status-data'>{_json_for_html(doc)}</script>"
            "<script src='/status/static/status.js'></script></body></html>")


def _login_html(message: str) -> str:
    return ("<!doctype html><html lang='en'><head><meta charset='utf-8'>"
            "<title>prosumer-daemon · sign in</title>"
            "<link rel='stylesheet' href='/status/static/status.css'></head><body>"
            "<main class='login'><h1>prosumer-daemon</h1>"
            f"<p class='why'>{html.escape(message)}</p>"
            "<form method='post' action='/status/login'>"
            "<label>Operator token <input type='password' name='token' autocomplete='off' "
            "required></label> <button type='submit'>Open the status page</button></form>"
            "</main></body></html>")


def add_status_routes(app: FastAPI, *, snapshot: Callable[[], dict],
                      metrics: Callable[[], bytes], access: OperatorAccess) -> None:
    """Add the page, its data, its assets, login/logout and /metrics to ``app``. The handlers
    are coroutines: ``snapshot`` and ``metrics`` run on the server's event loop (the daemon's),
    never in a worker thread next to the code that updates what they read."""

    def refused(request: Request, status: int, why: str, page: bool) -> Response:
        log.warning("refused a call to %s: %s", request.url.path, why)
        if page and status == 401:
            return HTMLResponse(_login_html(why), status_code=401, headers=_HEADERS)
        headers = dict(_HEADERS)
        if status == 401:
            headers["WWW-Authenticate"] = "Bearer"
        return JSONResponse({"reason_code": "UNAUTHORIZED" if status == 401 else "FORBIDDEN",
                             "reason": why}, status_code=status, headers=headers)

    @app.get("/status", include_in_schema=False)
    async def status_page(request: Request) -> Response:
        status, why = access.check(request)
        if status:
            return refused(request, status, why, page=True)
        return HTMLResponse(page_html(snapshot()), headers=_HEADERS)

    @app.get("/status/data.json", include_in_schema=False)
    async def status_data(request: Request) -> Response:
        status, why = access.check(request)
        if status:
            return refused(request, status, why, page=False)
        return JSONResponse(snapshot(), headers=_HEADERS)

    @app.get("/status/static/{name}", include_in_schema=False)
    async def status_static(name: str) -> Response:
        if name not in STATIC:
            return JSONResponse({"reason_code": "UNKNOWN", "reason": "no such file"},
                                status_code=404)
        return Response(_asset(name), media_type=STATIC[name],
                        headers={"Cache-Control": "no-cache", "X-Content-Type-Options":
                                 "nosniff"})

    @app.post("/status/login", include_in_schema=False)
    async def status_login(request: Request) -> Response:
        if access.mode != "token":
            return RedirectResponse("/status", status_code=303)
        body = b""
        async for chunk in request.stream():
            body += chunk
            if len(body) > MAX_LOGIN_BYTES:
                return refused(request, 401, "the token is not valid", page=True)
        fields = parse_qs(body.decode("utf-8", "replace"), max_num_fields=4)
        token = (fields.get("token") or [""])[0].strip()
        status, why = access.check_token(token or None)
        if status:
            return refused(request, status, why, page=True)
        resp = RedirectResponse("/status", status_code=303, headers=_HEADERS)
        resp.set_cookie(COOKIE, token, max_age=COOKIE_MAX_AGE_S, httponly=True,
                        samesite="strict", path="/",
                        secure=request.url.scheme == "https")
        return resp

    @app.post("/status/logout", include_in_schema=False)
    async def status_logout() -> Response:
        resp = RedirectResponse("/status", status_code=303, headers=_HEADERS)
        resp.delete_cookie(COOKIE, path="/")
        return resp

    @app.get("/metrics", include_in_schema=False)
    async def metrics_text(request: Request) -> Response:
        status, why = access.check(request)
        if status:
            return refused(request, status, why, page=False)
        return Response(metrics(), media_type=METRICS_TYPE,
                        headers={"Cache-Control": "no-store"})


def create_status_app(*, snapshot: Callable[[], dict], metrics: Callable[[], bytes],
                      access: OperatorAccess) -> FastAPI:
    """An app with only the status routes (``run`` without a DSO API)."""
    app = FastAPI(title="prosumer-daemon status", openapi_url=None, docs_url=None,
                  redoc_url=None)
    add_status_routes(app, snapshot=snapshot, metrics=metrics, access=access)
    return app
