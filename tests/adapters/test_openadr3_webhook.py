"""Webhooks: with ``callback`` the VEN keeps one subscription to its program's events, and a
notification from the VTN makes the worker poll at once (polling every hour here, so only the
notification can bring the event in). Waits are liveness bounds, never performance checks."""

from __future__ import annotations

import json
import time
from datetime import timedelta

import httpx
import pytest

from adapters.dso.openadr3.channel import CallbackSettings
from adapters.dso.openadr3.vtn_double import limit_event
from adapters.sim.proxy import free_port
from tests.support.factories import FLEX_T0
from tests.support.openadr3 import start_vtn


def _until(cond, what: str, timeout_s: float = 30.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = cond()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"not within {timeout_s} s: {what}")


@pytest.fixture
def vtn():
    v = start_vtn()
    yield v
    v.bl.close()
    v.server.stop()


def test_a_notification_brings_the_event_in_and_the_subscription_is_kept_once(vtn, tmp_path):
    port = free_port()
    cb = CallbackSettings("127.0.0.1", port, f"http://127.0.0.1:{port}/openadr3/notify")
    ch = vtn.channel(tmp_path, callback=cb, start=True)
    try:
        _until(lambda: ch.polls == 1, "the first poll")
        [sub] = vtn.double.objects("subscriptions")
        assert sub["programID"] == vtn.program["id"] and sub["clientName"] == "building-1"
        assert sub["objectOperations"][0]["callbackUrl"] == cb.url
        # a notification without the subscription's token is refused and changes nothing
        r = httpx.post(cb.url, json={"objectType": "EVENT", "operation": "CREATE",
                                     "object": {}}, headers={"Authorization": "Bearer nope"})
        assert r.status_code == 401
        ev = vtn.bl.create_event(limit_event(vtn.program["id"], FLEX_T0 + timedelta(hours=2),
                                             4, 5.0))
        got = _until(ch.receive, "the notified event")
        assert [json.loads(i.raw)["kind"] for i in got] == ["IMPORT_LIMIT"]
        assert got[0].meta["openadr3"]["event_id"] == ev["id"]
        assert ch.polls == 2  # the notification's poll, not the hourly one
    finally:
        ch.close(0)
    ch = vtn.channel(tmp_path / "again", callback=cb, start=False)  # a restart
    try:
        assert ch.run_once()
        subs = vtn.double.objects("subscriptions")
        assert len(subs) == 1 and subs[0]["objectOperations"][0]["bearerToken"] != \
            sub["objectOperations"][0]["bearerToken"]  # the new process's token
    finally:
        ch.close(0)
    assert vtn.ven_violations() == []


@pytest.mark.parametrize(("status", "again"), [(501, False), (403, False), (503, True)])
def test_a_refused_or_failing_subscription_never_stops_polling(vtn, tmp_path, status, again):
    port = free_port()
    cb = CallbackSettings("127.0.0.1", port, f"http://127.0.0.1:{port}/openadr3/notify")
    vtn.double.fail_on["POST /subscriptions"] = status
    ev = vtn.bl.create_event(limit_event(vtn.program["id"], FLEX_T0 + timedelta(hours=2), 4,
                                         5.0))
    ch = vtn.channel(tmp_path, callback=cb, start=False)
    try:
        assert ch.run_once(), ch.status()
        assert [i.meta["openadr3"]["event_id"] for i in ch.receive()] == [ev["id"]]
        del vtn.double.fail_on["POST /subscriptions"]
        assert ch.run_once(poll=True)
        # refused for good: polling only; down for a while: subscribed at a later pass
        assert len(vtn.double.objects("subscriptions")) == (1 if again else 0)
    finally:
        ch.close(0)
    assert vtn.ven_violations() == []
