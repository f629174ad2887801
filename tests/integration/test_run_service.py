"""The production service path end to end: ``serve`` (``prosumer-daemon run --config FILE``)
built by ``build_daemon`` from a daemon YAML, against real local services: a SQLite historian
and audit store (from ``$PROSUMER_HISTORIAN_URL`` / ``$PROSUMER_AUDIT_URL``), the simulated
OPC UA PLC and Modbus inverter, the DSO file channel, a fake systemd notify socket and the real
APScheduler on 2-second slots (``period_s``)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import re
import socket
import sqlite3
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pandas as pd
import pytest
import structlog
import yaml

from adapters.historian_sql import load_mapping, make_engine, write_measurements
from adapters.points import load_point_map
from adapters.sim.plc_servers import SimModbusServer, SimOpcUaServer
from prosumer_daemon import app as root
from prosumer_daemon.domain.timegrid import QUARTER_HOUR as SLOT
from prosumer_daemon.runtime.scheduler import current_slot
from prosumer_daemon.simulation.reference_data import DATA_END_UTC, load_inputs

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config"
WEEK = timedelta(days=7)


@pytest.fixture(autouse=True)
def _reset_logging():
    yield
    structlog.reset_defaults()


def shifted_inputs(now: datetime) -> pd.DataFrame:
    """The shipped reference inputs moved by whole weeks (weekday patterns kept) so that they
    end at least two days after ``now``: history before and forecasts after *now*."""
    weeks = math.ceil((now + timedelta(days=2) - DATA_END_UTC) / WEEK)
    ref = load_inputs()
    ref.index = ref.index + weeks * WEEK
    return ref


def fill_historian(url: str, inputs: pd.DataFrame, base: datetime) -> None:
    """Eight days of 15-min measurements for every mapped signal, up to ``base`` + 1 h (the
    accelerated cycles plan for base, base + 15 min, …; nothing must be stale at any of them)."""
    mapping = load_mapping(CONFIG / "historian.example.yaml")
    rows = []
    part = inputs.loc[base - timedelta(days=8): base + timedelta(hours=1)]
    for i, (t, r) in enumerate(part.iterrows()):
        wave = 0.3 * math.sin(i / 6.0)  # live sensors move (flat-line checks)
        rows.append((t.to_pydatetime(), {
            "t_room_c.272": 21.8 + wave, "t_room_c.273": 21.6 + wave, "t_room_c.274": 22.0 + wave,
            "t_dhw_c": 50.0 + 2.0 * math.sin(i / 9.0),
            "soc_bat_pct": 50.0 + 5.0 * math.sin(i / 7.0),
            "soc_ev_pct": 40.0, "ev_connected": False,
            "p_pv_kw": -0.008 * float(r["ghi_w_per_m2"]), "p_fix_kw": float(r["p_fix_kw"]),
            "dhw_draw_l": float(0.0 if math.isnan(r["dhw_draw_l"]) else r["dhw_draw_l"]),
            "t_amb_c": float(r["t_amb_c"]), "ghi_w_per_m2": float(r["ghi_w_per_m2"])}))
    write_measurements(make_engine(url), mapping, rows, create=True)


def point_yaml(src: Path, dst: Path, **device) -> None:
    doc = yaml.safe_load(src.read_text())
    for k, v in device.items():
        doc["device"][k] = v  # security is replaced whole: policy None takes no certificates
    dst.write_text(yaml.safe_dump(doc, sort_keys=False))


class Service:
    """Everything ``serve`` needs, in ``tmp_path``; ``start`` brings up the simulated devices.
    ``dso_http``: also serve the DSO HTTP API (on ``self.http_port``, token ``self.token``)."""

    def __init__(self, tmp_path: Path, monkeypatch, dso_http: bool = False):
        self.tmp = tmp_path
        self.dso_http = dso_http
        self.now = datetime.now(UTC)
        self.base = current_slot(self.now)
        inputs = shifted_inputs(self.now)
        fc = inputs.loc[self.base - timedelta(hours=1): self.base + timedelta(hours=30),
                        ["t_amb_c", "ghi_w_per_m2", "ci_g_per_kwh"]]
        fc.index.name = "time_utc"
        fc.to_csv(tmp_path / "forecasts.csv")
        hist_url = f"sqlite:///{tmp_path / 'historian.sqlite'}"
        fill_historian(hist_url, inputs, self.base)
        monkeypatch.setenv("PROSUMER_HISTORIAN_URL", hist_url)
        monkeypatch.setenv("PROSUMER_AUDIT_URL", f"sqlite:///{tmp_path / 'audit.sqlite'}")
        for var in ("PROSUMER_HISTORIAN_PASSWORD", "PROSUMER_HISTORIAN_CREDENTIALS",
                    "PROSUMER_AUDIT_PASSWORD", "PROSUMER_AUDIT_CREDENTIALS", "WATCHDOG_USEC"):
            monkeypatch.delenv(var, raising=False)
        self.site = tmp_path / "site.yaml"
        self.site.write_text((CONFIG / "site.example.yaml").read_text())
        self.sock_path = tmp_path / "notify.sock"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.sock_path))
        self.sock.setblocking(False)
        self.datagrams: list[str] = []

    async def start(self, stack, **plc) -> None:
        """``plc``: options of the simulated PLC (e.g. ``plc_types``: its program differs)."""
        opc = root.plain_opcua(load_point_map(CONFIG / "points/plc-opcua.example.yaml"))
        mb = load_point_map(CONFIG / "points/inverter-modbus.example.yaml")
        self.plc = await stack.enter_async_context(SimOpcUaServer(opc, **plc))
        self.inv = await stack.enter_async_context(SimModbusServer(mb))
        point_yaml(CONFIG / "points/plc-opcua.example.yaml", self.tmp / "plc.yaml",
                   endpoint=self.plc.endpoint,
                   security={"policy": "None"})
        point_yaml(CONFIG / "points/inverter-modbus.example.yaml", self.tmp / "inv.yaml",
                   host="127.0.0.1", port=self.inv.port)
        self.config = self.tmp / "daemon.yaml"
        self.config.write_text(yaml.safe_dump({
            "site": "site.yaml", "historian": str(CONFIG / "historian.example.yaml"),
            "points": ["plc.yaml", "inv.yaml"], "forecast_table": "forecasts.csv",
            "dso_folder": "dso", "status_file": "status.json", "site_id": "test-site",
            "write_journal": "state/write-journal.json",
            "solve_deadline_s": 20, "grace_s": 30, **self._http()}))

    def _http(self) -> dict:
        if not self.dso_http:
            return {}
        from adapters.sim.plc_servers import free_port

        self.http_port, self.token = free_port(), "test-token-" + "x" * 16
        (self.tmp / "tokens.json").write_text(json.dumps({"tokens": [
            {"name": "dso", "token": self.token, "sites": ["test-site"]}]}))
        return {"dso_http": {"listen": "127.0.0.1", "port": self.http_port,
                             "site_tokens_file": "tokens.json", "max_pending": 10}}

    def drain(self) -> list[str]:
        while True:
            try:
                self.datagrams.append(self.sock.recv(4096).decode())
            except BlockingIOError:
                return self.datagrams

    async def serve(self, cycles: int, on_status=None) -> int:
        """``serve`` in a worker thread (its own event loop) while this loop runs the devices;
        ``on_status(n)`` is called when the n-th STATUS datagram arrives. 2-s slots: a cycle
        takes ~0.5 s, so ``on_status`` acts well between one cycle's end and the next fire."""
        env = {"NOTIFY_SOCKET": str(self.sock_path)}
        task = asyncio.ensure_future(asyncio.to_thread(
            root.serve, self.config, cycles=cycles, period_s=2, environ=env))
        seen = 0
        while not task.done():
            await asyncio.sleep(0.02)
            n = sum(d.startswith("STATUS=") for d in self.drain())
            while on_status is not None and seen < n:
                seen += 1
                on_status(seen)
        self.drain()
        return await task

    def audit(self) -> list[dict]:
        with sqlite3.connect(self.tmp / "audit.sqlite") as db:
            return [json.loads(p) for (p,) in db.execute(
                "select payload from prosumer_audit order by t_utc")]


