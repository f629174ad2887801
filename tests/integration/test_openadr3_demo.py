"""The demo daemon as an OpenADR 3 VEN of the VTN test double, end to end in simulated time: an
import-capacity-limit event is acknowledged, the measured grid import (the twin's
``p_gtb_kw``) stays within the limit plus the tolerance in every interval, and the delivery is
reported as READING per interval; an impossible power target is rejected with a reason; every
cycle posts an envelope report; the VTN saw no request that breaks the specification."""

from __future__ import annotations

import asyncio
from datetime import timedelta

import pandas as pd
import pytest
from typer.testing import CliRunner

from adapters.dso.openadr3.vtn_double import envelope_event, limit_event
from prosumer_daemon import app as root
from prosumer_daemon.app.demo import DEMO_PROGRAM
from prosumer_daemon.cli import app as cli
from prosumer_daemon.simulation.scenario_config import load_scenario
from tests.support.openadr3 import VEN_ID, VEN_SECRET, start_vtn

pytestmark = pytest.mark.slow  # ≈ 50 demo cycles against the simulated servers and the VTN

Q = timedelta(minutes=15)
CYCLES = 50
LIMIT_KW = 1.5
TOLERANCE_KW = 0.5  # the scenario site's flex.tolerance_kw


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-openadr3")
    vtn = start_vtn(token_ttl_s=30)  # short tokens: renewed during the run
    try:
        prog = vtn.bl.create_program(DEMO_PROGRAM)
        vtn.bl.create_event(envelope_event(prog["id"]))
        t0 = load_scenario("nov-2021").start_utc
        w0 = t0 + timedelta(hours=8)  # 08:00–09:00 local: the plan imports here unasked
        limit = vtn.bl.create_event(limit_event(prog["id"], w0, 4, LIMIT_KW))
        bad = vtn.bl.create_event(limit_event(prog["id"], t0 + timedelta(hours=6), 4, 60.0,
                                              payload_type="X_FLEX_POWER_TARGET"))
        secret = out / "ven-secret"
        secret.write_text(VEN_SECRET + "\n")
        oadr = {"vtn_url": vtn.url, "client_id": VEN_ID, "secret_file": secret,
                "ven_name": "building-1", "resource_name": "building-1-grid", "poll_s": 1.0}
        lines: list[str] = []
        doc = asyncio.run(root.run_demo(out, cycles=CYCLES, history_days=1,
                                        echo=lines.append, openadr3=oadr))
        during = {"unauthorized": list(vtn.double.unauthorized),  # the BL idles meanwhile
                  "tokens": len(vtn.double.issued) - 1}  # the BL's first one aside
        reports = vtn.bl.reports()
        yield {"out": out, "doc": doc, "reports": reports, "limit": limit, "bad": bad,
               "w0": w0, "violations": vtn.ven_violations(), **during}
    finally:
        vtn.bl.close()
        vtn.server.stop()


def _of(reports, event_id: str, kind: str) -> list[dict]:
    return [r for r in reports if r["eventID"] == event_id and r["reportName"].startswith(
        kind + ":")]


def _v(iv: dict, kind: str):
    return next((p["values"] for p in iv["payloads"] if p["type"] == kind), None)


def test_the_limit_is_acknowledged_and_the_target_rejected_with_a_reason(run):
    [ack] = _of(run["reports"], run["limit"]["id"], "ack")
    ivs = ack["resources"][0]["intervals"]
    assert len(ivs) == 4 and {_v(iv, "X_FLEX_ACK")[0] for iv in ivs} == {"ACCEPTED"}
    [rej] = _of(run["reports"], run["bad"]["id"], "ack")
    iv = rej["resources"][0]["intervals"][0]
    assert _v(iv, "X_FLEX_ACK") == ["REJECTED"] and _v(iv, "X_FLEX_REASON_CODE")
    assert _v(iv, "X_FLEX_REASON")[0]


def test_the_measured_import_respects_the_limit_in_every_interval(run):
    ts = pd.read_csv(run["out"] / "timeseries.csv", parse_dates=["start_utc"])
    ts = ts.set_index("start_utc")
    window = [pd.Timestamp(run["w0"] + k * Q) for k in range(4)]
    imports = [float(ts.loc[t, "p_gtb_kw"]) for t in window]
    assert all(p <= LIMIT_KW + TOLERANCE_KW + 1e-6 for p in imports), imports


def test_the_delivery_is_reported_per_interval_as_reading(run):
    [rep] = _of(run["reports"], run["limit"]["id"], "delivery")
    ivs = rep["resources"][0]["intervals"]
    assert [iv["id"] for iv in ivs] == [iv["id"] for iv in run["limit"]["intervals"]]
    assert {_v(iv, "DATA_QUALITY")[0] for iv in ivs} == {"OK"}
    ts = pd.read_csv(run["out"] / "timeseries.csv", parse_dates=["start_utc"])
    ts = ts.set_index("start_utc")
    measured = ts["p_gtb_kw"] + ts["p_btg_kw"]  # the twin's grid power, import > 0, export < 0
    for iv in ivs:
        t = pd.Timestamp(iv["intervalPeriod"]["start"])
        assert _v(iv, "READING")[0] == pytest.approx(float(measured.loc[t]), abs=0.01), t
    statuses = [_v(r["resources"][0]["intervals"][0], "X_FLEX_STATUS")[0]
                for r in _of(run["reports"], run["limit"]["id"], "status")]
    assert statuses[:2] == ["SCHEDULED", "STARTED"] and statuses[-1] in (
        "SUCCEEDED", "PARTIALLY_SUCCEEDED")


def test_short_tokens_are_renewed_before_the_vtn_refuses_them(run):
    assert run["tokens"] >= 2 and run["unauthorized"] == []  # 30-s tokens, renewed


def test_an_envelope_report_every_cycle_and_no_violation(run):
    envs = [r for r in run["reports"] if r["reportName"].startswith("envelope:")]
    assert len(envs) == CYCLES == run["doc"]["kpis"]["cycles"]
    assert run["doc"]["kpis"]["openadr3"]["reports_sent"]["envelope"] == CYCLES
    assert run["violations"] == []


def test_the_demo_takes_the_three_openadr3_options_together(tmp_path):
    res = CliRunner().invoke(cli, ["demo", "--cycles", "1", "--out", str(tmp_path),
                                   "--openadr3-vtn", "http://127.0.0.1:1"])
    assert res.exit_code == 2 and "go together" in res.output
    res = CliRunner().invoke(cli, ["demo", "--cycles", "1", "--out", str(tmp_path),
                                   "--openadr3-vtn", "http://127.0.0.1:1",
                                   "--openadr3-client-id", "x", "--openadr3-secret-file",
                                   str(tmp_path / "missing")])
    assert res.exit_code == 2 and "client_secret_file" in res.output
