"""An OpenADR 3.1.0 VTN test double: the endpoints the VEN adapter uses, strict about the spec.

Serves ``/auth/server``, ``/auth/token`` (OAuth2 client credentials, short-lived bearer
tokens), ``/programs``, ``/events``, ``/reports`` (with ``/{id}``: GET/POST/PUT/DELETE as the
specification defines them), ``/vens``, ``/resources`` and ``/subscriptions`` from memory, and
posts webhook notifications to subscribers when events are created, updated or deleted.

Every request is checked against the copied specification (:mod:`.schema`): the operation must
exist, its query parameters and path parameters must validate, a body must come with the
operation's media type (415 otherwise) and validate against the operation's request schema
(plus the enumerations' payload definitions for standard payload types), and the bearer token
must carry the scope the operation requires (``security`` of the operation; BL's ``read_all``
covers every ``read_*``). Stricter than the specification, as a test double should be: a body
property the schema does not declare is refused (a real VTN may drop it silently; from the VEN
it is a typo). A VEN client (role ``VEN``) sees only its own VENs, resources, reports and
subscriptions and only events without targets or with one of its names or the targets BL gave
its VENs and resources among them; it registers with ``VEN_VEN_REQUEST`` /
``VEN_RESOURCE_REQUEST`` only (BL with the ``BL_…`` forms), reports only on events it can see;
only BL (role ``BL``, the DSO's business logic) writes programs and events; only VENs write
reports. A violation is answered 400/403/404/415 with a ``problem`` body and recorded in
:attr:`VtnDouble.violations` (tests assert it stays empty for the VEN); a call without a valid
token is answered 401 and noted in :attr:`VtnDouble.unauthorized`.

Faults for tests: ``down`` (every call 503), ``hold`` (every call waits until released: a VTN
that does not answer), ``fail_next`` (the next calls get these statuses), ``fail_on``
(``{"POST /subscriptions": 501}``: that operation, by template, always gets the status),
``token_ttl_s`` and ``expire_tokens()``; :class:`RunningVtn` also stops and restarts the
server (connection refused).

Run as a process (the demo's VTN)::

    python -m adapters.dso.openadr3.vtn_double --port 8080 --clients clients.json

with ``clients.json`` = ``{"clients": [{"client_id": "ven-1", "secret": "…", "role": "VEN"},
{"client_id": "dso", "secret": "…", "role": "BL"}]}``. Binds 127.0.0.1 only. Touches nothing
but its memory and the sockets it serves and calls.
"""

from __future__ import annotations

import argparse
import contextlib
import hmac
import json
import logging
import secrets
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any
from urllib.parse import parse_qs

import httpx

from adapters.dso.openadr3.schema import Operation, spec

log = logging.getLogger(__name__)

VEN_SCOPES = frozenset({"read_targets", "read_ven_objects", "write_reports",
                        "write_subscriptions", "write_vens"})
BL_SCOPES = frozenset({"read_all", "read_targets", "read_ven_objects", "read_bl",
                       "write_programs", "write_events", "write_subscriptions", "write_vens"})
DEFAULT_LIMIT = 50
# which stored collection an operation's first path segment names, and its objectType
_COLLECTIONS = {"programs": "PROGRAM", "events": "EVENT", "reports": "REPORT",
                "subscriptions": "SUBSCRIPTION", "vens": "VEN", "resources": "RESOURCE"}
_OWNED = ("reports", "subscriptions", "vens", "resources")  # VENs see only their own


@dataclass(frozen=True)
class ClientCredentials:
    client_id: str
    secret: str
    role: str  # "VEN" or "BL"

    def __repr__(self) -> str:
        return f"ClientCredentials(client_id={self.client_id!r}, role={self.role!r})"


@dataclass
class _Token:
    client: ClientCredentials
    expires: float  # time.monotonic()


@dataclass
class Reply:
    status: int
    body: Any = None
    headers: dict[str, str] = field(default_factory=dict)


