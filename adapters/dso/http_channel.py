"""The shared state behind the DSO HTTP API: a FlexChannel the daemon thread drives.

The web app (:mod:`.http_api`, uvicorn's thread) calls :meth:`HttpChannel.submit` and the read
methods; the daemon calls ``receive()`` / ``publish()`` / ``reply()`` / ``reject()``. One lock
guards all state; every method returns copies. A submit sets :attr:`HttpChannel.received` (a
``threading.Event``) and calls the optional ``on_receive(incoming)`` so the daemon can re-solve at
once (keep that callback short: it runs on the web server's thread).

What the DSO can poll, per request id: the answer for each revision (a DUPLICATE_CONFLICT answer
never replaces the stored answer of that revision), the activation statuses, the delivery report,
the last error; per receipt (``received_id``): PENDING, ANSWERED or REJECTED with the answers.
Memory is bounded: the oldest requests and receipts are dropped beyond ``max_records``, and the
inbox holds at most ``max_pending`` messages and ``max_pending_bytes`` bytes between two passes
of the daemon — a submit beyond raises :class:`Busy` (the API answers 429 with ``Retry-After``);
nothing already queued is ever dropped.
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime

from prosumer_daemon.ports import Incoming

log = logging.getLogger(__name__)
MAX_STATUSES = 100


@dataclass
class _Request:
    site_id: str
    responses: dict[int, dict] = field(default_factory=dict)
    last_answer: dict | None = None
    statuses: list[dict] = field(default_factory=list)
    delivery: dict | None = None
    last_error: dict | None = None
    pending: int = 0


@dataclass
class _Receipt:
    request_id: str | None
    kind: str
    state: str = "PENDING"
    answers: list[dict] = field(default_factory=list)
    error: dict | None = None


class Busy(Exception):  # noqa: N818 — a state, not a failure of the caller
    """The inbox is full until the daemon's next pass; ``retry_after_s`` says when to retry."""

    def __init__(self, reason: str, retry_after_s: int):
        super().__init__(reason)
        self.retry_after_s = retry_after_s


