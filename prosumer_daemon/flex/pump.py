"""Glue between a FlexChannel (files or HTTP) and the FlexService: one call per cycle or event.

:func:`pump` takes every received message, lets :meth:`FlexService.handle` decide, and sends
every message the service produced (responses, activation statuses, delivery reports): those
caused by a received message via ``channel.reply(incoming, …)``, the rest (lifecycle updates from
``tick``/``record``) via ``channel.publish(…)``. Unusable input goes to ``channel.reject`` when the
channel has one, else a MALFORMED error body is replied. Each message is isolated: whatever
happens while handling or answering one (a bad message, a bug, a failing reply) only affects its
own answer — it is answered REJECTED (``MALFORMED`` for bad input, ``INTERNAL_ERROR`` otherwise,
where a request id can be read) and filed aside, and the pass goes on. A bad message never
touches what was accepted before (the service keeps state; this module keeps none).
:func:`publish_envelope` registers an envelope with the service and publishes it.
"""

from __future__ import annotations

import contextlib
import uuid
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from prosumer_daemon.errors import InputError
from prosumer_daemon.flex.envelope import Envelope
from prosumer_daemon.flex.messages import FlexRequestResponse, cut_reason
from prosumer_daemon.flex.service import FlexService
from prosumer_daemon.ports import FlexChannel, Incoming


@dataclass(frozen=True)
class Action:
    """What the pump did: ``kind`` is "reply", "publish" or "reject"."""

    kind: str
    source: str = ""
    message_type: str = ""
    request_id: str | None = None
    detail: str = ""


def _dump(msg: Any) -> dict:
    return msg.model_dump(mode="json") if hasattr(msg, "model_dump") else dict(msg)


def _reject(channel: FlexChannel, inc: Incoming, reason: str) -> None:
    reject = getattr(channel, "reject", None)
    if reject is not None:
        reject(inc, reason)
    else:
        channel.reply(inc, {"type": "Error", "reason_code": "MALFORMED", "reason": reason})


def _sent(kind: str, inc: Incoming | None, msg: dict) -> Action:
    rid = msg.get("request_id")
    detail = msg.get("reason_code") or msg.get("status") or msg.get("result") or ""
    return Action(kind, inc.source if inc else "", msg.get("type", ""),
                  None if rid is None else str(rid), str(detail))


def _publish_all(channel: FlexChannel, messages: list) -> list[Action]:
    out = []
    for m in messages:
        d = _dump(m)
        channel.publish(d)
        out.append(_sent("publish", None, d))
    return out


def pump(channel: FlexChannel, service: FlexService, now: datetime) -> list[Action]:
    """Receive, handle, answer; returns the actions in order. ``now``: aware UTC."""
    actions = _publish_all(channel, service.drain())  # lifecycle updates queued since last time
    for inc in channel.receive():
        try:
            actions += _one(channel, service, inc, now)
        except Exception as err:  # noqa: BLE001 — one message must never stop the others
            actions += _failed(channel, service, inc, now, err)
    actions += _publish_all(channel, service.drain())
    return actions


def _one(channel: FlexChannel, service: FlexService, inc: Incoming, now: datetime
         ) -> list[Action]:
    actions = []
    try:
        result = service.handle(inc.raw, now)
    except InputError as err:
        reason = cut_reason(str(err))
        _reject(channel, inc, reason)
        return [Action("reject", inc.source, detail=reason)]
    out = service.drain()
    if result is not None and not any(m is result for m in out):
        out.insert(0, result)  # e.g. DUPLICATE_CONFLICT answers are not queued
    for m in out:
        d = _dump(m)
        channel.reply(inc, d)
        actions.append(_sent("reply", inc, d))
    code = getattr(result, "reason_code", None)
    if code is not None and str(getattr(code, "value", code)) == "MALFORMED":
        _reject(channel, inc, result.reason)  # answered, and the input filed aside
        actions.append(Action("reject", inc.source, detail=result.reason))
    return actions


def _failed(channel: FlexChannel, service: FlexService, inc: Incoming, now: datetime,
            err: Exception) -> list[Action]:
    """The building failed on this message: answer it REJECTED/INTERNAL_ERROR where it names a
    request, file it aside with the reason; anything failing here is swallowed (logged by the
    channel's caller through the returned action)."""
    reason = cut_reason(f"the building failed on this message: {type(err).__name__}: {err}")
    actions = []
    rid = _request_id(inc.raw)
    if rid is not None:
        with contextlib.suppress(Exception):  # the rejection below still files it
            d = _dump(FlexRequestResponse(
                sent_at=now, site_id=service.site_id, request_id=rid, revision=1,
                result="REJECTED", reason_code="INTERNAL_ERROR", reason=reason))
            channel.reply(inc, d)
            actions.append(_sent("reply", inc, d))
    with contextlib.suppress(Exception):  # nothing more can be done for this message
        _reject(channel, inc, reason)
    actions.append(Action("reject", inc.source, detail=reason))
    return actions


def _request_id(raw) -> uuid.UUID | None:
    import json

    try:
        data = json.loads(raw.decode("utf-8-sig") if isinstance(raw, bytes) else raw)
        return uuid.UUID(str(data["request_id"]))
    except Exception:  # noqa: BLE001
        return None


def publish_envelope(channel: FlexChannel, service: FlexService, env: Envelope) -> dict:
    """Register ``env`` with the service (requests are checked against it) and publish it."""
    service.publish(env)
    msg = _dump(env.message)
    channel.publish(msg)
    return msg
