"""Glue between a FlexChannel (files or HTTP) and the FlexService: one call per cycle or event.

:func:`pump` takes every received message, lets :meth:`FlexService.handle` decide, and sends
every message the service produced (responses, activation statuses, delivery reports): those
caused by a received message via ``channel.reply(incoming, …)``, the rest (lifecycle updates from
``tick``/``record``) via ``channel.publish(…)``. Unusable input goes to ``channel.reject`` when the
channel has one, else a MALFORMED error body is replied. It never raises for bad input, and a bad
message never touches what was accepted before (the service keeps state; this module keeps none).
:func:`publish_envelope` registers an envelope with the service and publishes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

from prosumer_daemon.errors import InputError
from prosumer_daemon.flex.envelope import Envelope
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
            result = service.handle(inc.raw, now)
        except InputError as err:
            reason = str(err)[:2000]
            _reject(channel, inc, reason)
            actions.append(Action("reject", inc.source, detail=reason))
            continue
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
    actions += _publish_all(channel, service.drain())
    return actions


def publish_envelope(channel: FlexChannel, service: FlexService, env: Envelope) -> dict:
    """Register ``env`` with the service (requests are checked against it) and publish it."""
    service.publish(env)
    msg = _dump(env.message)
    channel.publish(msg)
    return msg
