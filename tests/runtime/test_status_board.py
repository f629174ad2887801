"""The operator's view (``runtime.status.StatusBoard``) fed by real cycles over the in-memory
fakes, its ``/metrics`` families (``app.metrics``, parsed by ``prometheus_client.parser``), the
grid metering, the site-config and DSO views, and the daemon YAML's ``status_page`` section."""

from __future__ import annotations

import asyncio
import threading
import uuid
from datetime import timedelta
from types import SimpleNamespace

import pytest
import yaml
from prometheus_client.parser import text_string_to_metric_families

from prosumer_daemon.app.metrics import registry_for, render
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.runtime.cycle_model import LEASE_POINTS
from prosumer_daemon.runtime.daemon_config import load_daemon_config
from prosumer_daemon.runtime.health import status_document
from prosumer_daemon.runtime.status import StatusBoard
from tests.support import cycle as cycle_kit
from tests.support.cycle import STEP, T0, make, run

site = cycle_kit.site  # the module-scoped fixture, reused


def families(board: StatusBoard) -> dict:
    return {f.name: f for f in text_string_to_metric_families(
        render(registry_for(board)).decode())}


def value(fams, name, **labels) -> float:
    fam = fams[name]
    hits = [s.value for s in fam.samples if s.name in (name, name + "_total")
            and all(s.labels.get(k) == v for k, v in labels.items())]
    assert len(hits) == 1, (name, labels, fam.samples)
    return hits[0]


def feed(board, cycle, res):
    doc = status_document(last_cycle_utc=res.t0_utc, fallback_level=res.level, sources={
        "historian": True, **{f"device:{r.device.name}": r.device.name not in res.device_errors
                              for r in cycle.routes}, "audit": bool(res.audit_ok)},
        extra={"cycle_id": res.cycle_id})
    board.record(res, status_doc=doc, tracked=cycle.problems, known=("forecasts",),
                 last_plan=cycle.last_plan)


def test_board_and_metrics_follow_cycles_through_degraded_and_release(site):
    cycle, hist, plc, inv, _, ctl = make(site)
    board = StatusBoard("t", list(site.room_names), timezone=site.timezone)
    assert families(board)["prosumer_cycles"].samples[0].value == 0  # a scrape before any cycle
    results = [run(cycle, T0)]
    feed(board, cycle, results[-1])
    hist.problems["t_room_c.273"] = "stale: last sample 45 min old"
    plc.mismatch = {"p_sh_kw"}  # read back differs: refused, no lease, release
    results.append(run(cycle, T0 + STEP))
    feed(board, cycle, results[-1])
    inv.up, ctl.fail = False, True  # the solver fails too: the earlier plan stays in force
    results.append(run(cycle, T0 + 2 * STEP))
    feed(board, cycle, results[-1])
    assert [r.level for r in results] == ["mpc", "release", "release"]
    assert set(results[1].refused) == {"plc.*"}, results[1].refused

    snap = board.snapshot()
    assert snap["fallback_level"] == "release" and snap["rooms"] == list(site.room_names)
    assert [c["cycle_id"] for c in snap["cycles"]] == [r.cycle_id for r in reversed(results)]
    assert snap["cycles"][0]["device_errors"].keys() == {"inv"}
    assert set(snap["cycles"][0]["timings_s"]) >= {"read", "solve", "write", "total"}
    sig = {s["name"]: s for s in snap["signals"]}
    assert set(sig) == {*(f"t_room_c.{r}" for r in site.room_names), "t_dhw_c", "soc_bat_pct",
                        "soc_ev_pct", "ev_connected"}
    assert not sig["t_room_c.273"]["ok"] and "stale" in sig["t_room_c.273"]["detail"]
    assert all(s["ok"] for n, s in sig.items() if n != "t_room_c.273")
    src = {s["name"]: s for s in snap["sources"]}
    assert not src["device:inv"]["ok"] and src["device:plc"]["ok"] and src["forecasts"]["ok"]
    assert [s["name"] for s in snap["sources"][:2]] == ["device:inv", "write:plc"]  # failed
    assert all(s["ok"] for s in snap["sources"][2:])  # first
    plan = snap["plan"]  # the release cycle keeps showing the plan in force
    assert plan["t0_utc"] == "2021-11-15T12:15:00Z" and plan["current"] is False
    n = len(plan["dt_h"])
    assert len(plan["boundaries_utc"]) == n + 1 and len(plan["ci_g_per_kwh"]) == n
    assert set(plan["rooms"]) == set(site.room_names)
    assert len(plan["rooms"]["272"]["t_room_c"]) == len(plan["rooms"]["272"]["lo_c"]) == n + 1

    written = sum(1 for r in results for st in r.written.values() for p, s in st.items()
                  if s.ok and p not in (*LEASE_POINTS, "supervisor_enable"))
    refused = sum(len(r.refused) for r in results)
    fams = families(board)
    assert value(fams, "prosumer_cycles", level="mpc") == 1
    assert value(fams, "prosumer_cycles", level="release") == 2
    assert value(fams, "prosumer_fallback_level") == 3
    assert value(fams, "prosumer_fallback_level_info", level="release") == 1
    assert value(fams, "prosumer_fallback_level_info", level="mpc") == 0
    assert value(fams, "prosumer_signal_ok", signal="t_room_c.273") == 0
    assert value(fams, "prosumer_signal_ok", signal="t_dhw_c") == 1
    assert value(fams, "prosumer_degraded_signals") == 1
    assert value(fams, "prosumer_source_ok", source="device:inv") == 0
    assert value(fams, "prosumer_source_ok", source="write:plc") == 0  # not written since
    assert value(fams, "prosumer_degraded_sources") == 2
    assert value(fams, "prosumer_setpoints_written") == written > 0
    assert value(fams, "prosumer_setpoints_refused") == refused > 0
    assert snap["cycles"][1]["setpoints_refused"] == len(results[1].refused)
    assert value(fams, "prosumer_solve_status", status="rule_based") == 2
    assert value(fams, "prosumer_last_cycle_timestamp_seconds") == (T0 + 2 * STEP).timestamp()
    cyc = fams["prosumer_cycle_duration_seconds"]
    assert cyc.type == "histogram"
    assert [s.value for s in cyc.samples if s.name.endswith("_count")] == [3]
    inf = [s.value for s in cyc.samples if s.labels.get("le") == "+Inf"]
    assert inf == [3]
    ph = {s.labels["phase"]: s.value for s in fams["prosumer_phase_duration_seconds"].samples
          if s.name.endswith("_count")}
    assert ph == dict.fromkeys(("read", "estimate", "forecast", "solve", "envelope", "guard",
                                "write", "record"), 3)
    assert value(fams, "prosumer_info", version=snap["version"], site_id="t") == 1


