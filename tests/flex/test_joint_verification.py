"""Requests are verified one at a time, in arrival order, against everything accepted so far —
earlier requests of the same batch included. Two adjacent requests near the top of the band
that the building cannot both deliver (the issue had +14.6 kW, the band edge before the envelope
kept power margins back): before, sent in one batch, both were ACCEPTED."""

from __future__ import annotations

import json
import uuid
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from prosumer_daemon.app import load_site
from prosumer_daemon.flex.bands import duration_steps
from prosumer_daemon.flex.messages import FlexRequest
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.ports import Incoming
from prosumer_daemon.runtime.envelope_stage import FlexStage
from prosumer_daemon.simulation.scenario import default_state, reference_forecasts

ROOT = Path(__file__).resolve().parents[2]
T0 = datetime(2021, 11, 20, 14, 30, tzinfo=UTC)
I_START = 8  # the first window starts two hours after T0
Q = timedelta(minutes=15)


class Channel:
    """A FlexChannel whose inbox holds one batch."""

    def __init__(self):
        self.inbox: list[Incoming] = []
        self.replies: list[dict] = []
        self.published: list[dict] = []

    def receive(self):
        batch, self.inbox = self.inbox, []
        return batch

    def publish(self, message):
        self.published.append(message)

    def reply(self, incoming, message):
        self.replies.append(message)


@pytest.fixture(scope="module")
def setup():
    site = load_site(ROOT / "config/site.example.yaml")
    # no battery reserve: the band's top is then the 14.7 kW
    site = replace(site, flex=replace(site.flex, battery_reserve_kw=0.0))
    fc = reference_forecasts(site, T0)
    state = default_state(site, fc)
    return site, fc, state


def _stage(site, fc, state, channel=None):
    mpc = MpcController(site)
    stage = FlexStage(site, mpc, channel, site_id="s")
    plan = mpc.make_step(state, fc)
    return stage, plan


def _power(env) -> float:
    """0.1 kW below the band's top at the first window's start."""
    return round(float(env.p_max_kw[I_START]) - 0.1, 3)


def _pair(env):
    """Two adjacent windows, each as long as the envelope allows ``_power`` from its start on
    its own: together they need more energy than the building can take."""
    i, p = I_START, _power(env)
    f = duration_steps(env.bands, i, p)
    g = duration_steps(env.bands, i + f, p)
    assert f >= 4 and g >= 2, (f, g)
    s1 = env.t0_utc + i * Q
    return (s1, s1 + f * Q), (s1 + f * Q, s1 + (f + g) * Q)


def _msg(env, window) -> dict:
    return {"type": "FlexRequest", "schema_version": "1.0", "sent_at": T0.isoformat(),
            "site_id": "s", "request_id": str(uuid.uuid4()), "revision": 1,
            "envelope_id": str(env.id), "window_start": window[0].isoformat(),
            "window_end": window[1].isoformat(), "power_kw": _power(env)}


def test_same_batch_pair_accepts_at_most_one_and_the_plan_holds_it(setup):
    site, fc, state = setup
    channel = Channel()
    stage, plan = _stage(site, fc, state, channel)
    stage(state, fc, plan, T0, publish=False)  # the envelope the DSO saw
    env = stage.agent.service.latest
    a, b = _pair(env)
    for w in (a, b):
        channel.inbox.append(Incoming("inbox/x.json", json.dumps(_msg(env, w)).encode(), T0))
    out, _ = stage(state, fc, plan, T0, publish=True)
    answers = [r for r in channel.replies if r["type"] == "FlexRequestResponse"]
    assert len(answers) == 2
    assert [r["result"] for r in answers].count("ACCEPTED") <= 1
    assert answers[0]["result"] == "ACCEPTED"  # arrival order: the first one wins
    assert answers[1]["reason_code"] == "LOCAL_CONSTRAINT"
    # the plan executed this cycle is the one that holds the accepted request
    starts = np.array(out.starts_utc)
    inside = (starts >= a[0]) & (starts < a[1])
    assert inside.any()
    assert np.all(np.abs(out.p_flex_kw[inside] - _power(env)) <= 0.5 + 1e-6)


def test_one_after_the_other_gets_the_same_answers(setup):
    site, fc, state = setup
    stage, plan = _stage(site, fc, state)
    env = stage.agent.publish_envelope(state, fc, plan)
    a, b = _pair(env)
    first = stage.agent.service.request(FlexRequest.model_validate(_msg(env, a)), T0)
    stage.agent.sync_windows()
    second = stage.agent.service.request(FlexRequest.model_validate(_msg(env, b)), T0)
    assert first.result == "ACCEPTED" and second.result == "REJECTED"
    assert second.reason_code == "LOCAL_CONSTRAINT"
