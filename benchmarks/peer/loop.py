"""A controller object in the testbed's closed loop, as ``experiment.run_controller`` runs ours:
the production ``runtime.Cycle`` over the twin's historian and in-process field devices, every
15 min, with the rule-based controller as the cycle's fallback. Used for EMHASS (a controller
that ``experiment.CONTROLLERS`` does not know)."""

from __future__ import annotations

import asyncio
import copy

from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.runtime.cycle import Cycle, CycleOptions
from prosumer_daemon.simulation.experiment import ControllerRun, Prepared, forecaster
from prosumer_daemon.simulation.kpis import stored_change_kwh
from prosumer_daemon.simulation.testbed import ClosedLoop, NullLog, TwinHistorian


async def _run(controller, forecasts: str, prep: Prepared, scn, field, progress=None
               ) -> ControllerRun:
    site = prep.identified.site
    twin = copy.deepcopy(prep.twin)
    historian = TwinHistorian(copy.deepcopy(prep.hist))
    fb = forecaster(forecasts, site, scn, prep.inputs, prep.sessions, twin)
    rules = RuleBasedController(site)
    ports = field(site)
    cycle = Cycle(site, historian=historian, forecasts=lambda t0: fb.build(t0, historian.hist),
                  controller=controller, rules=rules, guard=ports.guard, routes=ports.routes,
                  envelope=None, options=CycleOptions(site_id="virtual-site"), logger=NullLog())
    loop = ClosedLoop(site, twin, prep.inputs, historian.write, ports.plant)
    first = twin.state()
    t0 = scn.start_utc
    try:
        while t0 < scn.end_utc:
            await loop.slot(t0, cycle.run)
            t0 += QUARTER_HOUR
            if progress:
                progress(1)
    finally:
        await cycle.close()
    df = loop.table()
    return ControllerRun(df, loop.tracker.departures, None,
                         stored_change_kwh(twin.params, first, twin.state(), df))


def run_in_loop(controller, prep: Prepared, scn, field, *, forecasts: str = "perfect",
                progress=None) -> ControllerRun:
    """``controller`` (``make_step(state, forecasts) -> Plan``) from the scenario's start to its
    end on a copy of the prepared twin; ``forecasts``: ``perfect`` (the truth) or ``mpc`` (the
    realistic forecasts)."""
    return asyncio.run(_run(controller, forecasts, prep, scn, field, progress))
