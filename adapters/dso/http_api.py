"""The local DSO HTTP API (FastAPI) over an :class:`HttpChannel`, and a background server.

Endpoints (all but ``/v1/health`` need ``Authorization: Bearer <token>``, see :mod:`.auth`)::

    GET    /v1/health                          liveness, no details
    GET    /v1/envelopes/latest                the latest FlexEnvelope (404 until one exists)
    POST   /v1/requests                        a FlexRequest → 202 {received_id, …}; poll for it
    GET    /v1/receipts/{received_id}          what became of one submission
    GET    /v1/requests/{request_id}           answers per revision and the latest status
    DELETE /v1/requests/{request_id}           revoke (optional body {"reason", "revision"}) → 202
    GET    /v1/requests/{request_id}/status    the activation statuses
    GET    /v1/requests/{request_id}/delivery  the FlexDeliveryReport once published
    GET    /openapi.json, /docs                the API description: off by default; with
                                               ``docs=True`` they need a token too, and /docs is
                                               one self-contained page (no CDN, no script)

Errors: 401 (missing, wrong or expired token; ``WWW-Authenticate: Bearer``), 403 (a token not
allowed for this site or for the body's ``site_id``), 413 ``TOO_LARGE`` (body above
``max_body_bytes``), 415 ``NOT_JSON``, 422 ``MALFORMED`` (the message does not parse), 429
``BUSY`` with ``Retry-After`` (the inbox is full until the building's next cycle; nothing queued
is lost), each as ``{"reason_code": …, "reason": …}``.
Business checks happen in the daemon (the answer comes by polling). Tokens and bodies are never
logged or echoed; the access log is off by default.
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import json
import logging
import threading
import time
import uuid
from collections.abc import Callable
from datetime import datetime
from typing import Any

import uvicorn
from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi.openapi.utils import get_openapi
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from adapters.dso.auth import Token, TokenStore
from adapters.dso.http_channel import Busy, HttpChannel
from prosumer_daemon.errors import InputError
from prosumer_daemon.flex.messages import FlexRequest, FlexRequestRevocation
from prosumer_daemon.flex.wire import parse_message

__all__ = ["HttpChannel", "InProcessServer", "create_app", "serve", "serve_in_loop", "stop"]
log = logging.getLogger(__name__)
MAX_BODY_BYTES = 256_000
_UNAUTHORIZED = {"missing": "the bearer token is missing", "invalid": "the token is not valid",
                 "expired": "the token has expired"}


def _error(status: int, code: str, reason: str, headers: dict | None = None) -> HTTPException:
    return HTTPException(status, detail={"reason_code": code, "reason": reason}, headers=headers)


def _is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/")
                                            and media.endswith("+json"))


async def _read_body(request: Request, limit: int, *, required: bool) -> bytes:
    """The body, at most ``limit`` bytes (413 beyond, without reading it all); 415 if not JSON."""
    length = request.headers.get("content-length", "")
    if length.isdigit() and int(length) > limit:
        raise _error(413, "TOO_LARGE", f"body exceeds {limit} bytes")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise _error(413, "TOO_LARGE", f"body exceeds {limit} bytes")
        chunks.append(chunk)
    body = b"".join(chunks)
    if (body or required) and not _is_json(request.headers.get("content-type", "")):
        raise _error(415, "NOT_JSON", "send application/json")
    return body


def _request_schema() -> tuple[dict, dict]:
    schema = FlexRequest.model_json_schema(ref_template="#/components/schemas/{model}")
    return schema, schema.pop("$defs", {})


def create_app(channel: HttpChannel, tokens: TokenStore, *,
               max_body_bytes: int = MAX_BODY_BYTES,
               clock: Callable[[], datetime] | None = None, docs: bool = False) -> FastAPI:
    """The FastAPI app serving ``channel`` to holders of ``tokens``; ``docs``: serve
    ``/openapi.json`` and ``/docs`` (token required)."""
    now = clock or channel.clock
    app = FastAPI(title="prosumer-daemon DSO API", version="1.0",
                  description=(__doc__ or "").split("\n\n")[0], openapi_url=None,
                  docs_url=None, redoc_url=None)
    bearer = HTTPBearer(auto_error=False, description="a token from the site's token file")
    req_schema, req_defs = _request_schema()

    def auth(request: Request,
             creds: HTTPAuthorizationCredentials | None = Depends(bearer)) -> Token:
        token, why = tokens.check(creds.credentials if creds else None, now())
        if token is None:
            log.warning("refused a call to %s: %s token", request.url.path, why)
            value = "Bearer" if why == "missing" else 'Bearer error="invalid_token"'
            raise _error(401, "UNAUTHORIZED", _UNAUTHORIZED[why], {"WWW-Authenticate": value})
        if not token.allows(channel.site_id):
            raise _error(403, "WRONG_SITE", f"token {token.name!r} is not valid for this site")
        return token

    def known(request_id: str, token: Token) -> str:
        try:
            rid = str(uuid.UUID(request_id))
        except ValueError:
            raise _error(404, "UNKNOWN", "no such request") from None
        site = channel.site_of(rid)
        if site is None:
            raise _error(404, "UNKNOWN", "no such request")
        if not token.allows(site):
            raise _error(403, "WRONG_SITE", "the request belongs to another site")
        return rid

    @app.get("/v1/health", tags=["meta"])
    def health() -> dict:
        return {"status": "ok", "time": now().isoformat(),
                "envelope_published": channel.latest_envelope() is not None,
                "queued": channel.queued()}

    @app.get("/v1/envelopes/latest", tags=["envelopes"])
    def latest_envelope(token: Token = Depends(auth)) -> Any:
        env = channel.latest_envelope()
        if env is None:
            raise _error(404, "ENVELOPE_UNKNOWN", "no envelope published yet")
        return env

    @app.post("/v1/requests", status_code=202, tags=["requests"], openapi_extra={
        "requestBody": {"required": True,
                        "content": {"application/json": {"schema": req_schema}}}})
    async def post_request(request: Request, token: Token = Depends(auth)) -> Any:
        raw = await _read_body(request, max_body_bytes, required=True)
        try:
            msg = parse_message(raw, max_bytes=max_body_bytes)
        except InputError as err:
            raise _error(422, "MALFORMED", str(err)[:2000]) from None
        if not isinstance(msg, FlexRequest):
            raise _error(422, "MALFORMED", f"expected a FlexRequest, got {msg.type}")
        if not token.allows(msg.site_id):
            raise _error(403, "WRONG_SITE", f"token {token.name!r} may not act for that site")
        rid = str(msg.request_id)
        received = _submit(channel, raw, kind="FlexRequest", request_id=rid,
                           site_id=msg.site_id, client=_client(request))
        return _accepted(received, rid, msg.revision)

    @app.get("/v1/receipts/{received_id}", tags=["requests"])
    def get_receipt(received_id: str, token: Token = Depends(auth)) -> Any:
        view = channel.receipt(received_id)
        if view is None:
            raise _error(404, "UNKNOWN", "no such receipt")
        return view

    @app.get("/v1/requests/{request_id}", tags=["requests"])
    def get_request(request_id: str, token: Token = Depends(auth)) -> Any:
        return channel.request_view(known(request_id, token))

    @app.delete("/v1/requests/{request_id}", status_code=202, tags=["requests"])
    async def revoke(request_id: str, request: Request, token: Token = Depends(auth)) -> Any:
        rid = known(request_id, token)
        raw = await _read_body(request, max_body_bytes, required=False)
        reason, revision = _revocation_body(raw)
        site = channel.site_of(rid) or channel.site_id
        rev = FlexRequestRevocation(sent_at=now(), site_id=site, request_id=rid,
                                    revision=revision or channel.latest_revision(rid),
                                    reason=reason)
        received = _submit(channel, rev.model_dump_json().encode(),
                           kind="FlexRequestRevocation", request_id=rid, site_id=site,
                           client=_client(request))
        return _accepted(received, rid, rev.revision)

    @app.get("/v1/requests/{request_id}/status", tags=["requests"])
    def get_status(request_id: str, token: Token = Depends(auth)) -> Any:
        rid = known(request_id, token)
        return {"request_id": rid, "statuses": channel.statuses(rid)}

    @app.get("/v1/requests/{request_id}/delivery", tags=["requests"])
    def get_delivery(request_id: str, token: Token = Depends(auth)) -> Any:
        report = channel.delivery(known(request_id, token))
        if report is None:
            raise _error(404, "NOT_YET", "no delivery report yet")
        return report

    def openapi() -> dict:
        if app.openapi_schema is None:
            doc = get_openapi(title=app.title, version=app.version,
                              description=app.description, routes=app.routes)
            doc.setdefault("components", {}).setdefault("schemas", {}).update(req_defs)
            app.openapi_schema = doc
        return app.openapi_schema

    app.openapi = openapi
    if docs:
        @app.get("/openapi.json", include_in_schema=False)
        def openapi_json(token: Token = Depends(auth)) -> Any:
            return openapi()

        @app.get("/docs", include_in_schema=False)
        def docs_page(token: Token = Depends(auth)) -> HTMLResponse:
            return HTMLResponse(docs_html(openapi()))
    return app


def _submit(channel: HttpChannel, raw: bytes, **kw) -> str:
    try:
        return channel.submit(raw, **kw)
    except Busy as err:
        raise _error(429, "BUSY", str(err), {"Retry-After": str(err.retry_after_s)}) from None


def docs_html(doc: dict) -> str:
    """The OpenAPI document as one self-contained HTML page: no CDN, no script (works
    offline and under a strict Content-Security-Policy)."""
    esc = html.escape
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
             f"<title>{esc(doc.get('info', {}).get('title', 'API'))}</title><style>"
             "body{font:15px/1.45 system-ui,sans-serif;margin:2em auto;max-width:60em;"
             "padding:0 1em}code,pre{background:#f4f4f4}pre{padding:.6em;overflow:auto}"
             ".m{display:inline-block;min-width:4.5em;font-weight:bold}</style></head><body>",
             f"<h1>{esc(doc.get('info', {}).get('title', 'API'))} "
             f"{esc(str(doc.get('info', {}).get('version', '')))}</h1>",
             f"<p>{esc(doc.get('info', {}).get('description', ''))}</p>",
             "<p>Every endpoint except <code>/v1/health</code> needs "
             "<code>Authorization: Bearer &lt;token&gt;</code>.</p><h2>Endpoints</h2>"]
    for path, ops in doc.get("paths", {}).items():
        for method, op in ops.items():
            parts.append(f"<h3><span class='m'>{esc(method.upper())}</span>"
                         f"<code>{esc(path)}</code></h3><p>{esc(op.get('summary', ''))}</p>")
            body = op.get("requestBody", {}).get("content", {}).get("application/json")
            if body:
                parts.append("<details><summary>request body schema</summary><pre>"
                             + esc(json.dumps(body.get("schema", {}), indent=1)) +
                             "</pre></details>")
    schemas = doc.get("components", {}).get("schemas", {})
    if schemas:
        parts.append("<h2>Schemas</h2>")
        for name, schema in schemas.items():
            parts.append(f"<details><summary>{esc(name)}</summary><pre>"
                         + esc(json.dumps(schema, indent=1)) + "</pre></details>")
    parts.append("</body></html>")
    return "".join(parts)


def _client(request: Request) -> str:
    return request.client.host if request.client else ""


def _accepted(received_id: str, request_id: str, revision: int) -> JSONResponse:
    body = {"status": "RECEIVED", "received_id": received_id, "request_id": request_id,
            "revision": revision,
            "links": {"receipt": f"/v1/receipts/{received_id}",
                      "request": f"/v1/requests/{request_id}"}}
    return JSONResponse(body, status_code=202, headers={"Location": body["links"]["receipt"]})


def _revocation_body(raw: bytes) -> tuple[str, int | None]:
    """``{"reason": str ≤ 512, "revision": int ≥ 1}``, both optional; 422 otherwise."""
    if not raw.strip():
        return "", None
    try:
        data = json.loads(raw)
    except ValueError:
        raise _error(422, "MALFORMED", "body is not valid JSON") from None
    if not isinstance(data, dict) or set(data) - {"reason", "revision"}:
        raise _error(422, "MALFORMED", "body must be an object with 'reason' and/or 'revision'")
    reason, revision = data.get("reason", ""), data.get("revision")
    if not isinstance(reason, str) or len(reason) > 512:
        raise _error(422, "MALFORMED", "reason must be a string of at most 512 characters")
    if revision is not None and (type(revision) is not int or revision < 1):
        raise _error(422, "MALFORMED", "revision must be an integer ≥ 1")
    return reason, revision


def serve(app: FastAPI, host: str = "127.0.0.1", port: int = 0, *,
          timeout_s: float = 10.0) -> tuple[uvicorn.Server, threading.Thread, int]:
    """Run ``app`` with uvicorn in a daemon thread; returns (server, thread, bound port).

    ``port=0`` picks a free port. Stop with :func:`stop`. Logging config is left to the caller
    (``log_config=None``) and the access log is off, so no request line is logged.
    """
    config = uvicorn.Config(app, host=host, port=port, log_config=None, access_log=False,
                            lifespan="off", log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="dso-http", daemon=True)
    thread.start()
    deadline = time.monotonic() + timeout_s
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            server.should_exit = True
            raise RuntimeError(f"the DSO HTTP API did not start on {host}:{port}")
        time.sleep(0.01)
    bound = server.servers[0].sockets[0].getsockname()[1]
    return server, thread, bound


def stop(server: uvicorn.Server, thread: threading.Thread, timeout_s: float = 5.0) -> None:
    """Ask the server to finish and wait for its thread."""
    server.should_exit = True
    thread.join(timeout_s)


class InProcessServer(uvicorn.Server):
    """uvicorn on the daemon's own event loop: the daemon owns SIGTERM/SIGINT (it stops the
    scheduler, then this server), so uvicorn must not capture them."""

    @contextlib.contextmanager
    def capture_signals(self):
        yield


async def serve_in_loop(app: FastAPI, host: str = "127.0.0.1", port: int = 0, *,
                        timeout_s: float = 10.0) -> tuple[InProcessServer, asyncio.Task, int]:
    """Start ``app`` as a task of the running loop; returns (server, task, bound port). Stop:
    ``server.should_exit = True`` and await the task (in-flight requests finish)."""
    config = uvicorn.Config(app, host=host, port=port, log_config=None, access_log=False,
                            lifespan="off", log_level="warning")
    server = InProcessServer(config)
    task = asyncio.ensure_future(server.serve())
    deadline = time.monotonic() + timeout_s
    while not server.started:
        if task.done() or time.monotonic() > deadline:
            server.should_exit = True
            err = task.exception() if task.done() and not task.cancelled() else None
            raise RuntimeError(f"the DSO HTTP API did not start on {host}:{port}"
                               + (f": {err}" if err else "")) from err
        await asyncio.sleep(0.01)
    bound = server.servers[0].sockets[0].getsockname()[1]
    return server, task, bound
