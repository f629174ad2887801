"""The status page's screenshot for the README (issue 15): ``run`` in a sandbox, seen in a real
headless browser.

Usage: python tools/status_screenshot.py [--out docs/status-page.png] [--cycles 5]
                                         [--width 1400] [--height 2500] [--keep DIR]

The sandbox (``Sandbox``, also what ``tests/integration/test_status_page.py`` runs) is the
production service path on local stand-ins: the simulated OPC UA PLC and Modbus inverter
(``adapters.sim``), a SQLite historian filled with eight days of the shipped reference data moved
to the current week, a forecast table, the DSO HTTP API with the status page on the same server
(loopback access), and ``prosumer-daemon run`` (``app.serve``) on 2-second slots. After the first
cycle a DSO request inside the published envelope is posted (accepted by the second cycle) and
the site file gets a bad edit (rejected by the second cycle, the last good version runs on);
after the third the page is loaded in Debian's ``chromium`` (``--headless --screenshot``)
while the service goes on.
Needs ``chromium`` on PATH (``apt-get install chromium``) or ``$PROSUMER_CHROMIUM``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import secrets
import shutil
import socket
import sys
import tempfile
import uuid
from collections.abc import Callable
from contextlib import AsyncExitStack
from datetime import UTC, datetime, timedelta
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
CONFIG = ROOT / "config"
SLOT = timedelta(minutes=15)
WEEK = timedelta(days=7)
BROWSER_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--hide-scrollbars",
                 "--disable-dev-shm-usage")


def chromium() -> str | None:
    """The browser: ``$PROSUMER_CHROMIUM``, else chromium / chromium-browser on PATH."""
    env = os.environ.get("PROSUMER_CHROMIUM")
    if env:
        return env if Path(env).exists() or shutil.which(env) else None
    return shutil.which("chromium") or shutil.which("chromium-browser")


async def browse(url: str, *, png: Path | None = None, size: tuple[int, int] = (1400, 2500),
                 timeout_s: float = 60.0) -> str:
    """Load ``url`` in headless chromium: the DOM after its scripts ran (``--dump-dom``) and,
    with ``png``, a screenshot of a ``size`` window. Raises RuntimeError on failure."""
    exe = chromium()
    if exe is None:
        raise RuntimeError("chromium not found (apt-get install chromium, or set "
                           "$PROSUMER_CHROMIUM)")

    async def one(*extra: str) -> str:
        with tempfile.TemporaryDirectory(prefix="prosumer-chromium-") as profile:
            proc = await asyncio.create_subprocess_exec(
                exe, *BROWSER_FLAGS, f"--user-data-dir={profile}",
                f"--window-size={size[0]},{size[1]}", *extra, url,
                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
            try:
                out, err = await asyncio.wait_for(proc.communicate(), timeout_s)
            except TimeoutError:
                proc.kill()
                await proc.wait()
                raise RuntimeError(f"chromium took more than {timeout_s:g} s on {url}") from None
            if proc.returncode != 0:
                raise RuntimeError(f"chromium exited {proc.returncode}: "
                                   f"{err.decode(errors='replace')[-1500:]}")
            return out.decode("utf-8", errors="replace")

    jobs = [one("--dump-dom")]
    if png is not None:
        png.parent.mkdir(parents=True, exist_ok=True)
        jobs.append(one(f"--screenshot={png}"))
    dom, *_ = await asyncio.gather(*jobs)
    if png is not None and not png.exists():
        raise RuntimeError(f"chromium wrote no screenshot to {png}")
    return dom


def shifted_inputs(now: datetime):
    """The shipped reference inputs moved by whole weeks so that they run from before ``now``
    to at least two days after it (weekday patterns kept)."""
    from prosumer_daemon.simulation.reference_data import DATA_END_UTC, load_inputs

    weeks = math.ceil((now + timedelta(days=2) - DATA_END_UTC) / WEEK)
    ref = load_inputs()
    ref.index = ref.index + weeks * WEEK
    return ref


def fill_historian(url: str, inputs, base: datetime) -> None:
    """Eight days of 15-min measurements of every mapped signal up to ``base`` + 1 h (the
    grid meter as load + PV, so the metered import has something to count)."""
    from adapters.historian_sql import load_mapping, make_engine, write_measurements

    mapping = load_mapping(CONFIG / "historian.example.yaml")
    rows = []
    part = inputs.loc[base - timedelta(days=8): base + timedelta(hours=1)]
    for i, (t, r) in enumerate(part.iterrows()):
        wave = 0.3 * math.sin(i / 6.0)  # live sensors move (flat-line checks)
        pv = -0.008 * float(r["ghi_w_per_m2"])
        rows.append((t.to_pydatetime(), {
            "t_room_c.272": 21.8 + wave, "t_room_c.273": 21.6 + wave,
            "t_room_c.274": 22.0 + wave, "t_dhw_c": 50.0 + 2.0 * math.sin(i / 9.0),
            "soc_bat_pct": 50.0 + 5.0 * math.sin(i / 7.0), "soc_ev_pct": 40.0,
            "ev_connected": False, "p_pv_kw": pv, "p_fix_kw": float(r["p_fix_kw"]),
            "p_grid_kw": float(r["p_fix_kw"]) + pv + 1.5,
            "dhw_draw_l": float(0.0 if math.isnan(r["dhw_draw_l"]) else r["dhw_draw_l"]),
            "t_amb_c": float(r["t_amb_c"]), "ghi_w_per_m2": float(r["ghi_w_per_m2"])}))
    write_measurements(make_engine(url), mapping, rows, create=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Sandbox:
    """``run`` on local stand-ins in ``folder`` (module doc). ``status_page``: the daemon
    YAML's ``status_page`` section (loopback by default). ``env`` holds the variables the
    service reads; ``serve`` sets them for its run."""

    def __init__(self, folder: Path, *, status_page: dict | None = None):
        import yaml

        self.dir = Path(folder)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.now = datetime.now(UTC)
        from prosumer_daemon.runtime.scheduler import current_slot

        self.base = current_slot(self.now)
        inputs = shifted_inputs(self.now)
        fc = inputs.loc[self.base - timedelta(hours=1): self.base + timedelta(hours=30),
                        ["t_amb_c", "ghi_w_per_m2", "ci_g_per_kwh"]]
        fc.index.name = "time_utc"
        fc.to_csv(self.dir / "forecasts.csv")
        hist_url = f"sqlite:///{self.dir / 'historian.sqlite'}"
        fill_historian(hist_url, inputs, self.base)
        self.env = {"PROSUMER_HISTORIAN_URL": hist_url,
                    "PROSUMER_AUDIT_URL": f"sqlite:///{self.dir / 'audit.sqlite'}"}
        (self.dir / "site.yaml").write_text((CONFIG / "site.example.yaml").read_text())
        self.port = _free_port()
        self.dso_token = secrets.token_urlsafe(24)
        (self.dir / "dso-tokens.json").write_text(json.dumps({"tokens": [
            {"name": "dso", "token": self.dso_token, "sites": ["demo-site"]}]}))
        self.status_page = {"access": "loopback"} if status_page is None else status_page
        self._yaml = yaml
        self.config = self.dir / "daemon.yaml"
        self.request_id: str | None = None
        self.request: dict | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _point_yaml(self, src: Path, dst: Path, **device) -> None:
        doc = self._yaml.safe_load(src.read_text())
        doc["device"].update(device)  # security replaced whole: policy None takes no certs
        dst.write_text(self._yaml.safe_dump(doc, sort_keys=False))

    async def start(self, stack: AsyncExitStack) -> None:
        """The simulated PLC and inverter (on this event loop) and the daemon YAML."""
        from adapters.points import load_point_map
        from adapters.sim.plc_servers import SimModbusServer, SimOpcUaServer
        from prosumer_daemon.app import plain_opcua

        opc = plain_opcua(load_point_map(CONFIG / "points/plc-opcua.example.yaml"))
        mb = load_point_map(CONFIG / "points/inverter-modbus.example.yaml")
        self.plc = await stack.enter_async_context(SimOpcUaServer(opc))
        self.inv = await stack.enter_async_context(SimModbusServer(mb))
        self._point_yaml(CONFIG / "points/plc-opcua.example.yaml", self.dir / "plc.yaml",
                         endpoint=self.plc.endpoint, security={"policy": "None"})
        self._point_yaml(CONFIG / "points/inverter-modbus.example.yaml", self.dir / "inv.yaml",
                         host="127.0.0.1", port=self.inv.port)
        self.config.write_text(self._yaml.safe_dump({
            "site": "site.yaml", "historian": str(CONFIG / "historian.example.yaml"),
            "points": ["plc.yaml", "inv.yaml"], "forecast_table": "forecasts.csv",
            "status_file": "status.json", "site_id": "demo-site", "solve_deadline_s": 20,
            "grace_s": 30, "flex_state": "flex-state.json",
            "dso_http": {"listen": "127.0.0.1", "port": self.port,
                         "site_tokens_file": "dso-tokens.json"},
            "status_page": self.status_page}))

    def reject_edit(self) -> str:
        """An operator's bad edit of the site file (room 272's model ``a`` above 1): the daemon
        rejects it at the next cycle and keeps the last good version. Returns the bad text."""
        site = self.dir / "site.yaml"
        good = site.read_text()
        bad = good.replace("a: 0.9975 ", "a: 1.5 ", 1)
        if bad == good:
            raise RuntimeError("the example site changed: no 'a: 0.9975' to edit")
        site.write_text(bad)
        return bad

    def post_request(self, *, steps: int = 4, lead_steps: int = 5) -> dict:
        """As the DSO: fetch the envelope, post a request inside it (``steps`` quarter hours
        from ``lead_steps`` ahead, at the middle of the band, the longest hold the band allows
        up to ``steps``). Returns the request."""
        import httpx

        auth = {"Authorization": f"Bearer {self.dso_token}"}
        with httpx.Client(base_url=self.url, headers=auth, timeout=10.0) as c:
            env = c.get("/v1/envelopes/latest").json()
            bands = env["bands"][lead_steps]
            j = max(k for k in range(min(steps, len(bands))) if bands[k][0] <= bands[k][1])
            lo, hi = bands[j]
            start = datetime.fromisoformat(env["steps"][lead_steps]["start"]
                                           .replace("Z", "+00:00"))
            self.request_id = str(uuid.uuid4())
            body = {"type": "FlexRequest", "schema_version": "1.0",
                    "sent_at": datetime.now(UTC).isoformat(), "site_id": "demo-site",
                    "request_id": self.request_id, "revision": 1,
                    "envelope_id": env["envelope_id"], "window_start": start.isoformat(),
                    "window_end": (start + (j + 1) * SLOT).isoformat(),
                    "power_kw": round((lo + hi) / 2, 3)}
            r = c.post("/v1/requests", json=body)
            if r.status_code != 202:
                raise RuntimeError(f"the request was not received: {r.status_code} {r.text}")
        self.request = body
        return body

    async def serve(self, cycles: int,
                    on_cycle: Callable[[int], object] | None = None) -> int:
        """``prosumer-daemon run`` in a worker thread (its own event loop) on 2-s slots while
        this loop runs the devices. ``on_cycle(n)`` runs after the n-th cycle (when its
        ``status.json`` is written); a coroutine it returns is awaited as a task (so a browser
        can load the page while the service goes on). Returns the cycles run."""
        from prosumer_daemon.app import serve

        saved = {k: os.environ.get(k) for k in self.env}
        os.environ.update(self.env)
        status = self.dir / "status.json"
        tasks, seen = [], None
        try:
            job = asyncio.ensure_future(asyncio.to_thread(serve, self.config, cycles=cycles,
                                                          period_s=2, environ={}))
            n = 0
            while not job.done():
                await asyncio.sleep(0.05)
                try:
                    stamp = json.loads(status.read_text())["cycle_id"]
                except (OSError, ValueError, KeyError):
                    continue
                if stamp != seen:
                    seen, n = stamp, n + 1
                    out = on_cycle(n) if on_cycle is not None else None
                    if asyncio.iscoroutine(out):
                        tasks.append(asyncio.ensure_future(out))
            ran = await job
            for t in tasks:
                await t
            return ran
        finally:
            for t in tasks:
                t.cancel()
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


async def screenshot(out: Path, *, cycles: int = 5, size: tuple[int, int] = (1400, 2500),
                     keep: Path | None = None) -> str:
    """Run the sandbox and write the page's screenshot to ``out``; returns the DOM."""
    folder = keep or Path(tempfile.mkdtemp(prefix="prosumer-status-"))
    try:
        box = Sandbox(folder)
        dom: dict[str, str] = {}

        def on_cycle(n: int):
            if n == 1:
                box.post_request()
                box.reject_edit()
            if n == 3:
                async def shoot():
                    dom["html"] = await browse(f"{box.url}/status", png=out, size=size)
                return shoot()
            return None

        async with AsyncExitStack() as stack:
            await box.start(stack)
            await box.serve(cycles, on_cycle)
        if "html" not in dom:
            raise RuntimeError("the service stopped before the page was loaded")
        return dom["html"]
    finally:
        if keep is None:
            shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "status-page.png")
    ap.add_argument("--cycles", type=int, default=5)
    ap.add_argument("--width", type=int, default=1400)
    ap.add_argument("--height", type=int, default=2500)
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep the sandbox (config, databases, logs) in this folder")
    a = ap.parse_args(argv)
    if a.cycles < 5:
        ap.error("--cycles must be at least 5 (request after 1, page after 3, and time for the "
                 "browser while two more run)")
    if chromium() is None:
        print("chromium not found: apt-get install chromium (or set $PROSUMER_CHROMIUM)",
              file=sys.stderr)
        return 1
    import structlog

    from prosumer_daemon.runtime.logging import configure

    configure(json=True, level="WARNING")
    dom = asyncio.run(screenshot(a.out, cycles=a.cycles, size=(a.width, a.height), keep=a.keep))
    structlog.reset_defaults()
    ok = "Next DSO window" in dom
    print(f"wrote {a.out} ({'with' if ok else 'WITHOUT'} an accepted DSO window)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