class HttpChannel:
    """FlexChannel for the HTTP API of one building (``site_id``)."""

    def __init__(self, site_id: str, *, on_receive: Callable[[Incoming], None] | None = None,
                 clock: Callable[[], datetime] = lambda: datetime.now(UTC),
                 max_records: int = 10_000, max_pending: int = 1000,
                 max_pending_bytes: int = 16_000_000, retry_after_s: int = 60):
        self.site_id, self.on_receive, self.clock = site_id, on_receive, clock
        self.max_records = max_records
        self.max_pending, self.max_pending_bytes = max_pending, max_pending_bytes
        self.retry_after_s = retry_after_s
        self._pending_bytes = 0
        self.received = threading.Event()
        self._lock = threading.Lock()
        self._inbox: deque[Incoming] = deque()
        self._envelope: dict | None = None
        self._requests: OrderedDict[str, _Request] = OrderedDict()
        self._receipts: OrderedDict[str, _Receipt] = OrderedDict()

    # --- web side --------------------------------------------------------------------------------
    def submit(self, raw: bytes, *, kind: str, request_id: str | None, site_id: str,
               client: str = "") -> str:
        """Queue a message for the daemon; returns its ``received_id``. :class:`Busy` when the
        inbox is full (count or bytes)."""
        rid = str(uuid.uuid4())
        inc = Incoming(source=f"http:{client}", raw=raw, received_utc=self.clock(),
                       meta={"received_id": rid, "kind": kind, "request_id": request_id})
        with self._lock:
            if (len(self._inbox) >= self.max_pending
                    or self._pending_bytes + len(raw) > self.max_pending_bytes):
                raise Busy(f"{len(self._inbox)} messages ({self._pending_bytes} bytes) are "
                           "waiting for the building's next cycle; send again later",
                           self.retry_after_s)
            self._pending_bytes += len(raw)
            self._receipts[rid] = _Receipt(request_id, kind)
            self._trim(self._receipts)
            if request_id is not None:
                rec = self._record(request_id, site_id)
                rec.pending += 1
            self._inbox.append(inc)
        log.debug("queued %s %s", kind, rid)
        self.received.set()
        if self.on_receive is not None:
            try:
                self.on_receive(inc)
            except Exception:  # the daemon's hook must not break the API
                log.exception("on_receive callback failed")
        return rid

    def latest_envelope(self) -> dict | None:
        with self._lock:
            return None if self._envelope is None else dict(self._envelope)

    def site_of(self, request_id: str) -> str | None:
        with self._lock:
            rec = self._requests.get(request_id)
            return None if rec is None else rec.site_id

    def latest_revision(self, request_id: str) -> int:
        with self._lock:
            rec = self._requests.get(request_id)
            return max(rec.responses, default=1) if rec else 1

    def request_view(self, request_id: str) -> dict | None:
        with self._lock:
            rec = self._requests.get(request_id)
            if rec is None:
                return None
            top = max(rec.responses, default=None)
            return {
                "request_id": request_id, "site_id": rec.site_id, "pending": rec.pending,
                "response": None if top is None else rec.responses[top],
                "responses": {str(k): v for k, v in sorted(rec.responses.items())},
                "last_answer": rec.last_answer,
                "status": rec.statuses[-1] if rec.statuses else None,
                "last_error": rec.last_error, "delivery_available": rec.delivery is not None}

    def statuses(self, request_id: str) -> list[dict] | None:
        with self._lock:
            rec = self._requests.get(request_id)
            return None if rec is None else list(rec.statuses)

    def delivery(self, request_id: str) -> dict | None:
        with self._lock:
            rec = self._requests.get(request_id)
            return None if rec is None else rec.delivery

    def receipt(self, received_id: str) -> dict | None:
        with self._lock:
            r = self._receipts.get(received_id)
            if r is None:
                return None
            return {"received_id": received_id, "kind": r.kind, "request_id": r.request_id,
                    "state": r.state, "answers": list(r.answers), "error": r.error}

    def queued(self) -> int:
        with self._lock:
            return len(self._inbox)

    # --- daemon side (FlexChannel) ---------------------------------------------------------------
    def receive(self) -> list[Incoming]:
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
            self._pending_bytes = 0
            self.received.clear()
        return items

    def publish(self, message: dict) -> None:
        with self._lock:
            self._store(message)

    def reply(self, incoming: Incoming, message: dict) -> None:
        with self._lock:
            receipt = self._receipt_of(incoming)
            if receipt is not None:
                receipt.answers.append(message)
                if receipt.state == "PENDING":
                    receipt.state = "ANSWERED"
            self._store(message)

    def reject(self, incoming: Incoming, reason: str) -> None:
        """The daemon could not use a received message: record a MALFORMED-style error."""
        error = {"reason_code": "MALFORMED", "reason": reason}
        with self._lock:
            receipt = self._receipt_of(incoming)
            if receipt is not None:
                receipt.state, receipt.error = "REJECTED", error
            rid = incoming.meta.get("request_id")
            if rid in self._requests:
                self._requests[rid].last_error = error

    # --- internals (lock held) -------------------------------------------------------------------
    def _receipt_of(self, incoming: Incoming) -> _Receipt | None:
        receipt = self._receipts.get(incoming.meta.get("received_id", ""))
        if receipt is not None and receipt.state == "PENDING" and receipt.request_id:
            rec = self._requests.get(receipt.request_id)
            if rec is not None and rec.pending:
                rec.pending -= 1
        return receipt

    def _record(self, request_id: str, site_id: str) -> _Request:
        rec = self._requests.get(request_id)
        if rec is None:
            rec = self._requests[request_id] = _Request(site_id)
            self._trim(self._requests)
        return rec

    def _trim(self, table: OrderedDict) -> None:
        while len(table) > self.max_records:
            table.popitem(last=False)

    def _store(self, message: dict) -> None:
        kind = message.get("type")
        if kind == "FlexEnvelope":
            self._envelope = dict(message)
            return
        rid = message.get("request_id")
        if rid is None:
            return
        rec = self._record(str(rid), str(message.get("site_id", self.site_id)))
        if kind == "FlexRequestResponse":
            rec.last_answer = message
            rev = int(message.get("revision", 1))
            conflict = message.get("reason_code") == "DUPLICATE_CONFLICT"
            if rev not in rec.responses or not conflict:
                rec.responses[rev] = message
        elif kind == "FlexActivationStatus":
            rec.statuses.append(message)
            del rec.statuses[:-MAX_STATUSES]
        elif kind == "FlexDeliveryReport":
            rec.delivery = message
