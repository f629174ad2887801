"""The pump between a channel and the FlexService, plus helpers shared by the DSO channel tests
(copied from tests/flex/test_flex_service.py; no shared conftest in tests/adapters)."""

import uuid
from datetime import UTC, datetime, timedelta

import numpy as np

from adapters.dso.pump import publish_envelope, pump
from prosumer_daemon.domain.params import FlexParams
from prosumer_daemon.flex.bands import compute_bands
from prosumer_daemon.flex.envelope import Envelope
from prosumer_daemon.flex.messages import FlexEnvelope
from prosumer_daemon.flex.service import FlexService
from prosumer_daemon.ports import Incoming

T0 = datetime(2021, 11, 20, 14, 30, tzinfo=UTC)
N = 96
SITE = "ch-umar"


def make_envelope(t0=T0, p_min=-10.0, p_max=10.0, flex_kwh=6.0) -> Envelope:
    """Baseline 1 kW; the bounds allow ±flex_kwh around the baseline's cumulative energy."""
    dt = np.full(N, 0.25)
    base = np.concatenate([[0.0], np.cumsum(np.ones(N) * dt)])
    ramp = np.minimum(np.arange(N + 1) * 0.25 * 20.0, flex_kwh)
    upper, lower = base + ramp, base - ramp
    pmin, pmax = np.full(N, p_min), np.full(N, p_max)
    bands = compute_bands(upper, lower, base, pmin, pmax, dt)
    msg = FlexEnvelope(
        sent_at=t0, site_id=SITE, envelope_id=uuid.uuid4(), sequence=1, valid_from=t0,
        valid_until=t0 + timedelta(minutes=30), resolution=timedelta(minutes=15),
        steps=[{"start": t0 + k * timedelta(minutes=15), "dt_h": 0.25} for k in range(N)],
        baseline_kw=[1.0] * N, energy_bounds={"upper_kwh": list(upper), "lower_kwh": list(lower)},
        power_limits_kw={"min": list(pmin), "max": list(pmax)},
        bands=[[tuple(b) for b in row] for row in bands.bands])
    return Envelope(message=msg, bands=bands, t0_utc=t0, baseline_kw=np.ones(N), p_min_kw=pmin,
                    p_max_kw=pmax, upper_kwh=upper, lower_kwh=lower, baseline_cum_kwh=base)


def req(start_h=6.5, hours=2.0, power=0.0, rid=None, revision=1, **kw) -> dict:
    start = T0 + timedelta(hours=start_h)
    d = {"type": "FlexRequest", "schema_version": "1.0", "sent_at": T0.isoformat(),
         "site_id": SITE, "request_id": str(rid or uuid.uuid4()), "revision": revision,
         "window_start": start.isoformat(), "window_end": (start + timedelta(hours=hours))
         .isoformat(), "power_kw": power}
    d.update(kw)
    return d


def revocation(rid, revision=1, reason="congestion gone") -> dict:
    return {"type": "FlexRequestRevocation", "schema_version": "1.0", "sent_at": T0.isoformat(),
            "site_id": SITE, "request_id": str(rid), "revision": revision, "reason": reason}


def make_service() -> FlexService:
    return FlexService(SITE, FlexParams(min_lead_time_min=15, tolerance_kw=0.5,
                                        rebound_horizon_h=1.0))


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
