"""One building's virtual experiment, as a Dask task: the files of ``materialise`` are written
to a private temporary folder on the worker, the scenario is loaded like any user scenario, and
``simulation.experiment`` runs it: history → identification → each controller on a copy of the
same twin (identical inputs), in the closed loop with the production cycle.

The ``mpc`` run carries an envelope phase that computes the production envelope
(``flex.agent.FlexAgent.publish_envelope``: both energy-bound solves and the bands around the
cycle's own plan, state and realistic forecasts) **only at the chosen instants** — computing it
every cycle would triple the run's cost — and publishes it nowhere (no DSO: no request ever
changes a plan, so the KPIs are those of ``simulate``). Every controller runs through
``experiment.run_controller``.

Returns a JSON-able record (``run_building``): per controller the KPIs of ``kpis.json``, the
reductions of ``comparison.json`` (vs both baselines, raw and storage-corrected), the envelopes
(FlexEnvelope messages), the identification report, timings and where it ran.
"""

from __future__ import annotations

import asyncio
import copy
import os
import socket
import tempfile
import time
import traceback
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from prosumer_daemon.config import load_site_config
from prosumer_daemon.domain.timegrid import QUARTER_HOUR
from prosumer_daemon.flex.agent import FlexAgent
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.simulation.experiment import (
    BASELINES,
    prepare,
    run_controller,
)
from prosumer_daemon.simulation.kpis import (
    kpis,
    reductions,
    storage_corrected,
)
from prosumer_daemon.simulation.scenario_config import load_scenario
from prosumer_daemon.simulation.twin import load_twin_config


class InstantEnvelopes:
    """The cycle's envelope phase at chosen instants only (an ``EnvelopeStage``): at a cycle
    whose t0 is one of ``instants_utc`` the production envelope around the cycle's plan is
    computed and kept (``messages``: t0 ISO → FlexEnvelope JSON); at every other cycle, and for
    the plan itself, nothing changes."""

    def __init__(self, site, mpc: MpcController, site_id: str, instants_utc):
        self.agent = FlexAgent(site, mpc, site_id=site_id)
        self.instants = {t.astimezone(UTC) for t in instants_utc}
        self.messages: dict[str, dict] = {}

    def __call__(self, state, forecasts, plan, t0_utc: datetime, publish: bool):
        if t0_utc.astimezone(UTC) not in self.instants:
            return plan, None
        env = self.agent.publish_envelope(state, forecasts, plan)
        msg = env.message.model_dump(mode="json")
        self.messages[t0_utc.astimezone(UTC).isoformat()] = msg
        return plan, {"envelope_id": str(env.message.envelope_id)}


def _json_safe(v):
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def run_building(payload: dict, field) -> dict:
    """The worker's task: one building's experiment from its files (``BuildingFiles`` as a
    dict: ``building``, ``config_hash``, ``files``, ``controllers``, ``instants_utc``).
    ``field`` builds the field devices for a site (the composition root's
    ``memory_field``). Never raises for the building's own failures: the record then has
    ``error`` (a worker that dies is Dask's to retry)."""
    t_start = time.perf_counter()
    record = {"building": payload["building"], "config_hash": payload["config_hash"],
              "worker": {"host": socket.gethostname(), "pid": os.getpid()},
              "started_utc": datetime.now(UTC).isoformat()}
    try:
        with tempfile.TemporaryDirectory(prefix="fleet-") as tmp:
            root = Path(tmp)
            for name, text in payload["files"].items():
                p = root / name
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_text(text, encoding="utf-8")
            record.update(_experiment(root / f"buildings/{payload['building']}/scenario.yaml",
                                      payload, field))
    except Exception as err:  # the record says what went wrong; the fleet goes on
        record["error"] = f"{type(err).__name__}: {err}"
        record["traceback"] = traceback.format_exc(limit=8)
    record["wall_s"] = time.perf_counter() - t_start
    record["finished_utc"] = datetime.now(UTC).isoformat()
    return _json_safe(record)


def _experiment(scenario: Path, payload: dict, field) -> dict:
    scn = load_scenario(str(scenario))
    site = load_site_config(scn.site_path)
    twin_params = load_twin_config(scn.twin_path)
    controllers = tuple(payload["controllers"])
    instants = [datetime.fromisoformat(t) for t in payload["instants_utc"]]
    prep = prepare(scn, site, twin_params)
    ident = prep.identified
    rooms = list(site.room_names)
    runs, walls, envelopes = {}, {}, {}
    for c in controllers:
        t = time.perf_counter()
        stages = []

        def at_instants(controller, s=ident.site, made=stages):
            made.append(InstantEnvelopes(s, controller, payload["building"], instants))
            return made[-1]

        out = asyncio.run(run_controller(
            c, ident.site, copy.deepcopy(prep.twin), scn, prep.inputs, prep.sessions,
            copy.deepcopy(prep.hist), field, scn.start_utc, scn.end_utc,
            envelope=at_instants if c == "mpc" else None))
        if stages:
            envelopes = stages[0].messages
        k = kpis(out.table, rooms, QUARTER_HOUR.total_seconds() / 3600, out.departures)
        k.update(storage_corrected(k, out.table, out.stored))
        k["wall_s"] = time.perf_counter() - t
        k["ev_departure_details"] = [d.__dict__ for d in out.departures]
        runs[c] = k
        walls[c] = k["wall_s"]
    return {"controllers": runs, "reductions": reductions(runs, BASELINES), "envelopes": envelopes,
            "identification": ident.report, "history_wall_s": prep.history_wall_s,
            "rooms": rooms,
            "scenario": {"start_utc": scn.start_utc.isoformat(),
                         "end_utc": scn.end_utc.isoformat(), "days": scn.days,
                         "seed": scn.seed}}