def run(coro_fn):
    async def go():
        from contextlib import AsyncExitStack

        async with AsyncExitStack() as stack:
            return await coro_fn(stack)
    return asyncio.run(go())


def test_serve_runs_real_slots(tmp_path, monkeypatch, capfd):
    svc = Service(tmp_path, monkeypatch)
    hb: dict[str, list] = {"plc": [], "inv": []}

    async def body(stack):
        await svc.start(stack)

        def on_status(_n):
            hb["inv"].append(svc.inv.get("heartbeat"))
            hb["plc"].append(svc.plc.values["heartbeat"])
        rc = await svc.serve(3, on_status)
        return rc, await svc.plc.get("phi_sh_272_kw")

    rc, phi_272 = run(body)
    assert rc == 3  # serve returns the number of cycles run
    msgs = svc.datagrams
    assert msgs[0] == "READY=1" and msgs[-1] == "STOPPING=1"
    status = [m for m in msgs if m.startswith("STATUS=")]
    ids = [f"test-site-{svc.base + k * SLOT:%Y%m%dT%H%MZ}" for k in range(3)]
    assert status == [f"STATUS=cycle {i}: mpc" for i in ids], msgs

    payloads = svc.audit()
    assert [p["cycle_id"] for p in payloads] == ids
    for p in payloads:
        assert p["fallback_level"] == "mpc", (p["reason"], p["inputs"]["degraded"])
        assert p["inputs"]["degraded"] == {}
        assert p["read_back_verified"] == {"plc1": True, "inverters": True}
        assert p["device_errors"] == {}
        for device, points in p["written"].items():
            assert all(s["ok"] for s in points.values()), device
        assert p["envelope"]["envelope_id"]
        assert p["interrupted_cycle"] is None
    assert not (tmp_path / "state/write-journal.json").exists()  # every batch was recorded
    assert [p["guarded"]["heartbeat"] for p in payloads] == [1, 2, 3]
    assert hb == {"plc": [1, 2, 3], "inv": [1, 2, 3]}  # the devices saw the heartbeat move
    last = payloads[-1]["guarded"]
    assert svc.inv.get("p_bat_kw") == pytest.approx(last["p_bat_kw"], abs=1e-3)
    assert phi_272 == pytest.approx(last["phi_sh_272_kw"], abs=1e-4)
    assert svc.plc.values["valid_until_epoch_s"] > svc.now.timestamp()

    st = json.loads((tmp_path / "status.json").read_text())
    assert st["fallback_level"] == "mpc" and st["cycle_id"] == ids[-1]
    assert st["last_cycle_utc"] == f"{svc.base + 2 * SLOT:%Y-%m-%dT%H:%M:%S}Z"
    assert set(st["sources"].values()) == {"ok"}
    assert (tmp_path / "dso/outbox/envelope-latest.json").exists()
    err = capfd.readouterr().err
    cycles = [json.loads(x) for x in err.splitlines() if x.startswith("{") and '"cycle"' in x]
    assert [c["cycle_id"] for c in cycles if c.get("event") == "cycle"] == ids


