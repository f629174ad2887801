"""The pump between a channel and the FlexService (helpers: ``tests/support/factories.py``)."""

import uuid
from datetime import timedelta

from prosumer_daemon.flex.pump import publish_envelope, pump
from prosumer_daemon.ports import Incoming
from tests.support.factories import FLEX_T0 as T0
from tests.support.factories import make_envelope, make_service, req


class ListChannel:
    """A FlexChannel without ``reject``: the pump must reply a MALFORMED body instead."""

    def __init__(self, raws):
        self.items = [Incoming(f"mem:{k}", r, T0) for k, r in enumerate(raws)]
        self.published, self.replies = [], []

    def receive(self):
        items, self.items = self.items, []
        return items

    def publish(self, message):
        self.published.append(message)

    def reply(self, incoming, message):
        self.replies.append((incoming.source, message))


def test_pump_answers_rejects_and_publishes_lifecycle_updates():
    import json

    svc = make_service()
    ch = ListChannel([])
    publish_envelope(ch, svc, make_envelope())
    assert ch.published[0]["type"] == "FlexEnvelope"
    rid = uuid.uuid4()
    ch.items = ListChannel([json.dumps(req(start_h=1.0, hours=1.0, rid=rid)).encode(),
                            b"{not json", json.dumps(req(rid=rid, power=0.5)).encode()]).items
    actions = pump(ch, svc, T0)
    kinds = [(a.kind, a.message_type, a.detail) for a in actions]
    assert kinds[:2] == [("reply", "FlexRequestResponse", "ACCEPTED"),
                         ("reply", "FlexActivationStatus", "SCHEDULED")]
    assert ch.replies[2][1]["reason_code"] == "MALFORMED" and "JSON" in ch.replies[2][1]["reason"]
    assert ch.replies[3][1]["reason_code"] == "DUPLICATE_CONFLICT"  # not queued by the service
    assert svc.windows()[0][3] == str(rid)  # the accepted one survives the bad messages
    # lifecycle updates produced between pumps go out via publish
    svc.tick(T0 + timedelta(hours=1))
    out = pump(ch, svc, T0 + timedelta(hours=1))
    assert [(a.kind, a.detail) for a in out] == [("publish", "STARTED")]
    assert ch.published[-1]["status"] == "STARTED"
