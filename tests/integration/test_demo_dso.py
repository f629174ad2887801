"""A DSO request through the demo daemon's file channel, end to end: accepted, tracked, metered
from the historian's grid meter and settled — across two daemon restarts (one before the window,
one inside it), so what was accepted must survive in the flex state file."""

from __future__ import annotations

import asyncio
import json
import uuid
from datetime import datetime, timedelta

import pytest

from prosumer_daemon import app as root
from prosumer_daemon.simulation.dso_emulator import Planned
from prosumer_daemon.simulation.dso_folder import FileDso

pytestmark = pytest.mark.slow  # the demo daemon, restarted twice, against the simulated servers

STEPS = 4  # a one-hour window
LEAD = timedelta(hours=2)


def _request(dso: FileDso, t0: datetime, rid: str) -> Planned:
    """Hold the middle of the latest envelope's 4-step band, two hours from ``t0``."""
    env = dso.latest_envelope()
    start = datetime.fromisoformat(env["valid_from"].replace("Z", "+00:00"))
    i = int((t0 + LEAD - start) / timedelta(minutes=15))
    while len(env["bands"][i]) < STEPS:
        i += 1
    lo, hi = env["bands"][i][STEPS - 1]
    w0 = start + i * timedelta(minutes=15)
    return Planned({"type": "FlexRequest", "schema_version": "1.0", "sent_at": t0.isoformat(),
                    "site_id": env["site_id"], "request_id": rid, "revision": 1,
                    "envelope_id": env["envelope_id"], "window_start": w0.isoformat(),
                    "window_end": (w0 + STEPS * timedelta(minutes=15)).isoformat(),
                    "power_kw": round((lo + hi) / 2, 3)}, "ACCEPTED")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-dso")
    dso = FileDso(out / "dso")
    rid = str(uuid.UUID(int=7))
    sent: dict = {}

    def send(t0):
        sent["planned"] = _request(dso, t0, rid)
        dso.send(sent["planned"])
        # a second restart inside the window, at its second quarter hour
        ws = datetime.fromisoformat(sent["planned"].message["window_start"])
        k = 2 + int((ws + timedelta(minutes=15) - t0) / timedelta(minutes=15))
        faults.setdefault(k, []).append("restart_daemon")
        sent["restart_inside"] = k

    def resend(t0):  # the DSO repeats itself after the restart
        dso.send(sent["planned"])

    faults = {2: [send], 4: ["restart_daemon"], 5: [resend]}
    lines: list[str] = []
    doc_holder: dict = {}

    async def go():
        doc_holder["doc"] = await root.run_demo(out, cycles=32, history_days=1,
                                                echo=lines.append, faults=faults)

    asyncio.run(go())
    dso.step(datetime.fromisoformat(sent["planned"].message["window_end"]))
    msgs = [json.loads(p.read_text()) for p in sorted((out / "dso/outbox").glob("*.json"))
            if not p.name.startswith("envelope-")]
    log = [json.loads(x) for x in (out / "daemon.log.jsonl").read_text().splitlines()
           if x.startswith("{")]
    return rid, sent, msgs, log, doc_holder["doc"], dso


def test_accepted_once_and_the_repeat_after_a_restart_gets_the_same_answer(run):
    rid, _, msgs, *_ = run
    answers = [m for m in msgs if m["type"] == "FlexRequestResponse" and m["request_id"] == rid]
    assert [a["result"] for a in answers] == ["ACCEPTED", "ACCEPTED"], answers
    assert answers[0]["committed_baseline_kw"] == answers[1]["committed_baseline_kw"]


def test_the_commitment_survives_both_restarts(run):
    _, sent, _, log, doc, _ = run
    restored = [e for e in log if e.get("event") == "flex_state_restored"]
    assert len(restored) == 2 and all(e["commitments"] == 1 for e in restored)
    assert [e["windows"] for e in restored] == [1, 1]  # scheduled, then started
    assert sent["restart_inside"] > 4
    assert doc["kpis"]["fallbacks"] == {"mpc": 32}


def test_started_settled_and_metered_from_the_grid_meter(run):
    rid, sent, msgs, *_ = run
    statuses = [m["status"] for m in msgs
                if m["type"] == "FlexActivationStatus" and m["request_id"] == rid]
    assert statuses[:2] == ["SCHEDULED", "STARTED"]
    assert statuses[-1] in ("SUCCEEDED", "PARTIALLY_SUCCEEDED"), statuses
    reports = [m for m in msgs if m["type"] == "FlexDeliveryReport" and m["request_id"] == rid]
    assert len(reports) == 1
    rep = reports[0]
    assert len(rep["intervals"]) == STEPS and len(rep["rebound_intervals"]) == 12
    assert {x["quality"] for x in rep["intervals"] + rep["rebound_intervals"]} == {"DIRECT_READ"}
    p = sent["planned"].message["power_kw"]
    held = [x for x in rep["intervals"] if abs(x["measured_kw"] - p) <= 0.5 + 1e-6]
    assert len(held) >= STEPS - 1, rep["intervals"]  # tracked through the in-window restart
