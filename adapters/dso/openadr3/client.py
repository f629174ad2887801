"""HTTP client of an OpenADR 3.1.0 VTN (httpx): OAuth2 client credentials, bounded retries.

The token URL comes from ``GET /auth/server``; a token is fetched with the client credentials
(``POST`` form, ``grant_type=client_credentials``) and fetched again before it expires (at 80 %
of ``expires_in``, or earlier to keep 60 s in hand, but never before half of it: see
:func:`renew_after_s`; 3600 s when the answer has no ``expires_in``) or when the VTN answers
401 (once per call).
Every body is checked against the specification's request schema before it is sent, strictly
(no property the schema does not declare; a body that fails is a bug here: :class:`VtnError`
``invalid_body``, nothing sent). A call tries ``1 + retries`` times on a connection error, a
time-out, 408, 425, 429 or 5xx, with a short back-off, no attempt begun past its ``deadline``
(``time.monotonic()``); other answers are not retried. The time-out is httpx's, per phase
(connect, each read): a VTN that trickles bytes can stretch one attempt beyond it.

Nothing here logs or returns a token or the secret: errors carry the method, the path, the
status and the VTN's problem title/detail (cut, with the secret and the token blanked should a
VTN echo them). Touches only the network (the VTN).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any
from urllib.parse import urljoin

import httpx
from pydantic import ValidationError

from adapters.dso.openadr3.models import AuthServerInfo, TokenResponse
from adapters.dso.openadr3.schema import spec

log = logging.getLogger(__name__)
RETRY_STATUS = frozenset({408, 425, 429, 500, 502, 503, 504})


class VtnError(Exception):
    """A VTN call failed. ``kind``: ``unreachable``, ``timeout``, ``http``, ``unauthorized``,
    ``forbidden``, ``not_found``, ``conflict``, ``bad_request``, ``malformed`` (an answer not as
    the spec says), ``invalid_body`` (ours), ``deadline``. ``sent`` is False when the request
    surely did not reach the VTN, None when that is unknown (a time-out after sending)."""

    def __init__(self, message: str, kind: str, status: int | None = None,
                 sent: bool | None = False):
        super().__init__(message)
        self.kind, self.status, self.sent = kind, status, sent

    @property
    def transient(self) -> bool:
        """Worth trying again later (the VTN or the network may recover): no answer, 401 (a
        token), 408, 425, 429 and 5xx but 501; any other refusal (400, 403, 404, 409, 413,
        422, …) is for good."""
        if self.kind == "http":
            return self.status is None or self.status in RETRY_STATUS or (
                self.status >= 500 and self.status != 501)
        return self.kind in ("unreachable", "timeout", "deadline", "unauthorized")


def renew_after_s(life_s: float) -> float:
    """When a token that lives ``life_s`` seconds is renewed: at 80 % of its life, earlier to
    keep 60 s in hand, never before half of it (a 1-h token after 48 min, a 2-min one after
    1 min, a 30-s one after 15 s)."""
    return life_s - min(max(0.2 * life_s, 60.0), 0.5 * life_s)


def _kind(status: int) -> str:
    return {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
            409: "conflict"}.get(status, "http")


def _detail(r: httpx.Response) -> str:
    try:
        body = r.json()
    except ValueError:
        return ""
    if not isinstance(body, dict):
        return ""
    return " ".join(str(body.get(k, "")) for k in ("title", "detail", "error",
                                                    "error_description") if body.get(k))


class VtnClient:
    """One VTN, one client id; thread-safe (one lock around the token)."""

    def __init__(self, base_url: str, client_id: str, secret: str, *, timeout_s: float = 5.0,
                 retries: int = 2, backoff_s: float = 0.5,
                 transport: httpx.BaseTransport | None = None, validate: bool = True,
                 monotonic=time.monotonic):
        self.base_url = base_url.rstrip("/")
        self.client_id = client_id
        self._secret = secret
        self.timeout_s, self.retries, self.backoff_s = timeout_s, retries, backoff_s
        self.validate = validate
        self.monotonic = monotonic  # when the token is due for renewal (tests move it)
        self.http = httpx.Client(base_url=self.base_url, timeout=timeout_s, transport=transport,
                                 headers={"Accept": "application/json"})
        self._lock = threading.Lock()
        self._token: str | None = None
        self._refresh_at = 0.0
        self._token_url: str | None = None
        self.tokens_fetched = 0

    def __repr__(self) -> str:
        return f"VtnClient({self.base_url!r}, client_id={self.client_id!r})"

    def close(self) -> None:
        self.http.close()

    # --- token -----------------------------------------------------------------------------------
    def _fetch_token(self, deadline: float) -> str:
        if self._token_url is None:
            info = self._send("GET", "/auth/server", deadline=deadline, auth=False)
            try:
                url = AuthServerInfo.model_validate(info).tokenURL
            except ValidationError as err:
                raise VtnError("GET /auth/server: no tokenURL in the answer", "malformed"
                               ) from err
            self._token_url = urljoin(self.base_url + "/", url)
        form = {"grant_type": "client_credentials", "client_id": self.client_id,
                "client_secret": self._secret}
        body = self._send("POST", self._token_url, deadline=deadline, auth=False, form=form)
        try:
            tok = TokenResponse.model_validate(body)
        except ValidationError:
            raise VtnError("POST token: the answer is not a client-credentials token response",
                           "malformed") from None
        if tok.token_type.lower() != "bearer":
            raise VtnError(f"POST token: token_type {tok.token_type!r} is not Bearer",
                           "malformed")
        life = float(tok.expires_in) if tok.expires_in else 3600.0
        self._token = tok.access_token
        self._refresh_at = self.monotonic() + renew_after_s(life)
        self.tokens_fetched += 1
        log.debug("openadr3 token fetched for client %s (valid %.0f s)", self.client_id, life)
        return self._token

    def token(self, deadline: float, *, renew: bool = False) -> str:
        with self._lock:
            if renew or self._token is None or self.monotonic() >= self._refresh_at:
                self._token = None
                return self._fetch_token(deadline)
            return self._token

    def _scrub(self, text: str) -> str:
        for s in (self._secret, self._token):
            if s:
                text = text.replace(s, "***")
        return text

    # --- calls -----------------------------------------------------------------------------------
    def call(self, method: str, path: str, *, params: dict | None = None,
             body: Any = None, deadline: float | None = None) -> Any:
        """One API call (JSON in, JSON out) with the token; see the module docstring."""
        deadline = deadline if deadline is not None else time.monotonic() + 3 * self.timeout_s
        if self.validate and body is not None:
            try:
                found = spec().operation(method, path)
            except OSError as err:  # an install without the spec files: send unchecked
                log.error("openadr3 specification files missing (%s): bodies are sent "
                          "unchecked", err)
                self.validate, found = False, None
            if found is not None and found[0].body:
                errors = spec().errors(found[0].body, body, strict=True)
                if errors:
                    raise VtnError(f"{method} {path}: our body is not a valid "
                                   f"{found[0].body}: {'; '.join(errors)[:500]}", "invalid_body")
        token = self.token(deadline)
        try:
            return self._send(method, path, deadline=deadline, token=token, params=params,
                              json_body=body)
        except VtnError as err:
            if err.kind != "unauthorized":
                raise
        token = self.token(deadline, renew=True)  # expired or revoked: one fresh token
        return self._send(method, path, deadline=deadline, token=token, params=params,
                          json_body=body)

    def _send(self, method: str, url: str, *, deadline: float, auth: bool = True,
              token: str | None = None, params: dict | None = None, json_body: Any = None,
              form: dict | None = None) -> Any:
        path = httpx.URL(url).path if "://" in url else url
        what = f"{method} {path}"
        attempt = 0
        while True:
            left = deadline - time.monotonic()
            if left <= 0.05:
                raise VtnError(f"{what}: no time left for the call", "deadline")
            headers = {"Authorization": f"Bearer {token}"} if auth and token else {}
            try:
                r = self.http.request(method, url, params=params, json=json_body, data=form,
                                      headers=headers, timeout=min(self.timeout_s, left))
            except httpx.TimeoutException as err:
                exc = VtnError(f"{what}: timed out", "timeout",
                               sent=None if not isinstance(err, httpx.ConnectTimeout) else False)
            except httpx.TransportError as err:
                exc = VtnError(f"{what}: {type(err).__name__}", "unreachable",
                               sent=False if isinstance(err, httpx.ConnectError) else None)
            else:
                if r.status_code < 400:
                    if not r.content:
                        return None
                    try:
                        return r.json()
                    except ValueError:
                        raise VtnError(f"{what}: {r.status_code} answer is not JSON",
                                       "malformed", r.status_code, sent=True) from None
                exc = VtnError(f"{what}: {r.status_code} {self._scrub(_detail(r))[:300]}".strip(),
                               _kind(r.status_code), r.status_code, sent=True)
                if r.status_code not in RETRY_STATUS:
                    raise exc
            attempt += 1
            pause = self.backoff_s * attempt
            if attempt > self.retries or time.monotonic() + pause >= deadline:
                raise exc
            time.sleep(pause)
