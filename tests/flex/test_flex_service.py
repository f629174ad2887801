"""Request validation order, idempotency, lifecycle and settlement of the FlexService."""

import uuid
from datetime import timedelta

import pytest

from prosumer_daemon.domain.params import FlexParams
from prosumer_daemon.errors import InputError
from prosumer_daemon.flex.messages import FlexRequest
from prosumer_daemon.flex.service import FlexService
from tests.support.factories import FLEX_SITE as SITE
from tests.support.factories import FLEX_T0 as T0
from tests.support.factories import make_envelope, make_service, req, revocation


@pytest.fixture
def svc():
    s = make_service()
    s.publish(make_envelope())
    return s


def code(resp):
    return resp.reason_code.value if resp.reason_code else resp.result


def test_accepts_a_request_inside_the_envelope(svc):
    r = svc.handle(req(), T0)
    assert r.result == "ACCEPTED" and r.reason_code is None
    assert len(r.committed_baseline_kw) == 8 + 4  # window + 1 h rebound
    assert svc.windows()[0][2] == 0.0
    types = [m.type for m in svc.drain()]
    assert types == ["FlexRequestResponse", "FlexActivationStatus"]


@pytest.mark.parametrize("mutate, expected", [
    (dict(site_id="other"), "WRONG_SITE"),
    (dict(envelope_id=str(uuid.uuid4())), "ENVELOPE_UNKNOWN"),
    ("misaligned", "NOT_ALIGNED"),
    ("beyond", "OUTSIDE_HORIZON"),
    ("soon", "LEAD_TIME_TOO_SHORT"),
    (dict(power_kw=25.0), "POWER_LIMIT"),
    ("long", "OUTSIDE_ENVELOPE"),
])
def test_rejections_carry_the_right_reason(svc, mutate, expected):
    if mutate == "misaligned":
        r = req()
        r["window_start"] = (T0 + timedelta(hours=6, minutes=7)).isoformat()
    elif mutate == "beyond":
        r = req(start_h=23.0, hours=2.0)
    elif mutate == "soon":
        r = req(start_h=0.0, hours=1.0)
    elif mutate == "long":
        r = req(start_h=2.0, hours=10.0, power=4.0)  # +3 kW over baseline for 10 h ≫ 6 kWh
    else:
        r = req(**mutate)
    resp = svc.handle(r, T0)
    assert resp.result == "REJECTED" and code(resp) == expected, resp.reason
    assert resp.reason
    if expected in ("OUTSIDE_ENVELOPE", "POWER_LIMIT"):
        assert resp.feasible is not None and resp.feasible.max_duration_steps >= 0
    if expected == "OUTSIDE_ENVELOPE":  # +3 kW fits 2 h (6 kWh / 3 kW), so the DSO can re-ask
        assert resp.feasible.max_duration_h == pytest.approx(2.0)
        assert svc.handle(req(start_h=2.0, hours=2.0, power=4.0), T0).result == "ACCEPTED"


def test_expired_and_missing_envelopes(svc):
    assert code(svc.handle(req(), T0 + timedelta(minutes=31))) == "ENVELOPE_EXPIRED"
    empty = FlexService(SITE, FlexParams())
    assert code(empty.handle(req(), T0)) == "ENVELOPE_UNKNOWN"


def test_idempotency_duplicates_and_revisions(svc):
    rid = uuid.uuid4()
    first = svc.handle(req(rid=rid), T0)
    again = svc.handle(req(rid=rid), T0 + timedelta(minutes=1))
    assert first.result == again.result == "ACCEPTED" and again.message_id == first.message_id
    conflict = svc.handle(req(rid=rid, power=0.5), T0)
    assert code(conflict) == "DUPLICATE_CONFLICT"
    # a new revision replaces the accepted one after the same checks …
    assert svc.handle(req(rid=rid, revision=2, power=0.5), T0).result == "ACCEPTED"
    assert svc.windows()[0][2] == 0.5
    # … a bad revision is rejected and the accepted one is kept
    assert code(svc.handle(req(rid=rid, revision=3, power=50.0), T0)) == "POWER_LIMIT"
    assert svc.windows()[0][2] == 0.5
    # a replay of revision 1 after revision 2 was accepted: superseded, never "ACCEPTED 1 kW"
    replay = svc.handle(req(rid=rid, revision=1), T0)
    assert code(replay) == "SUPERSEDED" and "revision 2 in force" in replay.reason
    assert len(svc.windows()) == 1 and svc.windows()[0][2] == 0.5


def test_overlap_with_an_accepted_request(svc):
    assert svc.handle(req(start_h=6.0, hours=2.0), T0).result == "ACCEPTED"
    r = svc.handle(req(start_h=7.0, hours=2.0), T0)
    assert code(r) == "OVERLAPS_ACTIVE_REQUEST"
    assert svc.handle(req(start_h=8.0, hours=1.0), T0).result == "ACCEPTED"  # adjacent is fine


