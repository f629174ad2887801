"""A rejected hot-reload edit of the site file is visible where the operator looks: the sd_notify
``STATUS=`` line (``systemctl status``) and ``status.json`` name the YAML path, the line and the
limit, while the service keeps running on the last good version (issue 15 item 3)."""

from __future__ import annotations

import json

import pytest
import structlog

from tests.integration.test_run_service import Service, run

pytestmark = pytest.mark.slow  # the service on real 2-s slots against the simulated devices


@pytest.fixture(autouse=True)
def _reset_logging():
    yield
    structlog.reset_defaults()


def test_rejected_edit_shows_in_status_line_and_status_file(tmp_path, monkeypatch):
    svc = Service(tmp_path, monkeypatch)
    good = svc.site.read_text()
    bad = good.replace("default: [45.0, 60.0]", "default: [45.0, 95.0]")
    line = next(i + 1 for i, row in enumerate(bad.splitlines()) if "[45.0, 95.0]" in row)

    def on_status(n):
        if n == 1:
            svc.site.write_text(bad)  # rejected before cycle 2

    async def body(stack):
        await svc.start(stack)
        return await svc.serve(2, on_status)

    assert run(body) == 2
    status = [m for m in svc.datagrams if m.startswith("STATUS=")]
    assert len(status) == 2 and "REJECTED" not in status[0]
    assert status[1].startswith("STATUS=cycle test-site-") and ": mpc; site config edit " \
        "REJECTED, running the last good version " in status[1], status[1]
    assert f"dhw.band.default (line {line}): upper bound 95 °C is above the limit for the " \
           "tank, 75 °C" in status[1]
    assert [p["fallback_level"] for p in svc.audit()] == ["mpc", "mpc"]  # on the last good one

    st = json.loads((tmp_path / "status.json").read_text())
    cfg = st["site_config"]
    assert cfg["path"] == str(svc.site) and len(cfg["version"]) == 12
    assert cfg["warnings"] == []
    rej = cfg["rejected"]
    assert rej["version"] != cfg["version"] and rej["at_utc"].endswith("Z")
    assert rej["problems"] == [
        f"dhw.band.default (line {line}): upper bound 95 °C is above the limit for the tank, "
        "75 °C (tank bands: 20–75 °C, ≥ 1 K wide) (got [45.0, 95.0])"]
