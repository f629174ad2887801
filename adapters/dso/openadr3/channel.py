"""The building as an OpenADR 3.1.0 VEN: a FlexChannel against a VTN.

A worker thread does all the network work; the daemon's calls never wait on the VTN:

* ``receive()`` hands over the requests the worker found (JSON ``FlexRequest`` /
  ``FlexRequestRevocation``, ``meta["openadr3"]`` says where they came from);
* ``publish()`` / ``reply()`` / ``reject()`` turn the building's messages into reports and put
  them in the outbox on disk (:mod:`.outbox`); the worker sends them in order.

The worker, every ``poll_s`` (at once when a webhook notification arrives or a report waits):
registers the VEN and its resource by name (idempotent: found first, created if missing), finds
the program by name and, with ``callback`` configured, keeps one webhook subscription to its
events (polling stays the safety net); then reads the targets BL gave the VEN and its resource
and ``GET /events?programID=…`` (all pages), maps every new event version (:mod:`.mapping`),
and sends the outbox.

Idempotency and restarts: the versions handed over, the request ids and revisions per event
and the reports waiting are kept in ``state_dir`` (``ven-state.json``, ``outbox/``). A version
is handed over once; one whose answer was not yet reported when the process stopped is handed
over again after the restart (the FlexService answers a repeat with the stored answer). An
older version (a replay) or the same one again (same modificationDateTime and content) is
ignored; a run of intervals whose request did not change in a new version keeps its revision.
An event that disappears from the VTN (deleted: gone from the list and ``GET /events/{id}``
answers 404), loses its request intervals (cancelled) or no longer targets this VEN revokes its
requests that have not ended.

A malformed event (a bad payload, an interval off the grid, missing fields) is answered with a
MALFORMED rejection report where its id can be read, logged once per event version, and never
touches the others or what was accepted before. Tokens and the secret are never logged.
Touches: the VTN (HTTP), ``state_dir``, and the callback listener when configured.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import secrets
import threading
import time
import uuid
from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from pydantic import ValidationError

from adapters.atomic import atomic_write
from adapters.dso.openadr3 import mapping as m
from adapters.dso.openadr3.client import VtnClient, VtnError
from adapters.dso.openadr3.models import Event, Program, Resource, Subscription, Ven
from adapters.dso.openadr3.outbox import Outbox
from prosumer_daemon.ports import Incoming

log = logging.getLogger(__name__)
STATE_VERSION = 1
PAGE = 50
ENVELOPE_EVENT = "@envelope"  # an outbox entry's eventID, resolved when it is sent


@dataclass(frozen=True)
class CallbackSettings:
    """The webhook listener: bind ``listen:port``, tell the VTN ``url`` (reaching it)."""

    listen: str
    port: int
    url: str


@dataclass(frozen=True)
class VenSettings:
    """``dso_openadr3`` of daemon.yaml with the secret read (never shown)."""

    vtn_url: str
    client_id: str
    client_secret: str = field(repr=False)
    program: str = ""
    ven_name: str = ""
    resource_name: str = ""
    poll_s: float = 60.0
    request_payload_types: Mapping[str, str] = field(
        default_factory=lambda: dict(m.DEFAULT_PAYLOAD_TYPES))
    envelope_event: str | None = None
    timeout_s: float = 5.0
    retries: int = 2
    callback: CallbackSettings | None = None
    outbox_max: int = 5000
    flush_s: float = 10.0


def _utc_now() -> datetime:
    return datetime.now(UTC)


class VenChannel:
    """FlexChannel over OpenADR 3.1.0 (module docstring). ``start=False``: no worker thread;
    call :meth:`run_once` (tests)."""

    def __init__(self, settings: VenSettings, *, site_id: str, state_dir: Path | str,
                 clock: Callable[[], datetime] = _utc_now, transport=None, start: bool = True):
        self.cfg, self.site_id, self.clock = settings, site_id, clock
        self.url = settings.vtn_url.rstrip("/")
        self.state_dir = Path(state_dir)
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.client = VtnClient(self.url, settings.client_id, settings.client_secret,
                                timeout_s=settings.timeout_s, retries=settings.retries,
                                transport=transport)
        self.outbox = Outbox(self.state_dir / "outbox", settings.outbox_max)
        self._state_path = self.state_dir / "ven-state.json"
        self._lock = threading.RLock()
        self._pass_lock = threading.Lock()
        self._inbox: deque[Incoming] = deque()
        self._wake, self._stop = threading.Event(), threading.Event()
        self._poll_at = 0.0  # time.monotonic() of the next poll
        self._logged: set[str] = set()
        self._down: str | None = None
        self._answered: set[str] = set()  # incoming ids replied to in this process
        self.ids: dict[str, str | None] = {"ven": None, "resource": None, "program": None,
                                           "envelope_event": None}
        self._names: set[str] = {settings.ven_name, settings.resource_name}
        self._program_descriptors: list[dict] = []
        self._polled = False
        self._subscribed: bool | None = None if settings.callback else False
        self._callback_token = secrets.token_urlsafe(24)
        self._httpd: ThreadingHTTPServer | None = None
        self.sent: Counter[str] = Counter()
        self.polls = 0
        self.state = self._load()
        self._thread: threading.Thread | None = None
        if settings.callback is not None:
            self._serve_callback(settings.callback)
        if start:
            self.start()

    def __repr__(self) -> str:
        return f"VenChannel({self.url!r}, ven={self.cfg.ven_name!r})"

    # --- state ---------------------------------------------------------------------------------
    def _load(self) -> dict:
        fresh = {"version": STATE_VERSION, "vtn_url": self.url, "events": {}, "requests": {}}
        try:
            doc = json.loads(self._state_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return fresh
        except (OSError, ValueError) as err:
            log.error("openadr3 state %s unreadable, starting empty: %s", self._state_path, err)
            return fresh
        if not isinstance(doc, dict) or doc.get("version") != STATE_VERSION or \
                doc.get("vtn_url") != self.url or not isinstance(doc.get("events"), dict):
            log.warning("openadr3 state %s is for another VTN or version; starting empty",
                        self._state_path)
            return fresh
        for ev in doc["events"].values():
            if not ev.get("answered", True):  # handed over, not answered: hand over again
                ev["redeliver"] = True
        return doc

    def _save(self) -> None:
        with self._lock:  # snapshot and write together: an older snapshot never wins
            data = json.dumps(self.state, separators=(",", ":")).encode()
            try:
                atomic_write(self._state_path, data)
            except OSError as err:
                self._once("save", logging.WARNING, "openadr3 state not saved: %s", err)

    def _once(self, key: str, level: int, msg: str, *args) -> None:
        if key not in self._logged:
            self._logged.add(key)
            log.log(level, msg, *args)

    # --- FlexChannel ---------------------------------------------------------------------------
    def receive(self) -> list[Incoming]:
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
        return items

    def publish(self, message: dict) -> None:
        kind = message.get("type")
        if kind == "FlexEnvelope":
            body = m.envelope_report(message, ENVELOPE_EVENT, self.cfg.ven_name,
                                     self.cfg.resource_name)
            self._enqueue("envelope", body, ENVELOPE_EVENT)
            return
        rid = message.get("request_id")
        target = self._target_of(str(rid)) if rid is not None else None
        if target is not None:
            self._report_for(message, target)

    def reply(self, incoming: Incoming, message: dict) -> None:
        ctx = incoming.meta.get("openadr3")
        if ctx is None:
            return
        if not ctx.get("deleted"):  # a deleted event takes no reports
            self._report_for(message, m.ReportTarget(
                ctx["event_id"], _intervals(ctx["intervals"]), ctx.get("stamp", "")))
        self._answer(ctx)

    def reject(self, incoming: Incoming, reason: str) -> None:
        ctx = incoming.meta.get("openadr3")
        if ctx is None:
            return
        if ctx["id"] not in self._answered and not ctx.get("deleted"):
            self._enqueue("ack", m.reject_report(
                ctx["event_id"], _intervals(ctx["intervals"]), ctx.get("stamp", ""), reason,
                self.cfg.ven_name, self.cfg.resource_name), ctx["event_id"])
        self._answer(ctx)

    def _report_for(self, message: dict, target: m.ReportTarget) -> None:
        kind, c, r = message.get("type"), self.cfg.ven_name, self.cfg.resource_name
        if kind == "FlexRequestResponse":
            self._enqueue("ack", m.ack_report(message, target, c, r), target.event_id)
        elif kind == "FlexActivationStatus":
            self._enqueue("status", m.status_report(message, target, c, r), target.event_id)
        elif kind == "FlexDeliveryReport":
            body = m.delivery_report(message, target, c, r)
            if body is not None:
                self._enqueue("delivery", body, target.event_id)

    def _target_of(self, rid: str) -> m.ReportTarget | None:
        with self._lock:
            req = self.state["requests"].get(rid)
            if req is None:
                return None
            ev = self.state["events"].get(req["event"])
            if ev is None or ev.get("deleted"):
                return None
            return m.ReportTarget(req["event"], _intervals(req["intervals"]), ev.get("stamp", ""))

    def _enqueue(self, kind: str, body: dict, event: str) -> None:
        """Into the outbox; a report that cannot be kept (a full disk, a value JSON cannot
        carry) is logged and counted, never raised into the cycle."""
        try:
            self.outbox.append({"kind": kind, "name": body.get("reportName"), "event": event,
                                "body": body})
        except (OSError, ValueError) as err:
            self.sent["not_kept"] += 1
            self._once(f"not-kept:{type(err).__name__}", logging.ERROR,
                       "openadr3 %s report not kept in the outbox: %s", kind, err)
            return
        self._wake.set()

    def _answer(self, ctx: dict) -> None:
        """The incoming ``ctx`` got its (first) answer: its event version is answered once
        every incoming of it is."""
        with self._lock:
            if ctx["id"] in self._answered:
                return
            self._answered.add(ctx["id"])
            ev = self.state["events"].get(ctx["event_id"])
            if ev is None or ev.get("version") != ctx["version"]:
                return
            ev["pending"] = max(0, int(ev.get("pending", 1)) - 1)
            if ev["pending"] == 0:
                ev["answered"] = True
                if ev.get("deleted"):
                    self._forget(ctx["event_id"])
        self._save()

    def _forget(self, eid: str) -> None:
        self.state["events"].pop(eid, None)
        for rid in [k for k, v in self.state["requests"].items() if v["event"] == eid]:
            del self.state["requests"][rid]

    # --- worker --------------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="openadr3-ven", daemon=True)
            self._thread.start()

    def _budget(self) -> float:
        return (self.cfg.retries + 1) * (self.cfg.timeout_s + 1.0)

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.run_once()
            wait = max(0.05, self._poll_at - time.monotonic())
            if self._down is not None:
                wait = min(wait, max(1.0, min(30.0, self.cfg.poll_s)))
            self._wake.wait(wait)
            self._wake.clear()

    def poll_now(self) -> None:
        """Poll at the worker's next chance (a webhook notification)."""
        self._poll_at = 0.0
        self._wake.set()

    def run_once(self, budget_s: float | None = None, *, poll: bool | None = None) -> bool:
        """One pass of the worker: connect, poll when due (or ``poll``), send the outbox.
        True when the VTN answered everything asked."""
        with self._pass_lock:
            deadline = time.monotonic() + (budget_s or 4 * self._budget())
            try:
                self._connect(deadline)
                if poll or (poll is None and time.monotonic() >= self._poll_at):
                    self._poll_at = time.monotonic() + self.cfg.poll_s
                    self._poll(deadline)
                self._flush(deadline)
            except VtnError as err:
                if self._stop.is_set():
                    return False
                if self._down != err.kind:
                    log.warning("openadr3 VTN %s: %s (retrying; reports wait in the outbox)",
                                self.url, err)
                self._down = err.kind
                return False
            except Exception:  # noqa: BLE001 — the worker must live on
                self._once("worker-bug", logging.ERROR, "openadr3 worker failed")
                log.debug("openadr3 worker failure", exc_info=True)
                return False
            if self._down is not None:
                log.info("openadr3 VTN %s reachable again", self.url)
                self._down = None
            return True

    def _call(self, method: str, path: str, deadline: float, **kw) -> Any:
        return self.client.call(method, path, deadline=deadline, **kw)

    def _pages(self, path: str, deadline: float, **params) -> list:
        out, skip = [], 0
        while True:
            if self._stop.is_set():
                raise VtnError(f"GET {path}: stopping", "deadline")
            page = self._call("GET", path, deadline, params={**params, "skip": skip,
                                                               "limit": PAGE})
            if not isinstance(page, list):
                raise VtnError(f"GET {path}: the answer is not a list", "malformed")
            out += page
            if len(page) < PAGE:
                return out
            skip += PAGE

    def _connect(self, deadline: float) -> None:
        c = self.cfg
        if self.ids["ven"] is None:
            vens = [Ven.model_validate(v) for v in self._pages("/vens", deadline,
                                                               venName=c.ven_name)]
            ven = next((v for v in vens if v.venName == c.ven_name), None)
            if ven is None:
                try:
                    ven = Ven.model_validate(self._call(
                        "POST", "/vens", deadline,
                        body={"objectType": "VEN_VEN_REQUEST", "venName": c.ven_name}))
                except VtnError as err:
                    if err.kind == "conflict":
                        raise VtnError(f"ven_name {c.ven_name!r} is registered by another "
                                       "client of the VTN", "conflict") from err
                    raise
                log.info("openadr3 VEN %r registered as %s", c.ven_name, ven.id)
            self.ids["ven"] = ven.id
        if self.ids["resource"] is None:
            found = [Resource.model_validate(r) for r in self._pages(
                "/resources", deadline, venID=self.ids["ven"], resourceName=c.resource_name)]
            res = next((r for r in found if r.resourceName == c.resource_name), None)
            if res is None:
                res = Resource.model_validate(self._call(
                    "POST", "/resources", deadline,
                    body={"objectType": "VEN_RESOURCE_REQUEST", "resourceName": c.resource_name,
                          "venID": self.ids["ven"]}))
                log.info("openadr3 resource %r registered as %s", c.resource_name, res.id)
            self.ids["resource"] = res.id
        if self.ids["program"] is None:
            programs = [Program.model_validate(p) for p in self._pages("/programs", deadline)]
            prog = next((p for p in programs if p.programName == c.program), None)
            if prog is None:
                raise VtnError(f"program {c.program!r} is not on the VTN (or not visible to "
                               f"client {c.client_id})", "not_found")
            self.ids["program"] = prog.id
            self._program_descriptors = list(prog.payloadDescriptors or [])
        if self._subscribed is None:
            self._subscribe(deadline)

    def _subscribe(self, deadline: float) -> None:
        """Keep one webhook subscription to the program's events. It never holds polling up:
        a VTN that refuses it (4xx, 501) leaves the VEN polling only; one that is down or
        slow is asked again at the next pass."""
        cb = self.cfg.callback
        body = {"clientName": self.cfg.ven_name, "programID": self.ids["program"],
                "objectOperations": [{"objects": ["EVENT"],
                                      "operations": ["CREATE", "UPDATE", "DELETE"],
                                      "callbackUrl": cb.url, "bearerToken": self._callback_token}]}
        try:
            subs = [Subscription.model_validate(s) for s in self._pages(
                "/subscriptions", deadline, programID=self.ids["program"],
                clientName=self.cfg.ven_name)]
            mine = next((s for s in subs if any(o.get("callbackUrl") == cb.url
                                                for o in s.objectOperations)), None)
            if mine is None:
                self._call("POST", "/subscriptions", deadline, body=body)
            else:
                self._call("PUT", f"/subscriptions/{mine.id}", deadline, body=body)
        except VtnError as err:
            if err.transient:
                self._once("subscribe-later", logging.WARNING, "openadr3 webhook subscription "
                           "not made yet (%s): polling, and trying again", err)
                return
            self._subscribed = False
            log.warning("openadr3 webhook subscription refused (%s): polling only", err)
            return
        self._subscribed = True
        log.info("openadr3 subscribed to events of program %s at %s", self.ids["program"],
                 cb.url)

    # --- events --------------------------------------------------------------------------------
    def _refresh_targets(self, deadline: float) -> None:
        """The names an event may target this VEN by: the VEN's and its resource's names and
        the targets BL gave either (read every poll: BL may change them at any time). One that
        BL removed is registered again at the next pass."""
        names = {self.cfg.ven_name, self.cfg.resource_name}
        for key, model in (("ven", Ven), ("resource", Resource)):
            try:
                obj = model.model_validate(self._call("GET", f"/{key}s/{self.ids[key]}",
                                                      deadline))
            except VtnError as err:
                if err.kind == "not_found":
                    self.ids["resource"] = None
                    if key == "ven":
                        self.ids["ven"] = None
                raise
            names |= set(obj.targets or [])
        self._names = names

    def _poll(self, deadline: float) -> None:
        self._refresh_targets(deadline)
        raw = self._pages("/events", deadline, programID=self.ids["program"])
        self.polls += 1
        envelope, seen = None, set()
        for doc in raw:
            eid = doc.get("id") if isinstance(doc, dict) else None
            if isinstance(eid, str):
                seen.add(eid)
            try:
                ev = Event.model_validate(doc)
            except ValidationError:
                ev = None
            if ev is not None and m.is_envelope_event(
                    ev, self.cfg.envelope_event, self.cfg.request_payload_types) and (
                    envelope is None or ev.createdDateTime > envelope.createdDateTime):
                envelope = ev
        self.ids["envelope_event"] = envelope.id if envelope is not None else None
        if envelope is None:
            self._once("no-envelope", logging.WARNING, "openadr3 program %r has no envelope "
                       "event (%s): envelope reports are not sent", self.cfg.program,
                       f"eventName {self.cfg.envelope_event!r}" if self.cfg.envelope_event
                       else "reportDescriptors asking for BASELINE, no request payloads")
        for doc in raw:
            if envelope is not None and isinstance(doc, dict) and doc.get("id") == envelope.id:
                continue
            try:
                self._ingest(doc)
            except Exception:  # noqa: BLE001 — one event must never stop the others
                self._once(f"bug:{_digest(doc)}", logging.ERROR,
                           "openadr3 event could not be handled: %s", _describe(doc))
                log.debug("openadr3 event failure", exc_info=True)
        with self._lock:
            gone = [eid for eid, ev in self.state["events"].items()
                    if eid not in seen and (not ev.get("deleted") or ev.get("redeliver"))]
        for eid in gone:
            if not self._still_there(eid, deadline):
                self._deleted(eid)
        self._polled = True
        self._save()

    def _still_there(self, eid: str, deadline: float) -> bool:
        """Whether an event missing from the list is on the VTN all the same (pages shift when
        another event is deleted between two of them): ``GET /events/{id}``, 404 means gone."""
        try:
            self._call("GET", f"/events/{eid}", deadline)
        except VtnError as err:
            if err.kind == "not_found":
                return False
            raise
        return True

    def _ingest(self, doc: Any) -> None:
        now = self.clock()
        try:
            ev = Event.model_validate(doc)
        except ValidationError as err:
            self._malformed_doc(doc, err)
            return
        rev, digest = m.event_revision(ev), _content_digest(doc)
        stamp = doc["modificationDateTime"]  # as the VTN wrote it (echoed in the answers)
        with self._lock:
            prior = self.state["events"].get(ev.id)
        if prior is not None and not prior.get("redeliver") and _known(prior, rev, digest):
            return  # a version handed over already, an older one (a replay), or a bad one
        runs: list[m.Run] = []
        if ev.targets and not (set(ev.targets) & self._names):
            self._once(f"targets:{ev.id}", logging.INFO, "openadr3 event %s targets %s, not "
                       "this VEN: ignored", ev.id, ev.targets)
            if prior is None:  # not recorded: looked at again should BL add the VEN's target
                return
            reason = f"the DSO re-targeted event {ev.id} away from this VEN"
        else:
            try:
                runs = m.runs(ev, self._program_descriptors, self.cfg.request_payload_types)
            except m.EventProblem as p:
                self._reject_event(ev, stamp, digest, p, prior)
                return
            reason = (f"the DSO cancelled event {ev.id} (no request intervals left)" if not runs
                      else f"the DSO modified event {ev.id}: this part was removed")
        new: dict[str, dict] = {}
        for run in runs:
            rid = str(m.request_id(self.url, ev.id, run.key))
            with self._lock:
                old = self.state["requests"].get(rid)
            if old is not None and old["content"] == run.content():
                revision = old["revision"]
            else:
                revision = rev if old is None or rev > old["revision"] else old["revision"] + 1
            new[rid] = {"event": ev.id, "content": run.content(), "revision": revision,
                        "intervals": [[s.interval_id, m.iso(s.start), m.iso(s.end)]
                                      for s in run.spans], "end": m.iso(run.end), "run": run}
        if prior is None and runs and all(r.end <= now for r in runs):
            self._record(ev.id, rev, stamp, digest, {}, [])  # history: nothing to do
            return
        live_before = [] if prior is None else [
            r for r in dict.fromkeys([*prior.get("live", []), *(
                prior.get("revoking", []) if prior.get("redeliver") else [])]) if r not in new]
        incomings = [inc for rid in live_before if (inc := self._revocation(
            ev.id, rid, rev, stamp, reason, deleted=False)) is not None]
        for rid, r in new.items():
            try:
                msg = m.flex_request(r["run"], rid=uuid.UUID(rid), revision=r["revision"],
                                     site_id=self.site_id, sent_at=ev.modificationDateTime,
                                     sender=self.cfg.program)
            except ValueError as err:  # e.g. the message model refuses the window
                self._reject_event(ev, stamp, digest, m.EventProblem(str(err)[:500], [
                    s.interval_id for s in r["run"].spans]), prior)
                return
            incomings.append(self._incoming(ev.id, rid, rev, stamp, r["intervals"], msg,
                                            "request", deleted=False))
        self._record(ev.id, rev, stamp, digest, {k: {x: y for x, y in v.items() if x != "run"}
                                                  for k, v in new.items()}, incomings)
        if incomings:
            log.info("openadr3 event %s version %s: %d request(s), %d revocation(s)", ev.id,
                     stamp, len(new), len(incomings) - len(new))

    def _record(self, eid: str, rev: int, stamp: str, digest: str, new: dict, incomings: list
                ) -> None:
        with self._lock:
            self.state["requests"].update(new)
            revoking = [i.meta["openadr3"]["request_id"] for i in incomings
                        if i.meta["openadr3"]["kind"] == "revocation"]
            self.state["events"][eid] = {"version": rev, "stamp": stamp, "digest": digest,
                                         "answered": not incomings, "pending": len(incomings),
                                         "live": list(new), "revoking": revoking}
            self._inbox.extend(incomings)

    def _incoming(self, eid: str, rid: str, rev: int, stamp: str, intervals: list, msg: dict,
                  kind: str, *, deleted: bool) -> Incoming:
        ctx = {"id": str(uuid.uuid4()), "event_id": eid, "version": rev, "stamp": stamp,
               "request_id": rid, "kind": kind, "intervals": intervals, "deleted": deleted}
        return Incoming(source=f"openadr3:{eid}", raw=json.dumps(msg).encode(),
                        received_utc=self.clock(), meta={"openadr3": ctx})

    def _revocation(self, eid: str, rid: str, rev: int, stamp: str, reason: str, *,
                    deleted: bool) -> Incoming | None:
        with self._lock:
            req = self.state["requests"].get(rid)
        if req is None or m.parse_time(req["end"]) <= self.clock():
            return None  # ended: nothing left to revoke
        msg = m.flex_revocation(rid, req["revision"], site_id=self.site_id,
                                sent_at=self.clock(), reason=reason)
        return self._incoming(eid, rid, rev, stamp, req["intervals"], msg, "revocation",
                              deleted=deleted)

    def _deleted(self, eid: str) -> None:
        with self._lock:
            prior = self.state["events"].get(eid)
            if prior is None:
                return
            incs = [i for rid in prior.get("live", []) if (i := self._revocation(
                eid, rid, prior["version"], prior.get("stamp", ""),
                f"the DSO deleted event {eid}", deleted=True)) is not None]
            if not incs:
                self._forget(eid)
                return
            self.state["events"][eid] = {**prior, "deleted": True, "answered": False,
                                         "pending": len(incs), "redeliver": False}
            self._inbox.extend(incs)
        log.info("openadr3 event %s deleted: %d request(s) revoked", eid, len(incs))

    def _reject_event(self, ev: Event, stamp: str, digest: str, p: m.EventProblem,
                      prior: dict | None) -> None:
        ids = set(p.interval_ids)
        try:
            where: list = [(s.interval_id, s.start, s.end) for s in m.spans(
                ev, self._program_descriptors, self.cfg.request_payload_types)
                if s.interval_id in ids]
        except m.EventProblem:
            where = []
        self._bad_version(ev.id, stamp, digest, p.reason, where or list(p.interval_ids), prior,
                          "is not a usable request")

    def _malformed_doc(self, doc: Any, err: ValidationError) -> None:
        eid = doc.get("id") if isinstance(doc, dict) else None
        reason = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
                           for e in err.errors()[:5])[:500]
        if not isinstance(eid, str) or not eid or len(eid) > 128 or not all(
                ch.isalnum() or ch in "_-" for ch in eid):
            self._once(f"doc:{_digest(doc)}", logging.WARNING,
                       "openadr3 event without a usable id ignored: %s", reason)
            return
        digest = _content_digest(doc)
        with self._lock:
            prior = self.state["events"].get(eid)
        if prior is not None and prior.get("bad") == digest:
            return
        ids = [iv["id"] for iv in doc.get("intervals") or [] if isinstance(iv, dict)
               and isinstance(iv.get("id"), int) and not isinstance(iv.get("id"), bool)]
        self._bad_version(eid, str(doc.get("modificationDateTime", ""))[:64], digest,
                          f"malformed event: {reason}", ids, prior, "is malformed")

    def _bad_version(self, eid: str, stamp: str, digest: str, reason: str, intervals: list,
                     prior: dict | None, what: str) -> None:
        """A version that is no request: logged once, answered with a MALFORMED rejection on
        ``intervals``, remembered (``bad``) so that it is neither handed over nor answered again;
        what an earlier version brought stays as it was."""
        self._once(f"bad:{eid}:{digest}", logging.WARNING, "openadr3 event %s version %s %s: %s",
                   eid, stamp, what, reason)
        self._enqueue("ack", m.reject_report(eid, intervals, stamp, reason, self.cfg.ven_name,
                                             self.cfg.resource_name), eid)
        with self._lock:
            keep = dict(prior or {"version": 0, "answered": True, "live": []})
            keep.update(bad=digest, redeliver=False)
            self.state["events"][eid] = keep

    # --- reports -------------------------------------------------------------------------------
    def _flush(self, deadline: float) -> None:
        for seq, entry in self.outbox.entries():
            if time.monotonic() >= deadline - 0.1 or self._stop.is_set():
                return
            body = entry["body"]
            if entry.get("event") == ENVELOPE_EVENT:
                eid = self.ids["envelope_event"]
                if eid is None:
                    if not self._polled:
                        return  # not polled yet: the envelope event may still come
                    self.outbox.done(seq)  # nowhere to go (logged once by the poll)
                    self.sent["envelope_dropped"] += 1
                    continue
                body = {**body, "eventID": eid}
            if entry.get("uncertain") and entry["kind"] != "envelope" and \
                    self._report_exists(body, deadline):
                self.outbox.done(seq)
                self.sent[entry["kind"]] += 1
                continue
            try:
                self._call("POST", "/reports", deadline, body=body)
            except VtnError as err:
                if err.transient:
                    if err.sent is None and not entry.get("uncertain"):
                        self.outbox.update(seq, {**entry, "uncertain": True})
                    raise
                self._once(f"refused:{entry['kind']}:{err.kind}", logging.WARNING,
                           "openadr3 VTN refused a %s report for good (%s); it is kept in "
                           "outbox/failed", entry["kind"], err)
                self.outbox.fail(seq, str(err))
                continue
            self.outbox.done(seq)
            self.sent[entry["kind"]] += 1

    def _report_exists(self, body: dict, deadline: float) -> bool:
        rows = self._pages("/reports", deadline, eventID=body["eventID"],
                           clientName=body["clientName"])
        return any(isinstance(r, dict) and r.get("reportName") == body["reportName"]
                   for r in rows)

    # --- webhook -------------------------------------------------------------------------------
    def _serve_callback(self, cb: CallbackSettings) -> None:
        owner, path = self, urlparse(cb.url).path or "/"

        class Handler(BaseHTTPRequestHandler):
            timeout = 10  # a client that stalls loses its connection, not a thread for good

            def log_message(self, *args):  # no access log (the token is in a header only)
                pass

            def do_POST(self):  # noqa: N802 — http.server's name
                auth = self.headers.get("Authorization", "")
                good = hmac.compare_digest(auth.encode(),
                                           f"Bearer {owner._callback_token}".encode())
                length = self.headers.get("Content-Length") or "0"
                size = int(length) if length.isdigit() else -1
                status = (401 if not good else 404 if urlparse(self.path).path != path
                          else 400 if size < 0 else 413 if size > 1_000_000 else 0)
                if status:
                    self.send_response(status)
                    self.end_headers()
                    return
                try:
                    note = json.loads(self.rfile.read(size) or b"{}")
                except ValueError:
                    note = {}
                if isinstance(note, dict) and note.get("objectType") == "EVENT":
                    owner.poll_now()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.end_headers()
                self.wfile.write(b"{}")

        self._httpd = ThreadingHTTPServer((cb.listen, cb.port), Handler)
        threading.Thread(target=self._httpd.serve_forever, name="openadr3-callback",
                         daemon=True).start()

    # --- end -----------------------------------------------------------------------------------
    def close(self, flush_s: float | None = None) -> None:
        """Stop the worker, send what the outbox holds for at most ``flush_s`` (default the
        settings'), keep the rest on disk."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:  # a call in flight ends by its time-out
            self._thread.join(min(20.0, self._budget() + 1.0))
        budget = self.cfg.flush_s if flush_s is None else flush_s
        if budget > 0 and len(self.outbox) and (self._thread is None
                                                or not self._thread.is_alive()):
            self._stop.clear()
            self.run_once(budget, poll=False)
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
        self._save()
        self.client.close()

    def status(self) -> dict:
        return {"vtn_url": self.url, "down": self._down, "outbox": len(self.outbox),
                "sent": dict(self.sent), "polls": self.polls, "ids": dict(self.ids)}


def _intervals(rows) -> tuple[tuple[int, datetime, datetime], ...]:
    return tuple((int(i), m.parse_time(s), m.parse_time(e)) for i, s, e in rows)


def _known(prior: dict, rev: int, digest: str) -> bool:
    """Whether an event version was seen: the same content as the version handed over or the
    bad one, or an older revision (a replay). The same revision with other content is new (a
    VTN whose modificationDateTime does not resolve two quick updates)."""
    if digest in (prior.get("digest"), prior.get("bad")):
        return True
    return rev < prior.get("version", 0)


def _content_digest(doc: Any) -> str:
    """An event version: its modificationDateTime and what of it the mapping reads (not, e.g.,
    a status field a VTN might compute on every read)."""
    keep = ("modificationDateTime", "modificationNumber", "programID", "targets",
            "payloadDescriptors", "intervalPeriod", "intervals")
    return _digest({k: doc.get(k) for k in keep} if isinstance(doc, dict) else doc)


def _digest(doc: Any) -> str:
    try:
        text = json.dumps(doc, sort_keys=True, default=str)
    except (TypeError, ValueError):
        text = repr(doc)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _describe(doc: Any) -> str:
    if isinstance(doc, dict):
        return f"id={doc.get('id')!r} modificationDateTime={doc.get('modificationDateTime')!r}"
    return type(doc).__name__


def read_secret(path: Path | str) -> str:
    """The client secret from its file (a systemd credential): stripped, never shown."""
    from prosumer_daemon.errors import ConfigError

    try:
        text = Path(path).read_text(encoding="utf-8").strip()
    except OSError as err:
        raise ConfigError(f"dso_openadr3.client_secret_file {path}: cannot read it "
                          f"({err.strerror})") from None
    if not text:
        raise ConfigError(f"dso_openadr3.client_secret_file {path}: the file is empty")
    return text