def test_reverification_can_refuse(svc):
    svc.verify = lambda s, e, p, tol, kind: "room 273 would fall 1.2 K below its band"
    r = svc.handle(req(), T0)
    assert code(r) == "LOCAL_CONSTRAINT" and "273" in r.reason
    assert svc.windows() == []


def test_malformed_messages_are_answered_or_refused(svc):
    bad = req()
    bad["power_kw"] = "lots"
    r = svc.handle(bad, T0)
    assert code(r) == "MALFORMED" and "power_kw" in r.reason
    with pytest.raises(InputError):
        svc.handle(b"{not json", T0)
    with pytest.raises(InputError):
        svc.handle({"type": "FlexEnvelope"}, T0)
    # the malformed id can still be used for a proper request
    good = req(rid=bad["request_id"])
    assert svc.handle(good, T0).result == "ACCEPTED"


def test_lifecycle_and_delivery_report(svc):
    rid = uuid.uuid4()
    svc.handle(req(start_h=1.0, hours=1.0, rid=rid, tolerance_kw=0.3), T0)
    svc.drain()
    start = T0 + timedelta(hours=1)
    measured = [0.1, -0.2, 0.6, 0.0]  # the third quarter hour misses the 0.3 kW tolerance
    for k, m in enumerate(measured):
        t = start + k * timedelta(minutes=15)
        svc.record(t, m, t + timedelta(minutes=15))
    states = [m.status.value for m in svc.drain() if m.type == "FlexActivationStatus"]
    assert states == ["STARTED", "PARTIALLY_SUCCEEDED"]
    for k in range(4):  # rebound hour at the baseline + 0.5 kW
        t = start + timedelta(hours=1) + k * timedelta(minutes=15)
        svc.record(t, 1.5, t + timedelta(minutes=15))
    reports = [m for m in svc.drain() if m.type == "FlexDeliveryReport"]
    assert len(reports) == 1
    rep = reports[0]
    assert [round(x.deficiency_kw, 6) for x in rep.intervals] == [0.0, 0.0, 0.3, 0.0]
    assert rep.summary.requested_kwh == pytest.approx(-1.0)  # 0 kW vs a 1 kW baseline for 1 h
    assert rep.summary.delivered_kwh == pytest.approx(sum(m - 1.0 for m in measured) * 0.25)
    assert rep.summary.rebound_kwh == pytest.approx(0.5)
    assert len(rep.rebound_intervals) == 4


def test_revocation(svc):
    rid = uuid.uuid4()
    svc.handle(req(rid=rid), T0)
    rev = revocation(rid)
    st = svc.handle(rev, T0 + timedelta(minutes=5))
    assert st.status.value == "REVOKED" and svc.windows() == []
    again = svc.handle(rev, T0 + timedelta(minutes=6))  # says what happened, not MALFORMED
    assert again.status.value == "REVOKED" and code(again) == "ALREADY_REVOKED"
    unknown = svc.handle(revocation(uuid.uuid4()), T0)
    assert unknown.result == "REJECTED" and code(unknown) == "UNKNOWN_REQUEST"
    assert FlexRequest  # imported for the message model under test


def test_delivery_report_carries_the_emission_cost_of_the_delivery():
    from dataclasses import replace

    import numpy as np

    env = make_envelope()
    ci = np.linspace(100.0, 300.0, env.n)
    svc = make_service()
    svc.publish(replace(env, ci_g_per_kwh=ci))
    rid = uuid.uuid4()
    svc.handle(req(start_h=1.0, hours=1.0, rid=rid), T0)
    start = T0 + timedelta(hours=1)
    base = np.asarray(svc.commitments[rid].committed_kw)
    rows = len(base)  # window + the rebound that fits the envelope
    for k in range(rows):
        t = start + k * timedelta(minutes=15)
        svc.record(t, 0.0 if k < 4 else 1.5, t + timedelta(minutes=15))
    svc.tick(start + timedelta(hours=1 + FlexParams().rebound_horizon_h))
    (rep,) = [m for m in svc.drain() if m.type == "FlexDeliveryReport"]
    meas = np.array([0.0] * 4 + [1.5] * (rows - 4))
    want = float(np.sum((meas - base) * 0.25 * ci[4:4 + rows]) / 1000.0)
    assert want != 0.0 and rep.summary.emission_delta_kg == pytest.approx(want)


