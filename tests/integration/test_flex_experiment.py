"""The flexibility experiment through the production envelope phase: ``simulate --dso-random``
sends its requests over the FlexChannel port (``EmulatedDso``) to the cycle's ``FlexStage``; every
request gets an answer, accepted ones become commitments the cycle tracks and the DSO gets their
lifecycle messages, rejections by the envelope are re-checked by a verification solve."""

from __future__ import annotations

import pytest

from prosumer_daemon.app import simulate


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("flex")
    return simulate("nov-2021", ("mpc",), out, days=1, dso_random=6, seed=0)["controllers"][
        "mpc"]["kpis"]


def test_every_request_is_answered_and_accepted_ones_are_tracked(run):
    entries, summary = run["flex"], run["flex_summary"]
    assert summary["requests"] == len(entries) >= 3
    assert all(e["decision"] in ("ACCEPTED", "REJECTED") for e in entries)
    accepted = [e for e in entries if e["decision"] == "ACCEPTED"]
    assert accepted, "the seeded DSO sends requests inside the envelope"
    for e in accepted:
        assert e["state"] in ("SCHEDULED", "STARTED", "SUCCEEDED", "PARTIALLY_SUCCEEDED",
                              "ABORTED")
        assert e["request_to_setpoints_s"] is not None and e["request_to_setpoints_s"] > 0
    finished = [e for e in accepted if e["state"] in ("SUCCEEDED", "PARTIALLY_SUCCEEDED")]
    assert finished and all(e["intervals"] > 0 for e in finished)
    # a finished request's delivery report came back over the channel
    assert all("delivery_summary" in e for e in finished)


def test_rejections_by_the_envelope_are_rechecked(run):
    for e in run["flex"]:
        if e["reason_code"] in ("OUTSIDE_ENVELOPE", "POWER_LIMIT"):
            assert e["verification_feasible"] in (True, False)
        else:
            assert e["verification_feasible"] is None


def test_the_run_without_requests_is_the_reference(run):
    ref = run["without_requests"]
    assert run["flex_emission_cost_kg"] == pytest.approx(run["emission_kg"] - ref["emission_kg"])