def test_serve_hot_reload_keeps_last_good_config(tmp_path, monkeypatch, capfd):
    svc = Service(tmp_path, monkeypatch)
    good = svc.site.read_text()
    bad = re.sub(r"a: 0\.9975( +# 1 − 0\.25 h)", r"a: 1.5\1", good, count=1)
    warm = good.replace("default: [22.0, 23.0]", "default: [24.0, 25.0]").replace(
        'band: [21.0, 25.0]}', 'band: [24.0, 25.0]}')
    assert bad != good and warm != good

    def on_status(n):
        if n == 1:
            svc.site.write_text(bad)   # rejected before cycle 2
        elif n == 2:
            svc.site.write_text(warm)  # picked up by cycle 3

    async def body(stack):
        await svc.start(stack)
        return await svc.serve(3, on_status)

    assert run(body) == 3
    payloads = svc.audit()
    assert [p["fallback_level"] for p in payloads] == ["mpc", "mpc", "mpc"]
    log = [json.loads(x) for x in capfd.readouterr().err.splitlines() if x.startswith("{")]
    events = [e["event"] for e in log if e.get("event") in ("cycle", "config_rejected",
                                                           "config_reloaded")]
    assert events == ["cycle", "config_rejected", "cycle", "config_reloaded", "cycle"]
    rej = next(e for e in log if e["event"] == "config_rejected")
    assert any("rooms[0].model.a" in p for p in rej["problems"]), rej
    rel = next(e for e in log if e["event"] == "config_reloaded")
    assert rel["changed"] == ["bands"] and rel["structural"] is False
    heat = [sum(p["setpoints"]["phi_sh_kw"].values()) for p in payloads]
    # rooms at ~22 °C, band now ≥ 24 °C: the heat pump flat out (cycle 2 may already be, at
    # some times of day, so "more than before" alone would depend on the clock)
    assert payloads[2]["setpoints"]["p_sh_kw"] == pytest.approx(1.5, abs=0.01), heat
    assert heat[2] >= heat[1] - 1e-6, heat