def test_a_shortfall_raises_the_energy_margin_and_a_clean_delivery_keeps_the_prior():
    svc = make_service()
    prior = svc.energy_margin_rel
    assert prior == FlexParams().energy_margin_rel
    svc.publish(make_envelope())
    rid = uuid.uuid4()
    svc.handle(req(start_h=1.0, hours=1.0, rid=rid, tolerance_kw=0.3), T0)
    start = T0 + timedelta(hours=1)
    base = svc.commitments[rid].committed_kw
    for k in range(len(base)):  # asked 0 kW (1 kW below the baseline); held 0.8 kW throughout
        t = start + k * timedelta(minutes=15)
        svc.record(t, 0.8 if k < 4 else float(base[k]), t + timedelta(minutes=15))
    svc.tick(start + timedelta(hours=1 + FlexParams().rebound_horizon_h))
    (rep,) = [m for m in svc.drain() if m.type == "FlexDeliveryReport"]
    share = rep.summary.deficiency_kwh / abs(rep.summary.requested_kwh)
    assert share == pytest.approx((0.8 - 0.3) / 1.0)  # 0.5 kW beyond the tolerance of 1 kW
    assert svc.energy_margin_rel == pytest.approx(min(0.6, share + 0.05))
    clean = make_service()
    clean.learn_margin(rep.model_copy(update={"summary": rep.summary.model_copy(
        update={"deficiency_kwh": 0.0})}))
    assert clean.energy_margin_rel == prior


def test_an_import_limit_is_verified_and_settled_on_the_grid_power():
    """A cap is not a power target: the envelope's power limits do not apply (20 kW is beyond
    them), the verification is asked with the kind, the commitment's baseline is the plan's grid
    power (flexible 1 kW + the forecast load) and the delivery is measured on the grid power."""
    from dataclasses import replace

    import numpy as np

    svc = make_service()
    env = make_envelope(p_max=10.0)
    svc.publish(replace(env, p_fix_kw=np.full(env.n, 0.5)))
    asked = []
    svc.verify = lambda s, e, p, tol, kind: asked.append((p, kind)) or None
    rid = uuid.uuid4()
    r = svc.handle(req(start_h=1.0, hours=1.0, rid=rid, power=20.0, kind="IMPORT_LIMIT",
                       tolerance_kw=0.3), T0)
    assert r.result == "ACCEPTED" and "import at most 20 kW" in r.reason
    assert asked == [(20.0, "IMPORT_LIMIT")]
    assert r.committed_baseline_kw[0] == pytest.approx(1.5)
    assert svc.windows()[0][4] == "IMPORT_LIMIT"
    svc.drain()
    # a cap of 1.2 kW: measured grid import 1.0, 1.4, 1.6 (over cap + tol), 0.2 kW; the flexible
    # sum passed along is far off any target and must not count
    cap_id = uuid.uuid4()
    svc.handle(req(start_h=3.0, hours=1.0, rid=cap_id, power=1.2, kind="IMPORT_LIMIT",
                   tolerance_kw=0.3), T0)
    start = T0 + timedelta(hours=3)
    for k, g in enumerate([1.0, 1.4, 1.6, 0.2]):
        t = start + k * timedelta(minutes=15)
        svc.record(t, -7.0, t + timedelta(minutes=15), p_grid_kw=g)
    states = [m.status.value for m in svc.drain() if m.type == "FlexActivationStatus"
              and m.request_id == cap_id]
    assert states == ["SCHEDULED", "STARTED", "PARTIALLY_SUCCEEDED"]
    svc.tick(start + timedelta(hours=1 + 1.0))
    (rep,) = [m for m in svc.drain() if m.type == "FlexDeliveryReport"
              and m.request_id == cap_id]
    assert [round(x.deficiency_kw, 6) for x in rep.intervals] == [0.0, 0.0, 0.1, 0.0]
    assert [x.measured_kw for x in rep.intervals] == [1.0, 1.4, 1.6, 0.2]
    assert [x.requested_kw for x in rep.intervals] == [1.2] * 4  # the 1.5 kW baseline, capped


def test_a_negative_cap_is_malformed(svc):
    r = svc.handle(req(power=-1.0, kind="EXPORT_LIMIT"), T0)
    assert r.result == "REJECTED" and code(r) == "MALFORMED" and "cap" in r.reason


def test_an_import_and_an_export_cap_may_share_a_window_a_target_may_not(svc):
    imp = svc.handle(req(start_h=1.0, hours=2.0, power=3.0, kind="IMPORT_LIMIT"), T0)
    exp = svc.handle(req(start_h=1.5, hours=2.0, power=1.0, kind="EXPORT_LIMIT"), T0)
    assert imp.result == "ACCEPTED" and exp.result == "ACCEPTED"
    again = svc.handle(req(start_h=2.0, hours=1.0, power=2.0, kind="IMPORT_LIMIT"), T0)
    target = svc.handle(req(start_h=2.0, hours=1.0, power=1.0), T0)
    assert code(again) == "OVERLAPS_ACTIVE_REQUEST" and code(target) == "OVERLAPS_ACTIVE_REQUEST"