def test_two_daemons_keep_their_own_registries(site):
    a, b = (StatusBoard(s, list(site.room_names)) for s in ("a", "b"))
    cycle, *_ = make(site)
    feed(a, cycle, run(cycle, T0))
    assert value(families(a), "prosumer_cycles", level="mpc") == 1
    assert value(families(b), "prosumer_cycles", level="mpc") == 0


class MeterHistorian:
    def __init__(self, rows):
        self.rows, self.calls = rows, []

    def history(self, signal, start, end):
        self.calls.append((signal, start, end))
        if isinstance(self.rows, Exception):
            raise self.rows
        return self.rows


def test_meter_counts_import_export_and_emission_of_the_last_quarter_hour(site):
    cycle, *_ = make(site)
    board = StatusBoard("t", list(site.room_names))
    first = run(cycle, T0)
    feed(board, cycle, first)  # plans the quarter hour [T0, T0 + 15 min) at this intensity
    ci = float(first.forecasts.ci_g_per_kwh[0])
    hist = MeterHistorian([(T0, 2.0), (T0 + timedelta(minutes=5), 4.0),
                           (T0 + timedelta(minutes=10), -1.0)])
    asyncio.run(board.meter(hist, T0 + STEP))
    assert hist.calls == [("p_grid_kw", T0, T0 + STEP)]
    assert board.import_kwh == pytest.approx(6.0 / 3 * 0.25)
    assert board.export_kwh == pytest.approx(1.0 / 3 * 0.25)
    assert board.emission_kg == pytest.approx(0.5 * ci / 1000)
    asyncio.run(board.meter(hist, T0 + 3 * STEP))  # a quarter hour nobody planned: no ci
    assert board.import_kwh == pytest.approx(1.0)
    assert board.emission_kg == pytest.approx(0.5 * ci / 1000)
    for rows in ([], OSError("database is locked"), [(T0, float("nan"))]):
        asyncio.run(board.meter(MeterHistorian(rows), T0 + 4 * STEP))
    assert board.meter_intervals == {"ok": 2, "missing": 3}
    fams = families(board)
    assert value(fams, "prosumer_grid_import_kwh") == pytest.approx(1.0)
    assert value(fams, "prosumer_meter_intervals", result="missing") == 3


def test_meter_never_waits_on_a_hung_historian_twice(site, monkeypatch):
    import prosumer_daemon.runtime.status as status

    monkeypatch.setattr(status, "METER_DEADLINE_S", 0.05)
    gate = threading.Event()

    class Hung:
        calls = 0

        def history(self, *a):
            Hung.calls += 1
            gate.wait(5)
            return [(T0, 1.0)]

    board = StatusBoard("t", [])

    async def go():
        await board.meter(Hung(), T0)
        await board.meter(Hung(), T0 + STEP)  # the first read still hangs: not a second one
        gate.set()

    asyncio.run(go())
    assert Hung.calls == 1 and board.meter_intervals == {"missing": 2}