# --- check, once: the operator's commands against the same set-up ------------------------------


def cli(*args: str):
    from typer.testing import CliRunner

    from prosumer_daemon.cli import app

    return CliRunner().invoke(app, list(args))


def test_check_prints_the_table_and_passes_on_a_correct_setup(tmp_path, monkeypatch):
    svc = Service(tmp_path, monkeypatch)

    async def body(stack):
        await svc.start(stack)
        return await asyncio.to_thread(cli, "check", "--config", str(svc.config))

    out = run(body)
    assert out.exit_code == 0, out.output
    lines = out.stdout.splitlines()
    assert lines[0].split() == ["device", "point", "address/node", "type", "value", "unit",
                                "status"]
    assert lines[-1] == "all checks passed"
    plc = [ln for ln in lines if ln.startswith("plc1 ")]
    assert len(plc) == 12  # every mapped point, read-only ones included
    assert any("p_sh_kw" in ln and "ns=2;s=MAIN.stSupervisor.fPSh" in ln and "REAL" in ln
               for ln in plc)
    assert sum(ln.startswith("inverters ") for ln in lines) == 14
    assert sum(ln.startswith("historian ") for ln in lines) == 7
    assert svc.plc.write_counts == {} and svc.inv.write_counts == {}  # read-only
    assert not (tmp_path / "audit.sqlite").exists()


def test_check_names_the_point_whose_plc_type_differs(tmp_path, monkeypatch):
    svc = Service(tmp_path, monkeypatch)

    async def body(stack):
        await svc.start(stack, plc_types={"p_sh_kw": "LREAL"})
        return await asyncio.to_thread(cli, "check", "--config", str(svc.config))

    out = run(body)
    assert out.exit_code == 1
    bad = [ln for ln in out.stdout.splitlines() if "map says" in ln]
    assert len(bad) == 1 and bad[0].startswith("plc1 ") and "p_sh_kw" in bad[0]
    assert "PLC node MAIN.stSupervisor.fPSh is Double (LREAL), map says REAL" in bad[0]
    assert out.stdout.splitlines()[-1] == "1 problem(s)"


def test_once_dry_run_checks_devices_and_writes_nothing(tmp_path, monkeypatch):
    svc = Service(tmp_path, monkeypatch)

    async def body(stack):
        await svc.start(stack)
        return await asyncio.to_thread(cli, "once", "--config", str(svc.config), "--dry-run")

    dry = run(body)
    assert dry.exit_code == 0, dry.output
    assert "DRY RUN, nothing written" in dry.output
    assert "devices: every mapped point verified (26 points)" in dry.output
    assert "read back" not in dry.output and "would write" in dry.output
    assert svc.plc.write_counts == {} and svc.inv.write_counts == {}


def test_once_at_a_past_time_writes_a_lease_from_the_real_clock(tmp_path, monkeypatch):
    svc = Service(tmp_path, monkeypatch)
    past = svc.base - timedelta(minutes=30)  # the forecast table starts 1 h back

    async def body(stack):
        await svc.start(stack)
        return await asyncio.to_thread(cli, "once", "--config", str(svc.config), "--at",
                                       f"{past:%Y-%m-%dT%H:%M:%SZ}")

    out = run(body)
    assert out.exit_code == 0, out.output
    assert svc.plc.values["valid_until_epoch_s"] > datetime.now(UTC).timestamp()
    assert svc.inv.get("valid_until_epoch_s") > datetime.now(UTC).timestamp()
    hb = next(ln for ln in out.output.splitlines() if ln.strip().startswith("heartbeat"))
    assert "plc1: ok (read back 1.0)" in hb and "inverters: ok (read back 1.0)" in hb


def test_once_prints_read_back_only_where_it_was_read(tmp_path, monkeypatch):
    svc = Service(tmp_path, monkeypatch)

    async def body(stack):
        await svc.start(stack)
        svc.plc.refuse("p_dhw_kw", "BadOutOfRange")
        return await asyncio.to_thread(cli, "once", "--config", str(svc.config))

    out = run(body)
    assert out.exit_code == 1, out.output
    lines = out.output[out.output.index("cycle test-site"):].splitlines()
    refused = next(ln for ln in lines if ln.strip().startswith("p_dhw_kw"))
    assert "plc1: p_dhw_kw: write BadOutOfRange" in refused and "read back" not in refused
    assert "level release" in lines[0] and "plc1.p_dhw_kw" in lines[0]
    assert "heartbeat and lease NOT written" in out.output
    hb = next(ln for ln in lines if ln.strip().startswith("heartbeat"))
    assert hb.rstrip().endswith("not written") and svc.plc.values["heartbeat"] == 0
    sh = next(ln for ln in lines if ln.strip().startswith("p_sh_kw"))
    assert "plc1: ok (read back" in sh  # the others were written and read back


