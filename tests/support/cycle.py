"""The production Cycle over the in-memory fakes of ``tests.support.fakes``: ``make(site)``
returns ``(cycle, historian, plc, inverter, audit, controller)``, ``run(cycle, t0)`` runs one
cycle. ``site`` is a module-scoped fixture of the example site; reuse it in a test module with
``site = cycle.site`` (an import of the name alone would read as unused)."""

from __future__ import annotations

import asyncio
from datetime import UTC, datetime, timedelta

import pytest

from prosumer_daemon.config import load_site_config
from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.runtime.cycle import Cycle, CycleOptions, DeviceRoute
from prosumer_daemon.runtime.guard import Guard, limits_from_site
from prosumer_daemon.simulation.scenario import reference_forecasts
from tests.support import ROOT
from tests.support.fakes import Controller, FakeAudit, FakeDevice, FakeHistorian

T0 = datetime(2021, 11, 15, 12, 0, tzinfo=UTC)
STEP = timedelta(minutes=15)


def example_site():
    return load_site_config(ROOT / "config/site.example.yaml")


@pytest.fixture(scope="module")
def site():
    return example_site()


def make(site, **kw):
    hist = FakeHistorian(site)
    plc, inv = FakeDevice("plc"), FakeDevice("inv")
    rooms = {f"phi_sh_{r}_kw" for r in site.room_names}
    routes = [DeviceRoute(plc, frozenset(rooms | {"p_sh_kw", "dhw_on", "p_dhw_kw", "heartbeat",
                                                  "valid_until_epoch_s"})),
              DeviceRoute(inv, frozenset({"p_bat_kw", "p_ev_kw", "p_pv_limit_kw", "heartbeat",
                                          "valid_until_epoch_s"}), heartbeat_mod=2**16)]
    audit = FakeAudit()
    ctl = Controller(site)
    cycle = Cycle(site, historian=hist, forecasts=lambda t0: reference_forecasts(site, t0),
                  controller=ctl, rules=RuleBasedController(site),
                  guard=Guard(limits_from_site(site, 10.0)), routes=routes, audit=audit,
                  options=CycleOptions(site_id="t", solve_deadline_s=kw.get("deadline", 30.0),
                                       dry_run=kw.get("dry_run", False)))
    return cycle, hist, plc, inv, audit, ctl


def run(cycle, t0):
    return asyncio.run(cycle.run(t0))
