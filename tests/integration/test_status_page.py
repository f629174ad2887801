"""Issue 15's must-show: ``run`` serves the status page, a real headless Chromium renders it (the
screenshot is not blank, the page names the fallback level, each room and the next DSO window),
and ``/metrics`` parses with ``prometheus_client.parser``. The service runs in the sandbox of
``tools/status_screenshot.py`` (the README screenshot's command): simulated PLC and inverter,
SQLite historian, the DSO HTTP API with the page on the same server, 2-s slots."""

from __future__ import annotations

import asyncio
from contextlib import AsyncExitStack
from datetime import datetime
from zoneinfo import ZoneInfo

import httpx
import pytest
import structlog
from prometheus_client.parser import text_string_to_metric_families

from tests.support.browser import require_chromium, status_tool

pytestmark = pytest.mark.slow


@pytest.fixture(autouse=True)
def _reset_logging():
    yield
    structlog.reset_defaults()


def _families(text: str) -> dict:
    return {f.name: f for f in text_string_to_metric_families(text)}


def _value(fam, **labels) -> float:
    hits = [s.value for s in fam.samples if all(s.labels.get(k) == v for k, v in labels.items())
            and s.name in (fam.name, fam.name + "_total")]
    assert len(hits) == 1, (fam.name, labels, fam.samples)
    return hits[0]


def test_run_serves_the_status_page_to_a_real_browser_and_metrics(tmp_path):
    require_chromium()
    tool = status_tool()
    png = tmp_path / "page.png"
    box = tool.Sandbox(tmp_path / "box")
    seen: dict = {}

    def on_cycle(n: int):
        if n == 1:
            box.post_request()
            box.reject_edit()
        elif n == 2:  # the request was answered by this cycle; the browser loads the page
            # while cycles 3 to 5 run (headless chromium takes 1–3 s)
            seen["data"] = httpx.get(f"{box.url}/status/data.json", timeout=5).json()
            seen["metrics"] = httpx.get(f"{box.url}/metrics", timeout=5)

            async def load():
                seen["dom"] = await tool.browse(f"{box.url}/status", png=png)
            return load()
        return None

    async def body():
        async with AsyncExitStack() as stack:
            await box.start(stack)
            return await box.serve(5, on_cycle)

    assert asyncio.run(body()) == 5
    data, dom = seen["data"], seen["dom"]

    # the page, rendered by its script (no CDN: everything came from the daemon)
    assert "data-rendered=" in dom, dom[:2000]
    level = data["fallback_level"]
    assert level == "mpc", data["last_cycle"]
    assert "Fallback level:" in dom and f'class="level level-{level}">{level}<' in dom
    for room in ("272", "273", "274"):
        assert f"Room {room}" in dom
        assert f"t_room_c.{room}" in dom  # its signal, with its health
    nw = data["dso"]["next_window"]
    assert nw is not None and nw["request_id"] == box.request_id, data["dso"]
    tz = ZoneInfo(data["timezone"])
    start = datetime.fromisoformat(box.request["window_start"]).astimezone(tz)
    end = datetime.fromisoformat(box.request["window_end"]).astimezone(tz)
    assert f"Next DSO window: <strong>{start:%Y-%m-%d %H:%M}–{end:%H:%M}</strong>" in dom
    assert box.request_id[:8] in dom
    for phase in ("read", "solve", "envelope", "write"):
        assert f"{phase} " in dom  # the phase bars' labels
    assert "Latest envelope #" in dom and "version in force" in dom
    # the bad site edit, rejected with its reason (status.json's site_config, on the page)
    assert data["config"]["rejected_now"] is True
    assert "rejected: the last good version runs" in dom and "Last rejected edit" in dom
    assert "rooms[0].model.a" in dom, data["config"]

    # the screenshot: a full page of charts and tables, with the page's own colours
    from PIL import Image

    img = Image.open(png).convert("RGB")
    assert img.size == (1400, 2500)
    colours = img.getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 200, "the screenshot is (nearly) blank"
    counts = {c: n for n, c in colours}
    white = counts.get((255, 255, 255), 0)
    assert white < 0.85 * img.size[0] * img.size[1]
    assert counts.get((0x1E, 0x7D, 0x3C), 0) > 100  # the green "mpc" badges (CSS loaded)
    assert counts.get((0xD3, 0x54, 0x00), 0) > 100  # the grid import bars (SVG drawn)

    # /metrics in the Prometheus text format, the same numbers as the page
    r = seen["metrics"]
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    fam = _families(r.text)
    assert _value(fam["prosumer_cycles"], level="mpc") == 2
    assert _value(fam["prosumer_fallback_level"]) == 0
    assert _value(fam["prosumer_solve_status"], status="optimal") == 2
    assert _value(fam["prosumer_dso_requests"], state="SCHEDULED") == 1
    assert _value(fam["prosumer_dso_answers"], result="ACCEPTED") == 1
    assert _value(fam["prosumer_setpoints_written"]) == data["totals"]["setpoints_written"] > 0
    assert _value(fam["prosumer_setpoints_refused"]) == 0
    assert _value(fam["prosumer_degraded_signals"]) == 0
    assert _value(fam["prosumer_grid_import_kwh"]) == pytest.approx(
        data["totals"]["import_kwh"], abs=1e-3)
    assert _value(fam["prosumer_grid_import_kwh"]) > 0
    assert _value(fam["prosumer_emission_kg"]) > 0
    ph = fam["prosumer_phase_duration_seconds"]
    counts_by_phase = {s.labels["phase"]: s.value for s in ph.samples
                       if s.name.endswith("_count")}
    assert set(counts_by_phase) == set(data["cycles"][0]["timings_s"]) - {"total"}
    assert set(counts_by_phase.values()) == {2}
    assert fam["prosumer_cycle_duration_seconds"].type == "histogram"
    assert _value(fam["prosumer_config_rejected"]) == 1