def test_run_serves_the_dso_http_api_next_to_the_cycle(tmp_path, monkeypatch):
    """A DSO over a real socket: the envelope is fetched, a request posted between two cycles
    is answered by the next one, and its answer is polled — all from the running service."""
    import httpx

    svc = Service(tmp_path, monkeypatch, dso_http=True)
    seen: dict = {}

    def on_status(n):
        base = f"http://127.0.0.1:{svc.http_port}"
        auth = {"Authorization": f"Bearer {svc.token}"}
        with httpx.Client(base_url=base, headers=auth, timeout=5.0) as c:
            if n == 1:
                assert httpx.get(f"{base}/v1/health").status_code == 200
                assert httpx.get(f"{base}/v1/envelopes/latest").status_code == 401
                assert c.get("/openapi.json").status_code == 404  # docs off by default
                env = c.get("/v1/envelopes/latest").json()
                i = 4
                lo, hi = env["bands"][i][0]
                start = datetime.fromisoformat(env["steps"][i]["start"].replace("Z", "+00:00"))
                seen["rid"] = str(__import__("uuid").uuid4())
                body = {"type": "FlexRequest", "schema_version": "1.0",
                        "sent_at": datetime.now(UTC).isoformat(), "site_id": "test-site",
                        "request_id": seen["rid"], "revision": 1,
                        "envelope_id": env["envelope_id"], "window_start": start.isoformat(),
                        "window_end": (start + SLOT).isoformat(),
                        "power_kw": round((lo + hi) / 2, 3)}
                r = c.post("/v1/requests", json=body)
                assert r.status_code == 202, r.text
                seen["receipt"] = r.json()["links"]["receipt"]
            elif n == 2:
                seen["answer"] = c.get(f"/v1/requests/{seen['rid']}").json()
                seen["receipt_view"] = c.get(seen["receipt"]).json()

    async def body(stack):
        await svc.start(stack)
        return await svc.serve(3, on_status)

    assert run(body) == 3
    answer = seen["answer"]["response"]
    assert answer["result"] == "ACCEPTED", answer
    assert seen["receipt_view"]["state"] == "ANSWERED"
    st = json.loads((tmp_path / "status.json").read_text())
    assert st["dso_http_port"] == svc.http_port
    with pytest.raises(httpx.ConnectError):  # stopped with the service
        httpx.get(f"http://127.0.0.1:{svc.http_port}/v1/health", timeout=1.0)


def test_sigterm_stops_run_and_its_http_api_gracefully(tmp_path, monkeypatch):
    """``prosumer-daemon run`` as systemd starts it: READY, the DSO API listening; SIGTERM ends
    it at once with exit 0, STOPPING=1 and the port closed (no traceback)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import httpx

    svc = Service(tmp_path, monkeypatch, dso_http=True)

    async def body(stack):
        await svc.start(stack)
        env = {**os.environ, "NOTIFY_SOCKET": str(svc.sock_path)}
        proc = subprocess.Popen([sys.executable, "-m", "prosumer_daemon.cli", "run", "--config",
                                 str(svc.config)], env=env, cwd=tmp_path,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 60
            up = False
            while time.monotonic() < deadline and not up:
                await asyncio.sleep(0.2)
                assert proc.poll() is None, proc.stderr.read()[-2000:]
                with contextlib.suppress(httpx.HTTPError):  # not listening yet
                    up = httpx.get(f"http://127.0.0.1:{svc.http_port}/v1/health",
                                   timeout=0.5).status_code == 200
            assert up, "the DSO API did not come up"
            assert "READY=1" in svc.drain()
            t = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            while proc.poll() is None and time.monotonic() - t < 20:
                await asyncio.sleep(0.1)
            return proc.returncode, time.monotonic() - t, proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()

    rc, took_s, err = run(body)
    assert rc == 0, err[-2000:]
    assert took_s < 10 and "Traceback" not in err
    assert "STOPPING=1" in svc.drain()
    with pytest.raises(httpx.ConnectError):
        httpx.get(f"http://127.0.0.1:{svc.http_port}/v1/health", timeout=1.0)