def test_site_config_view_keeps_the_last_rejected_edit(site):
    cycle, *_ = make(site)
    board = StatusBoard("t", [], config_path="/etc/site.yaml", config_version="aaaaaaaaaaaa")
    res = run(cycle, T0)

    def with_config(version, rejected=None, warnings=()):
        board.record(res, status_doc={"sources": {}, "site_config": {
            "path": "/etc/site.yaml", "version": version, "warnings": list(warnings),
            "rejected": rejected}})
        return board.snapshot()["config"]

    c = with_config("aaaaaaaaaaaa")
    assert c["version"] == "aaaaaaaaaaaa" and c["reloads"] == 0 and c["last_rejected"] is None
    rej = {"version": "bbbbbbbbbbbb", "at_utc": "2021-11-15T12:05:00Z",
           "problems": ["rooms[0].band.default (line 12): above 30 °C (got [72, 74])"]}
    c = with_config("aaaaaaaaaaaa", rej)
    assert c["rejected_now"] and c["last_rejected"]["reason"].startswith("rooms[0].band")
    c = with_config("cccccccccccc", None, ["tank band is narrow"])
    assert c["version"] == "cccccccccccc" and c["reloads"] == 1 and not c["rejected_now"]
    assert c["last_rejected"]["version"] == "bbbbbbbbbbbb"  # kept after the fix
    assert c["warnings"] == ["tank band is narrow"]
    fams = families(board)
    assert value(fams, "prosumer_config_rejected") == 0
    assert value(fams, "prosumer_config_reloads") == 1


def test_the_page_data_says_which_forecast_inputs_are_degraded(site):
    cycle, *_ = make(site)
    board = StatusBoard("t", [])
    res = run(cycle, T0)
    board.record(res, status_doc={"sources": {}})
    snap = board.snapshot()
    assert snap["degraded_inputs"] == {} and snap["plan_level"] is None
    board.record(res, status_doc={"sources": {}, "plan_level": "mpc (degraded inputs: weather)",
                                  "degraded_inputs": {"weather": "climatology of 7 d"}})
    snap = board.snapshot()
    assert snap["plan_level"] == "mpc (degraded inputs: weather)"
    assert snap["degraded_inputs"] == {"weather": "climatology of 7 d"}


def _commitment(start, hours, power, state):
    rid = uuid.uuid4()
    return SimpleNamespace(key=rid, start=start, end=start + timedelta(hours=hours),
                           tolerance_kw=0.5, state=state,
                           request=SimpleNamespace(revision=1, power_kw=power))


def test_dso_view_names_the_next_window_in_force(site):
    cycle, *_ = make(site)
    res = run(cycle, T0)
    done = _commitment(T0 - timedelta(hours=3), 1, 2.0, "SUCCEEDED")
    later = _commitment(T0 + timedelta(hours=5), 1, -1.0, "SCHEDULED")
    soon = _commitment(T0 + timedelta(hours=2), 0.5, 3.0, "SCHEDULED")
    revoked = _commitment(T0 + timedelta(hours=1), 1, 1.0, "REVOKED")
    answers = {(uuid.uuid4(), 1): (None, SimpleNamespace(result=r))
               for r in ("ACCEPTED", "ACCEPTED", "ACCEPTED", "REJECTED")}
    svc = SimpleNamespace(commitments={c.key: c for c in (done, later, soon, revoked)},
                          responses=answers, latest=None)
    board = StatusBoard("t", [])
    board.record(res, flex=SimpleNamespace(agent=SimpleNamespace(service=svc)))
    dso = board.snapshot()["dso"]
    assert dso["next_window"]["request_id"] == str(soon.key)
    assert dso["next_window"]["start_utc"] == "2021-11-15T14:00:00Z"
    assert [w["state"] for w in dso["windows"]] == ["SUCCEEDED", "REVOKED", "SCHEDULED",
                                                    "SCHEDULED"]
    assert dso["envelope"] is None
    fams = families(board)
    assert value(fams, "prosumer_dso_requests", state="SCHEDULED") == 2
    assert value(fams, "prosumer_dso_requests", state="STARTED") == 0
    assert value(fams, "prosumer_dso_answers", result="REJECTED") == 1


# --- daemon.yaml: status_page ------------------------------------------------------------------

BASE = {"site": "site.yaml", "historian": "historian.yaml", "points": ["plc.yaml"],
        "forecast_table": "fc.csv"}