def _iso(t: datetime) -> str:
    return t.astimezone(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def problem(status: int, title: str, detail: str = "") -> Reply:
    body = {"type": "about:blank", "title": title, "status": status}
    if detail:
        body["detail"] = detail[:2000]
    return Reply(status, body)


class VtnDouble:
    """The VTN's state and request handling (served over HTTP by :func:`create_app`)."""

    def __init__(self, clients: Iterable[ClientCredentials], *, token_ttl_s: float = 3600.0,
                 base_url: str = "", clock: Callable[[], datetime] = lambda: datetime.now(UTC)):
        self.clients = {c.client_id: c for c in clients}
        self.token_ttl_s = token_ttl_s
        self.base_url = base_url.rstrip("/")
        self.clock = clock
        self.lock = threading.RLock()
        self.store: dict[str, dict[str, dict]] = {k: {} for k in _COLLECTIONS}
        self._next = 0
        self._tokens: dict[str, _Token] = {}
        self.issued: list[str] = []        # every token handed out (tests: never in logs)
        self.violations: list[str] = []    # requests refused for the spec or the scopes
        self.unauthorized: list[str] = []  # calls without a valid token (expired, unknown)
        self.calls: list[tuple[str, str, int, str]] = []  # (method, path, status, client)
        self.down = False
        self.fail_next: list[int] = []
        self.fail_on: dict[str, int] = {}  # "METHOD /template" → status
        self.gate = threading.Event()
        self.gate.set()
        self.notifications: list[tuple[str, dict]] = []  # (callbackUrl, notification) sent
        self._last_mod = datetime.min.replace(tzinfo=UTC)

    # --- test controls ---------------------------------------------------------------------------
    def hold(self) -> None:
        """From now on every call waits until :meth:`release` (at most 120 s)."""
        self.gate.clear()

    def release(self) -> None:
        self.gate.set()

    def expire_tokens(self) -> None:
        with self.lock:
            self._tokens.clear()

    def objects(self, collection: str) -> list[dict]:
        with self.lock:
            return [json.loads(json.dumps(o)) for o in self.store[collection].values()]

    # --- HTTP ------------------------------------------------------------------------------------
    def handle(self, method: str, path: str, query: dict[str, list[str]], headers: dict[str, str],
               body: bytes) -> Reply:
        if not self.gate.is_set():
            self.gate.wait(120)
        client_name = "-"
        try:
            reply, client_name = self._handle(method, path, query, headers, body)
        except Exception as err:  # noqa: BLE001 — a bug of the double: a 500, recorded
            log.exception("vtn double failed")
            self.violations.append(f"double: {method} {path}: {type(err).__name__}: {err}")
            reply = problem(500, "Internal Server Error", f"{type(err).__name__}: {err}")
        with self.lock:
            self.calls.append((method, path, reply.status, client_name))
        return reply

    def _refuse(self, who: str, method: str, path: str, status: int, title: str,
                detail: str) -> Reply:
        self.violations.append(f"client {who}: {method} {path}: {status} {title}: {detail}")
        return problem(status, title, detail)

    def _handle(self, method, path, query, headers, body) -> tuple[Reply, str]:
        if self.down:
            return problem(503, "Service Unavailable", "the VTN is down (test double)"), "-"
        with self.lock:
            if self.fail_next:
                status = self.fail_next.pop(0)
                return problem(status, "Injected failure", "test double"), "-"
        if path == "/_double/violations":  # the double's own record (not OpenADR)
            with self.lock:
                return Reply(200, {"violations": list(self.violations)}), "-"
        found = spec().operation(method, path)
        if found is None:
            return self._refuse("-", method, path, 404, "Not Found",
                                "no such operation in OpenADR 3.1.0"), "-"
        op, params = found
        injected = self.fail_on.get(f"{op.method} {op.template}")
        if injected:
            return problem(injected, "Injected failure", "test double"), "-"
        if op.template == "/auth/server":
            return Reply(200, {"tokenURL": f"{self.base_url}/auth/token"}), "-"
        if op.template == "/auth/token":
            return self._token(query, headers, body), "-"
        client, why = self._bearer(headers)
        if client is None:  # an expired token is the client's normal business, no violation
            self.unauthorized.append(f"{method} {path}: {why}")
            return problem(401, "Unauthorized", why), "-"
        who = client.client_id
        need = op.scopes
        scopes = VEN_SCOPES if client.role == "VEN" else BL_SCOPES
        if need and not any(s in scopes or (s.startswith("read_") and "read_all" in scopes)
                            for s in need):
            return self._refuse(who, method, path, 403, "Forbidden",
                                f"{client.role} client lacks scope {'/'.join(need)}"), who
        errors = spec().query_errors(op, query)
        for name, value in params.items():
            schema = op.path_params.get(name, {})
            errors += spec().value_errors(schema, value, f"path {name}")
        doc = None
        if op.body is not None and (body or op.body_required):
            ctype = headers.get("content-type", "")
            if body and not ctype.startswith(op.body_type):
                return self._refuse(who, method, path, 415, "Unsupported Media Type",
                                    f"content type {ctype!r}; {op.template} takes "
                                    f"{op.body_type}"), who
            try:
                doc = json.loads(body or b"null")
            except ValueError as err:
                errors.append(f"body: not JSON ({err})")
            else:
                errors += spec().errors(op.body, doc, strict=True)
                if not errors:
                    errors += self._payload_errors(op, doc)
                if not errors and _collection(op) in ("vens", "resources"):
                    errors += _registration_errors(client, doc)
        if errors:
            return self._refuse(who, method, path, 400, "Bad Request", "; ".join(errors)), who
        return self._operate(op, params, query, doc, client), who

    def _payload_errors(self, op: Operation, doc: dict) -> list[str]:
        out = []
        if op.body == "eventRequest":
            for k, iv in enumerate(doc.get("intervals") or []):
                out += spec().payload_errors("event", iv.get("payloads"),
                                             f"intervals[{k}].payloads")
        if op.body == "reportRequest":
            for r, res in enumerate(doc.get("resources") or []):
                for k, iv in enumerate(res.get("intervals") or []):
                    out += spec().payload_errors(
                        "report", iv.get("payloads"), f"resources[{r}].intervals[{k}].payloads")
        return out

    # --- auth ------------------------------------------------------------------------------------
    def _token(self, query, headers, body: bytes) -> Reply:
        ctype = headers.get("content-type", "")
        if not ctype.startswith("application/x-www-form-urlencoded"):
            return self._refuse("-", "POST", "/auth/token", 400, "Bad Request",
                                f"content type {ctype!r}; the token endpoint takes a form")
        form = {k: v[-1] for k, v in parse_qs(body.decode("utf-8", "replace")).items()}
        errors = spec().errors("clientCredentialRequest", form)
        if errors:
            self.violations.append("client -: POST /auth/token: 400 " + "; ".join(errors))
            return Reply(400, {"error": "invalid_request",
                               "error_description": "; ".join(errors)[:500]})
        c = self.clients.get(form["client_id"])
        if c is None or not hmac.compare_digest(c.secret.encode(), form["client_secret"].encode()):
            return Reply(401, {"error": "invalid_client",
                               "error_description": "unknown client or wrong secret"})
        token = secrets.token_urlsafe(24)
        with self.lock:
            self._tokens[token] = _Token(c, time.monotonic() + self.token_ttl_s)
            self.issued.append(token)
        return Reply(200, {"access_token": token, "token_type": "Bearer",
                           "expires_in": max(1, int(self.token_ttl_s)),
                           "scope": " ".join(sorted(VEN_SCOPES if c.role == "VEN"
                                                    else BL_SCOPES))},
                     {"Cache-Control": "no-store"})

    def _bearer(self, headers) -> tuple[ClientCredentials | None, str]:
        auth = headers.get("authorization", "")
        if not auth.lower().startswith("bearer "):
            return None, "no bearer token"
        token = auth[7:].strip()
        with self.lock:
            t = self._tokens.get(token)
            if t is None:
                return None, "unknown or expired token"
            if time.monotonic() >= t.expires:
                del self._tokens[token]
                return None, "token expired"
            return t.client, ""

    # --- objects ---------------------------------------------------------------------------------
    def _new_id(self, prefix: str) -> str:
        self._next += 1
        return f"{prefix}-{self._next}"

    def _stamp(self) -> str:
        now = self.clock().astimezone(UTC)
        now = now.replace(microsecond=now.microsecond // 1000 * 1000)
        if now <= self._last_mod:  # modificationDateTime strictly increases
            now = self._last_mod + timedelta(milliseconds=1)
        self._last_mod = now
        return _iso(now)

    def _visible(self, client: ClientCredentials, coll: str, obj: dict) -> bool:
        if client.role == "BL":
            return True
        if coll in _OWNED:
            return obj.get("clientID") == client.client_id
        if coll == "events":
            targets = obj.get("targets") or []
            if not targets:
                return True
            names = set()
            for v in self.store["vens"].values():
                if v.get("clientID") == client.client_id:
                    names |= {v["venName"], *(v.get("targets") or [])}
            for r in self.store["resources"].values():
                if r.get("clientID") == client.client_id:
                    names |= {r["resourceName"], *(r.get("targets") or [])}
            return bool(names & set(targets))
        return True

    def _operate(self, op: Operation, params, query, doc, client) -> Reply:
        coll = _collection(op)
        if coll == "notifiers":
            return Reply(200, {"WEBHOOK": True})
        if coll not in _COLLECTIONS:
            return problem(501, "Not Implemented", f"{op.template} is not served by the double")
        oid = next(iter(params.values()), None)
        with self.lock:
            table = self.store[coll]
            if oid is not None:
                obj = table.get(oid)
                if obj is None or not self._visible(client, coll, obj):
                    return problem(404, "Not Found", f"{coll[:-1]} {oid} not found")
                if op.method == "GET":
                    return Reply(200, obj)
                if op.method == "DELETE":
                    del table[oid]
                    self._notify(coll, "DELETE", obj)
                    return Reply(200, obj)
                if op.method == "PUT":
                    return self._write(coll, doc, client, obj)
            if op.method == "GET":
                return Reply(200, self._search(coll, query, client))
            if op.method == "POST":
                return self._write(coll, doc, client, None)
        return problem(405, "Method Not Allowed", f"{op.method} {op.template}")

    def _search(self, coll: str, query, client) -> list[dict]:
        q = {k: v[-1] for k, v in query.items()}
        rows = [o for o in self.store[coll].values() if self._visible(client, coll, o)]
        for key in ("programID", "eventID", "clientName", "venName", "resourceName", "venID"):
            if key in q:
                rows = [o for o in rows if o.get(key) == q[key]]
        if coll == "events" and q.get("active") == "true":
            now = self.clock()
            rows = [o for o in rows if _event_end(o) is None or _event_end(o) > now]
        skip = int(q.get("skip", 0))
        limit = int(q.get("limit", DEFAULT_LIMIT))
        return rows[skip:skip + limit]

    def _write(self, coll: str, doc: dict, client, old: dict | None) -> Reply:
        kind = _COLLECTIONS[coll]
        doc = dict(doc)
        if coll == "vens" or coll == "resources":
            doc.pop("objectType", None)  # VEN_VEN_REQUEST etc.: the stored object is a VEN
        if coll in _OWNED and (client.role == "VEN" or "clientID" not in doc):
            doc["clientID"] = client.client_id
        conflict = self._conflict(coll, doc, old, client)
        if conflict:
            return problem(409, "Conflict", conflict)
        stamp = self._stamp()
        obj = {**doc, "id": old["id"] if old else self._new_id(kind.lower()),
               "createdDateTime": old["createdDateTime"] if old else stamp,
               "modificationDateTime": stamp, "objectType": kind}
        self.store[coll][obj["id"]] = obj
        for name in ("program", "event", "report", "subscription"):
            if coll == name + "s":
                errors = spec().errors(name, obj)
                if errors:  # the double's own answer must follow the spec
                    raise RuntimeError(f"answer is not a valid {name}: {errors}")
        self._notify(coll, "UPDATE" if old else "CREATE", obj)
        return Reply(200 if old else 201, obj)

    def _conflict(self, coll: str, doc: dict, old: dict | None, client) -> str:
        others = [o for o in self.store[coll].values() if old is None or o["id"] != old["id"]]
        if coll == "programs" and any(o["programName"] == doc["programName"] for o in others):
            return f"programName {doc['programName']!r} exists"
        if coll == "events" and doc["programID"] not in self.store["programs"]:
            return f"program {doc['programID']} does not exist"
        if coll == "reports":
            ev = self.store["events"].get(doc["eventID"])
            if ev is None or not self._visible(client, "events", ev):
                return f"event {doc['eventID']} does not exist"
        if coll == "vens" and any(o["venName"] == doc["venName"] for o in others):
            return f"venName {doc['venName']!r} exists"
        if coll == "resources":
            ven = self.store["vens"].get(doc["venID"])
            if ven is None or not self._visible(client, "vens", ven):
                return f"ven {doc['venID']} does not exist"
            if any(o["venID"] == doc["venID"] and o["resourceName"] == doc["resourceName"]
                   for o in others):
                return f"resourceName {doc['resourceName']!r} exists for ven {doc['venID']}"
        if coll == "subscriptions" and doc.get("programID") and \
                doc["programID"] not in self.store["programs"]:
            return f"program {doc['programID']} does not exist"
        return ""

    # --- webhooks --------------------------------------------------------------------------------
    def _notify(self, coll: str, operation: str, obj: dict) -> None:
        if coll != "events":
            return
        for sub in list(self.store["subscriptions"].values()):
            if sub.get("programID") and sub["programID"] != obj.get("programID"):
                continue
            for oo in sub.get("objectOperations", []):
                if "EVENT" in oo["objects"] and operation in oo["operations"]:
                    note = {"objectType": "EVENT", "operation": operation, "object": obj}
                    self.notifications.append((oo["callbackUrl"], note))
                    threading.Thread(target=_post, args=(oo["callbackUrl"], oo.get("bearerToken"),
                                                          note), daemon=True).start()


def _collection(op: Operation) -> str:
    """The collection an operation serves: its path's first segment (``events``, …)."""
    return op.template.strip("/").split("/")[0]


def _registration_errors(client: ClientCredentials, doc: Any) -> list[str]:
    """A VEN registers itself and its resources with the ``VEN_…`` request forms (no
    ``clientID``, no ``targets``: the VTN and BL set those); BL uses the ``BL_…`` forms."""
    kind = doc.get("objectType", "") if isinstance(doc, dict) else ""
    want = "VEN_" if client.role == "VEN" else "BL_"
    if not kind.startswith(want):
        return [f"objectType {kind!r}: a {client.role} client sends {want}…_REQUEST"]
    return []


def _post(url: str, token: str | None, note: dict) -> None:
    with contextlib.suppress(httpx.HTTPError):  # not listening: polling is its safety net
        httpx.post(url, json=note, timeout=3.0,
                   headers={"Authorization": f"Bearer {token}"} if token else {})


def _event_end(ev: dict) -> datetime | None:
    """The end of an event's last interval when it can be told simply (for ``active``)."""
    from adapters.dso.openadr3.mapping import parse_duration

    try:
        ip = ev.get("intervalPeriod") or {}
        start = datetime.fromisoformat(ip["start"].replace("Z", "+00:00"))
        step = parse_duration(ip.get("duration", "PT0S"))
        return start + step * max(1, len(ev.get("intervals") or []))
    except (KeyError, ValueError, TypeError, AttributeError):
        return None


def create_app(vtn: VtnDouble):
    """The ASGI app (Starlette) serving ``vtn``: every path and method to
    :meth:`VtnDouble.handle`, in a worker thread (a held call blocks no other)."""
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.responses import JSONResponse, Response
    from starlette.routing import Route

    async def dispatch(request):
        body = await request.body()
        query: dict[str, list[str]] = {}
        for k, v in request.query_params.multi_items():
            query.setdefault(k, []).append(v)
        headers = {k.lower(): v for k, v in request.headers.items()}
        reply = await run_in_threadpool(vtn.handle, request.method, request.url.path, query,
                                        headers, body)
        if reply.body is None:
            return Response(status_code=reply.status, headers=reply.headers)
        return JSONResponse(reply.body, status_code=reply.status, headers=reply.headers)

    return Starlette(routes=[Route("/{path:path}", dispatch,
                                   methods=["GET", "POST", "PUT", "DELETE"])])


class RunningVtn:
    """The double served by uvicorn in a thread on 127.0.0.1:``port`` (a context manager);
    :meth:`stop` closes the socket (connection refused), :meth:`start` listens again."""

    def __init__(self, vtn: VtnDouble, port: int):
        self.vtn, self.port = vtn, port
        vtn.base_url = self.url
        self._server = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> RunningVtn:
        import uvicorn

        config = uvicorn.Config(create_app(self.vtn), host="127.0.0.1", port=self.port,
                                log_level="warning", access_log=False, lifespan="off")
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 20
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"the VTN double did not start on port {self.port}")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        if self._server is not None:
            self.vtn.release()
            self._server.should_exit = True
            self._thread.join(30)
            self._server = None

    def __enter__(self) -> RunningVtn:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class BlClient:
    """The DSO's business logic against a VTN (the double or a real one): OAuth2 client
    credentials, then programs, events and reports. For tests and the demo script."""

    def __init__(self, url: str, client_id: str, secret: str, timeout_s: float = 10.0):
        self.http = httpx.Client(base_url=url.rstrip("/"), timeout=timeout_s)
        self._creds = {"grant_type": "client_credentials", "client_id": client_id,
                       "client_secret": secret}
        self._login()

    def __repr__(self) -> str:
        return f"BlClient({str(self.http.base_url)!r}, client_id={self._creds['client_id']!r})"

    def _login(self) -> None:
        token_url = self.http.get("/auth/server").raise_for_status().json()["tokenURL"]
        tok = self.http.post(token_url, data=self._creds).raise_for_status().json()
        self.http.headers["Authorization"] = f"Bearer {tok['access_token']}"

    def close(self) -> None:
        self.http.close()

    def _do(self, method: str, path: str, **kw) -> Any:
        r = self.http.request(method, path, **kw)
        if r.status_code == 401:  # the token expired: one fresh one
            self._login()
            r = self.http.request(method, path, **kw)
        if r.status_code >= 400:
            raise RuntimeError(f"{method} {path}: {r.status_code} {r.text[:500]}")
        return r.json()

    def create_program(self, name: str, **extra) -> dict:
        return self._do("POST", "/programs", json={"programName": name, **extra})

    def create_event(self, body: dict) -> dict:
        return self._do("POST", "/events", json=body)

    def update_event(self, event_id: str, body: dict) -> dict:
        return self._do("PUT", f"/events/{event_id}", json=body)

    def delete_event(self, event_id: str) -> dict:
        return self._do("DELETE", f"/events/{event_id}")

    def all(self, path: str, **params) -> list[dict]:
        out, skip = [], 0
        while True:
            page = self._do("GET", path, params={**params, "skip": skip, "limit": 50})
            out += page
            if len(page) < 50:
                return out
            skip += 50

    def reports(self, **params) -> list[dict]:
        return self.all("/reports", **params)


def limit_event(program_id: str, start: datetime, n: int, value_kw: float, *,
                payload_type: str = "IMPORT_CAPACITY_LIMIT", name: str = "limit",
                values: list[float] | None = None) -> dict:
    """An event body: ``n`` quarter-hour intervals from ``start`` carrying ``payload_type`` =
    ``value_kw`` (or ``values``, one per interval), units KW."""
    vals = values if values is not None else [value_kw] * n
    return {"programID": program_id, "eventName": name,
            "payloadDescriptors": [{"objectType": "EVENT_PAYLOAD_DESCRIPTOR",
                                    "payloadType": payload_type, "units": "KW"}],
            "intervalPeriod": {"start": _iso(start), "duration": "PT15M"},
            "intervals": [{"id": k, "payloads": [{"type": payload_type, "values": [v]}]}
                          for k, v in enumerate(vals)]}


def envelope_event(program_id: str, name: str = "envelope") -> dict:
    """The program's envelope event: it asks every VEN for the envelope reports."""
    return {"programID": program_id, "eventName": name,
            "reportDescriptors": [{"payloadType": t, "readingType": "FORECAST", "units": "KW"}
                                  for t in ("BASELINE", "UP_REGULATION_AVAILABLE",
                                            "DOWN_REGULATION_AVAILABLE")],
            "intervals": []}


def main(argv: list[str] | None = None) -> int:
    """Serve the double until SIGTERM/SIGINT (see the module docstring)."""
    import uvicorn

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--clients", required=True, help="JSON file: {\"clients\": [...]}")
    ap.add_argument("--token-ttl-s", type=float, default=300.0)
    args = ap.parse_args(argv)
    with open(args.clients, encoding="utf-8") as fh:
        doc = json.load(fh)
    clients = [ClientCredentials(c["client_id"], c["secret"], c["role"]) for c in doc["clients"]]
    vtn = VtnDouble(clients, token_ttl_s=args.token_ttl_s,
                    base_url=f"http://127.0.0.1:{args.port}")
    print(f"VTN double listening on http://127.0.0.1:{args.port}", flush=True)
    uvicorn.run(create_app(vtn), host="127.0.0.1", port=args.port, log_level="warning",
                access_log=False, lifespan="off")
    if vtn.violations:
        print(f"{len(vtn.violations)} violations:", *vtn.violations[:20], sep="\n", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
