"""``prosumer-daemon demo``: the daemon end to end against the digital twin over real protocols
(SQLite historian and audit store, simulated OPC UA PLC and Modbus inverter, the file channel),
in the testbed's closed loop (``simulation.testbed``)."""

from __future__ import annotations

import contextlib
import gc
from pathlib import Path

from prosumer_daemon.app.faults import ChaosHooks, CrashedCycle, KillSwitch
from prosumer_daemon.app.offline import figures
from prosumer_daemon.app.reports import (
    demo_line,
)
from prosumer_daemon.app.wiring import (
    flex_stage,
    load_site,
    repo_file,
    ven_channel_for,
)
from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.optimization.mpc import MpcController

DEMO_PROGRAM = "prosumer-demo"  # the OpenADR 3 program the demo's VEN looks for by default
# the demo VEN's payload types besides the capacity limits: a private power target
DEMO_PAYLOAD_TYPES = {"X_FLEX_POWER_TARGET": "POWER"}


def log_to(path: Path, level: str = "INFO"):
    """structlog JSON lines (and stdlib logging) into ``path`` instead of stderr."""
    import logging

    import structlog

    from prosumer_daemon.runtime.logging import configure

    configure(json=True, level=level)
    fh = path.open("a", encoding="utf-8", buffering=1)
    structlog.configure(logger_factory=structlog.PrintLoggerFactory(file=fh))
    root = logging.getLogger()
    root.handlers = [logging.StreamHandler(fh)]
    for noisy in ("asyncua", "pymodbus"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    return fh

def envelope_figure(latest: Path, png: Path, tz: str) -> Path | None:
    """The latest published envelope (``envelope-latest.json``) as ``png``; None without one."""
    if not latest.exists():
        return None
    try:
        from prosumer_daemon.flex.figure import write_envelope_png
    except ImportError:  # figures need matplotlib
        return None
    from prosumer_daemon.flex.messages import FlexEnvelope

    env = FlexEnvelope.model_validate_json(latest.read_text(encoding="utf-8"))
    return write_envelope_png(env, png, tz)


def ven_channel(openadr3: dict, state_dir: Path, clock):
    """The demo's OpenADR 3 VEN (``run_demo(openadr3=…)``) for site ``demo-site``."""
    from prosumer_daemon.runtime.daemon_config import DsoOpenadr3Config

    o = DsoOpenadr3Config(
        vtn_url=openadr3["vtn_url"], client_id=openadr3["client_id"],
        client_secret_file=str(openadr3["secret_file"]),
        program=openadr3.get("program", DEMO_PROGRAM),
        ven_name=openadr3.get("ven_name", "demo-site"),
        resource_name=openadr3.get("resource_name", "demo-site-grid"),
        poll_s=openadr3.get("poll_s", 2.0), state_dir=str(state_dir),
        request_payload_types=openadr3.get("request_payload_types", DEMO_PAYLOAD_TYPES))
    return ven_channel_for(o, "demo-site", clock=clock)


def plain_opcua(pm):
    """The example PLC map without security (the simulated PLC offers None)."""
    return pm.without_security()

async def run_demo(out_dir: str | Path = "demo-output", days: float = 1.0, *,
                   cycles: int | None = None, seed: int | None = None, history_days: int = 7,
                   echo=print, faults: dict[int, str | list[str]] | None = None,
                   observe=None, timeseries: bool = True,
                   read_deadline_s: float = 30.0, progress=None,
                   openadr3: dict | None = None) -> dict:
    """The daemon end to end against the digital twin (see ``prosumer-daemon demo``).

    Real code paths: SqlHistorian on SQLite, SimOpcUaServer/SimModbusServer with OpcUaDevice/
    ModbusDevice, SqlAuditStore, FileChannel, the Cycle; only the trigger is simulated. The
    controller's models are identified from ``history_days`` of twin history under the
    rule-based controller (as the virtual experiment does). ``faults`` (cycle index → action
    ``kill_plc``, ``restart_plc``, ``freeze_inverter``, ``thaw_inverter``, ``restart_daemon``: a
    new daemon process — devices, guard, ladder, envelope stage from its state file) injects
    faults before that cycle, for tests; a value may be a list of actions, and an action may be
    a callable ``f(t0)`` (a test's own step). The soak (``run_chaos``)
    adds ``signal_<stale|missing|nan|out_of_range|flatline>:<signal>`` and ``signal_ok:<signal>``
    (historian rows of one signal), ``solver_fail`` / ``solver_timeout`` / ``solver_ok`` (the
    MPC's ``make_step`` raises SolverFailed / SolverTimeout), ``audit_fail`` / ``audit_ok`` (the
    audit store's ``append`` raises StorageError of that kind), ``historian_<down|slow|ok>``
    (the daemon's historian engine cannot connect / every query waits up to 1.5 × the read
    deadline, answered when the fault ends),
    ``net_<latency|reset|refuse>:<plc|inverter>`` and ``net_ok:<device>`` (the device's fault
    proxy; latency: 0.6 × its time-out each way), ``refuse:<device>:<point>:<reason>`` and
    ``refuse_ok:<device>`` (the simulated device refuses writes to one point: an OPC UA status
    name or a Modbus exception code), ``clock_jump`` (the cycle
    clock skips one slot; the plant runs that slot on local control) and ``kill_daemon`` (the
    process dies mid write batch and a new one starts). ``observe`` (chaos mode):
    called with ``("limits", point maps)`` once and ``("cycle", event dict)`` after each cycle;
    an exception escaping a cycle is then counted in the event instead of ending the run.
    ``read_deadline_s``: the cycle's read and forecast deadlines. ``timeseries=False`` (the
    soak) keeps no per-cycle KPI row (≈ 2 KB a cycle, which a soak
    would count as memory growth): no timeseries.csv and figures, kpis.json with counts only.
    ``echo`` gets one line per cycle; ``progress`` (if given) the progress of the twin history
    (≈ every 10 %) and of identification, which take most of a short run's time.
    With the timeseries, kpis.json carries the storage-corrected emission (as ``simulate``)
    and the figures include ``envelope.png`` (the latest envelope) and shade the accepted DSO
    windows. ``openadr3`` (``vtn_url``, ``client_id``, ``secret_file``; optional ``program``,
    ``ven_name``, ``resource_name``, ``poll_s``, ``request_payload_types``) adds the OpenADR 3
    VEN channel next to the file channel: the daemon registers with that VTN, takes its events
    as requests and reports there, all dated in the demo's simulated time; its outbox and state
    are in ``out/openadr3`` and kpis.json gets ``openadr3`` (what was sent). Returns kpis.
    """
    import asyncio
    import json
    import time as _time
    from dataclasses import replace
    from datetime import timedelta

    import pandas as pd
    import structlog

    from adapters.dso.channels import Channels
    from adapters.dso.files import FileChannel
    from adapters.historian_sql import (
        SqlAuditStore,
        SqlHistorian,
        load_mapping,
        make_engine,
        write_measurements,
    )
    from adapters.journal import FileWriteJournal
    from adapters.modbus.device import ModbusDevice
    from adapters.opcua.device import OpcUaDevice
    from adapters.points import load_point_map
    from adapters.sim.plc_servers import SimModbusServer, SimOpcUaServer
    from prosumer_daemon.domain.timegrid import QUARTER_HOUR as STEP
    from prosumer_daemon.forecasting.builder import ForecastBuilder, History
    from prosumer_daemon.runtime.cycle import Cycle, CycleOptions, cycle_id_for, routes_for
    from prosumer_daemon.runtime.forecast_source import HistorianForecasts
    from prosumer_daemon.runtime.guard import guard_for
    from prosumer_daemon.runtime.memory import cap_arenas, trim_heap
    from prosumer_daemon.runtime.scheduler import SimulatedTrigger
    from prosumer_daemon.simulation import plant_link
    from prosumer_daemon.simulation.experiment import prepare
    from prosumer_daemon.simulation.kpis import kpis, storage_corrected, stored_change_kwh
    from prosumer_daemon.simulation.scenario_config import load_scenario
    from prosumer_daemon.simulation.testbed import ClosedLoop, PlantDevice
    from prosumer_daemon.simulation.twin import load_twin_config

    if openadr3 is not None:  # a missing secret fails now, not after the twin history
        from adapters.dso.openadr3.channel import read_secret

        read_secret(openadr3["secret_file"])
    cap_arenas()
    wall0 = _time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("historian.sqlite", "audit.sqlite", "daemon.log.jsonl", "write-journal.json",
                  "flex-state.json"):
        (out / stale).unlink(missing_ok=True)
    if openadr3 is not None:
        import shutil

        shutil.rmtree(out / "openadr3", ignore_errors=True)  # a new day: nothing seen yet
    logfile = log_to(out / "daemon.log.jsonl")
    n_cycles = cycles if cycles is not None else int(round(days * 96))
    scn = load_scenario("nov-2021", seed=seed)
    start = scn.start_utc
    scn = replace(scn, history_start_utc=start - timedelta(days=history_days),
                  end_utc=start + n_cycles * STEP)
    # what the historian already holds: reference inputs before the history, then the twin's
    # measurements under the building's rule-based controller for ``history_days``
    n_hist = int(round(history_days * 96))
    shown = {"pct": -1, "done": 0}
    say = progress or (lambda _text: None)

    def history_progress(k: int) -> None:
        """``echo`` every ≈ 10 % of the twin history (it takes ≈ 2 s per simulated day)."""
        shown["done"] += k
        pct = int(100 * shown["done"] / max(1, n_hist)) // 10 * 10
        if pct > shown["pct"]:
            shown["pct"] = pct
            say(f"twin history under the rule-based controller: {pct:3d} % of "
                 f"{history_days:g} days ({_time.perf_counter() - wall0:.0f} s)"
                 + ("; identifying the room and tank models" if pct >= 100 else ""))

    say(f"building {history_days:g} days of twin history for the historian, then "
         f"{n_cycles} cycles from {start:%Y-%m-%d %H:%M}Z")
    prep = prepare(scn, load_site(scn.site_path), load_twin_config(scn.twin_path),
                   history_progress)
    site, hist, twin, inputs = prep.identified.site, prep.hist, prep.twin, prep.inputs
    rooms = list(site.room_names)
    (out / "identification.json").write_text(json.dumps(prep.identified.report, indent=1) + "\n")
    say(f"history and identification done ({_time.perf_counter() - wall0:.0f} s); "
         "starting the simulated PLC and inverter and the daemon")
    i_start = hist.pos[pd.Timestamp(start)]
    engine = make_engine(f"sqlite:///{out / 'historian.sqlite'}")
    mapping = load_mapping(repo_file("config/historian.example.yaml"))
    write_measurements(engine, mapping, plant_link.history_rows(
        hist.index[:i_start].to_pydatetime(), {c: hist.data[c][:i_start]
                                                 for c in History.COLUMNS}), create=True)
    # the daemon reads through its own engine (its own connections, as a separate process
    # would); the twin's data logger writes through ``engine``
    historian = SqlHistorian(make_engine(f"sqlite:///{out / 'historian.sqlite'}"), mapping)
    audit = SqlAuditStore(make_engine(f"sqlite:///{out / 'audit.sqlite'}"),
                          retention_days=400)
    builder = ForecastBuilder(site, scn.forecasts, scn.seed, inputs, prep.sessions)
    forecasts = HistorianForecasts(builder, historian)
    mpc = MpcController(site)
    opc_map = plain_opcua(load_point_map(repo_file("config/points/plc-opcua.example.yaml")))
    mb_map = load_point_map(repo_file("config/points/inverter-modbus.example.yaml"))
    rules = RuleBasedController(site)
    async with SimOpcUaServer(opc_map) as plc, SimModbusServer(mb_map) as inv:
        maps = [plc.point_map, inv.point_map]
        daemon: dict = {"envelopes": 0}
        sim_now = {"t": start}  # the VEN dates what it receives in simulated time
        ven_sent: dict = {}

        def start_daemon() -> None:
            """What a (re)started daemon process builds: devices, envelope stage (restoring the
            DSO state file), guard, ladder and cycle; the plant, PLCs and databases stay."""
            if "flex" in daemon:
                daemon["envelopes"] += daemon["flex"].agent.envelopes
            mpc.set_windows([])
            channel = FileChannel(out / "dso")
            if openadr3 is not None:
                daemon["ven"] = ven_channel(openadr3, out / "openadr3", lambda: sim_now["t"])
                channel = Channels([channel, daemon["ven"]])
            daemon["flex"] = flex_stage(site, mpc, channel, site_id="demo-site",
                                        latest_path=out / "envelope-latest.json",
                                        historian=historian, state_path=out / "flex-state.json")
            plc_dev = OpcUaDevice(plc.point_map)
            inv_dev = daemon["switch"] = KillSwitch(
                ModbusDevice(inv.point_map.with_device(timeout_s=1.0)))
            daemon["cycle"] = Cycle(
                site, historian=historian, forecasts=forecasts, controller=mpc, rules=rules,
                guard=guard_for(site, maps),
                routes=routes_for([(plc_dev, plc.point_map), (inv_dev, inv.point_map)]),
                audit=audit, envelope=daemon["flex"],
                options=CycleOptions(site_id="demo-site", solve_deadline_s=30.0,
                                     read_deadline_s=read_deadline_s,
                                     forecast_deadline_s=read_deadline_s),
                journal=FileWriteJournal(out / "write-journal.json"))

        def close_ven(flush_s: float) -> None:
            ven = daemon.pop("ven", None)
            if ven is not None:
                ven.close(flush_s)
                for kind, n in ven.sent.items():
                    ven_sent[kind] = ven_sent.get(kind, 0) + n
                ven_sent["left_in_outbox"] = len(ven.outbox)

        async def restart_daemon() -> None:
            await daemon["cycle"].close()
            await asyncio.to_thread(close_ven, 5.0)
            # a new process starts with an empty heap: free the old daemon (its object graph is
            # cyclic, only the cyclic gc frees it) before the new one is built, so two never
            # coexist here and raise this process's memory high-water mark for good
            old = daemon.pop("flex")
            daemon["envelopes"] += old.agent.envelopes
            del old
            daemon.pop("cycle")
            daemon.pop("switch")
            gc.collect()
            start_daemon()

        start_daemon()
        step = {"i": 0}
        actions = {"kill_plc": plc.kill, "restart_plc": plc.restart,
                   "freeze_inverter": inv.freeze, "thaw_inverter": inv.thaw,
                   "restart_daemon": restart_daemon,
                   "kill_daemon": lambda: daemon.update(kill=True)}

        async def run_cycle(t0):
            """This slot's cycle; with ``kill`` pending, the process "dies" once the first
            device of the batch is written (the inverter's write never returns) and a new
            one starts. Returns (result or None, killed)."""
            if not daemon.pop("kill", False):
                return await daemon["cycle"].run(t0), False
            switch = daemon["switch"]
            switch.armed = True
            task = asyncio.ensure_future(daemon["cycle"].run(t0))
            hit = asyncio.ensure_future(switch.hit.wait())
            await asyncio.wait({task, hit}, return_when=asyncio.FIRST_COMPLETED)
            hit.cancel()
            if task.done():  # nothing was written this cycle (e.g. release): no kill
                switch.armed = False
                return task.result(), False
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            await restart_daemon()
            return None, True
        chaos = ChaosHooks(mpc, audit, engine, mapping, historian.engine, 1.5 * read_deadline_s)
        sims = {"plc": plc, "inverter": inv}
        if observe is not None:
            observe("limits", maps)

        async def plc_values():
            return {n: await plc.get(n) for n, p in plc.map.points.items() if p.writable}

        async def inv_values():
            return {n: inv.get(n) for n, p in inv.map.points.items() if p.writable}

        def writable(pm) -> frozenset[str]:
            return frozenset(n for n, p in pm.points.items() if p.writable)

        plant = [PlantDevice("plc", writable(opc_map), plc_values),
                 PlantDevice("inverter", writable(mb_map), inv_values,
                             mb_map.points["p_pv_limit_kw"].max)]
        loop = ClosedLoop(site, twin, inputs,
                          lambda rows: write_measurements(engine, mapping, chaos.filter_rows(rows)),
                          plant, keep_rows=timeseries)

        async def skipped_slot(t0):
            """A slot without a daemon cycle (clock jump): the plant runs on local control."""
            meas = loop.measure(t0)
            try:
                fc = forecasts(t0)
            except Exception:  # noqa: BLE001 — the local controller then idles
                fc = None
            await loop.finish(t0, meas, None, forecasts=fc)

        async def one(t0):
            act = (faults or {}).get(step["i"])
            idx = step["i"]
            sim_now["t"] = t0 + chaos.offset
            step["i"] += 1
            t0 = t0 + chaos.offset
            for a in [act] if isinstance(act, str) else (act or []):
                if callable(a):  # a test's own step, given the slot
                    done = a(t0)
                    if asyncio.iscoroutine(done):
                        await done
                elif a in actions:
                    done = actions[a]()
                    if asyncio.iscoroutine(done):
                        await done
                elif a.startswith("refuse"):  # one device refuses one setpoint
                    dev, _, how = a.partition(":")[2].partition(":")
                    point, _, reason = how.partition(":")
                    sims[dev].accept() if a.startswith("refuse_ok") else sims[dev].refuse(
                        point, int(reason) if reason.isdigit() else reason)
                elif a.startswith("net_"):  # the fault proxy in front of one device
                    mode, _, dev = a.removeprefix("net_").partition(":")
                    sim = sims[dev]
                    await sim.network("pass" if mode == "ok" else mode,
                                      600.0 * sim.map.device.timeout_s)
                elif a == "clock_jump":
                    await skipped_slot(t0)
                    chaos.offset += STEP
                    t0 = t0 + STEP
                else:
                    chaos.apply(a, t0)
                    if a == "historian_ok":  # the slot is 15 min later: what the slow
                        await daemon["cycle"].settle(10.0)  # historian held has finished
            meas = loop.measure(t0)
            crash, killed = None, False
            seen = {k: (sim.refused_writes, sim.write_counts.get("heartbeat", 0))
                    for k, sim in sims.items()}
            try:
                res, killed = await run_cycle(t0)
            except Exception as err:
                if observe is None:
                    raise
                crash, res = f"{type(err).__name__}: {err}", None
            trim_heap()
            if observe is not None:
                ev = chaos.event(idx, t0, res, crash)
                if killed:
                    ev.update(killed=True, cycle_id=cycle_id_for(t0, "demo-site"))
                refusals = sum(sim.refused_writes - seen[k][0] for k, sim in sims.items())
                beats = sum(sim.write_counts.get("heartbeat", 0) - seen[k][1]
                            for k, sim in sims.items())
                ev.update(device_refusals=refusals, hb_with_refusal=bool(refusals and beats))
                observe("cycle", ev)
            if res is None:
                res = CrashedCycle(t0, "killed" if killed else "crash")
            rec = await loop.finish(t0, meas, res)
            for w in daemon["flex"].agent.windows():  # accepted DSO windows, for the figures
                dso_windows[w.request_id] = (w.start_utc, w.end_utc, w.power_kw)
            echo(f"{t0:%Y-%m-%d %H:%M}Z CRASH {crash}" if crash else
                 f"{t0:%Y-%m-%d %H:%M}Z KILLED mid write batch; daemon restarted" if killed else
                 demo_line(res, rec))

        dso_windows: dict[str, tuple] = {}
        first_state = twin.state()
        try:
            await SimulatedTrigger(start).serve(one, cycles=n_cycles)
        finally:
            await daemon["cycle"].close()
            await asyncio.to_thread(close_ven, 60.0)  # the reports still waiting go out
    k: dict = {}
    if timeseries:
        df = loop.table()
        k = kpis(df, rooms, STEP.total_seconds() / 3600, loop.tracker.departures)
        k.update(storage_corrected(k, df, stored_change_kwh(twin.params, first_state,
                                                            twin.state(), df)))
    k["wall_s"] = _time.perf_counter() - wall0
    k["ev_departure_details"] = [d.__dict__ for d in loop.tracker.departures]
    k["audit_records"] = audit.count()
    k["envelopes"] = daemon["envelopes"] + daemon["flex"].agent.envelopes
    if openadr3 is not None:
        k["openadr3"] = {"reports_sent": ven_sent}
    (out / "kpis.json").write_text(json.dumps(k, indent=1) + "\n")
    if timeseries:
        df.to_csv(out / "timeseries.csv", index=False)
        title = f"demo: {start:%Y-%m-%d}, {n_cycles} cycles"
        figures(df, rooms, out, title, sorted(dso_windows.values()))
        envelope_figure(out / "envelope-latest.json", out / "envelope.png", site.timezone)
    logfile.close()
    structlog.reset_defaults()
    return {"controllers": {"mpc (demo)": {"kpis": k}}, "kpis": k, "out": str(out)}