def daemon_yaml(tmp_path, **extra):
    p = tmp_path / "daemon.yaml"
    p.write_text(yaml.safe_dump({**BASE, **extra}, sort_keys=False))
    return p


def test_status_page_section_defaults_and_token_file(tmp_path, monkeypatch):
    assert load_daemon_config(daemon_yaml(tmp_path)).status_page is None
    page = load_daemon_config(daemon_yaml(tmp_path, status_page={})).status_page
    assert (page.access, page.listen, page.port) == ("loopback", "127.0.0.1", 8788)
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", "/run/credentials/x")
    page = load_daemon_config(daemon_yaml(tmp_path, status_page={
        "access": "token",
        "operator_tokens_file": "${CREDENTIALS_DIRECTORY}/operator-tokens"})).status_page
    assert page.operator_tokens_file == "/run/credentials/x/operator-tokens"
    rel = load_daemon_config(daemon_yaml(tmp_path, status_page={
        "access": "token", "operator_tokens_file": "ops.json"})).status_page
    assert rel.operator_tokens_file == str(tmp_path / "ops.json")


@pytest.mark.parametrize(("page", "extra", "expected"), [
    ({"access": "token"}, {}, "status_page.access (line"),
    ({"operator_tokens_file": "x.json"}, {}, "is used only with access: token"),
    ({"access": "open"}, {}, "status_page.access"),
    ({"port": 8788}, {"dso_http": {"site_tokens_file": "t.json"}},
     "status_page.port (line"),
    ({"access": "token", "operator_tokens_file": "${NOPE_NOT_SET}/ops"}, {},
     "environment variable that is not set"),
])
def test_status_page_section_errors_name_the_key(tmp_path, monkeypatch, page, extra, expected):
    monkeypatch.delenv("NOPE_NOT_SET", raising=False)
    with pytest.raises(ConfigError) as err:
        load_daemon_config(daemon_yaml(tmp_path, status_page=page, **extra))
    assert expected in str(err.value), str(err.value)


# --- the wiring of run (app.status_page) --------------------------------------------------------


def test_status_page_for_serves_its_own_app_with_token_access(site, tmp_path):
    import json

    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from prosumer_daemon.app.status_page import status_page_for

    token = "operator-" + "k" * 24
    (tmp_path / "ops.json").write_text(json.dumps({"tokens": [
        {"name": "ops", "token": token, "sites": ["b1"]}]}))
    cycle, *_ = make(site)
    cfg = load_daemon_config(daemon_yaml(tmp_path, site_id="b1", status_page={
        "access": "token", "operator_tokens_file": "ops.json", "port": 0}))
    page = status_page_for(cfg, cycle, None, site_config_version="abc")
    assert page.enabled and page.app is not None and page.listen == "127.0.0.1"
    res = run(cycle, T0)
    asyncio.run(page.after_cycle(res, {"sources": {"historian": True}}))
    c = TestClient(page.app, client=("127.0.0.1", 1))
    assert c.get("/status/data.json").status_code == 401  # token access: loopback too
    auth = {"Authorization": f"Bearer {token}"}
    doc = c.get("/status/data.json", headers=auth).json()
    assert doc["site_id"] == "b1" and doc["last_cycle"]["cycle_id"] == res.cycle_id
    assert doc["config"]["version"] == "abc"
    fams = {f.name: f for f in text_string_to_metric_families(
        c.get("/metrics", headers=auth).text)}
    assert value(fams, "prosumer_cycles", level="mpc") == 1
    assert value(fams, "prosumer_meter_intervals", result="missing") == 1  # no grid meter

    dso_app = FastAPI()  # with a DSO API: the routes go onto its app, nothing of its own
    cfg2 = load_daemon_config(daemon_yaml(tmp_path, status_page={},
                                          dso_http={"site_tokens_file": "t.json"}))
    page2 = status_page_for(cfg2, cycle, (dso_app, None))
    assert page2.app is None and page2.enabled
    assert TestClient(dso_app, client=("127.0.0.1", 1)).get("/status").status_code == 200
    off = status_page_for(load_daemon_config(daemon_yaml(tmp_path)), cycle, None)
    assert not off.enabled and off.app is None


def test_a_failing_status_board_never_stops_the_cycle(site, tmp_path):
    from structlog.testing import capture_logs

    from prosumer_daemon.app.status_page import status_page_for

    cycle, *_ = make(site)
    page = status_page_for(load_daemon_config(daemon_yaml(tmp_path, status_page={})), cycle)
    res = run(cycle, T0)

    def broken(*a, **kw):
        raise ValueError("bug")

    page.board.record = broken
    with capture_logs() as logs:
        for _ in range(2):
            asyncio.run(page.after_cycle(res, {}))
    assert [e["event"] for e in logs] == ["status_page_failed"]  # once
