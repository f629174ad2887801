"""Composition root: the daemon's and the testbed's wiring — the only place (with the rest of
this package and ``preflight``) where ``prosumer_daemon`` meets ``adapters``.

``build_daemon`` builds the production Cycle from ``daemon.yaml``; ``memory_field`` the virtual
building's field devices in process; ``flex_stage`` the envelope phase with its state files.
"""

from __future__ import annotations

from pathlib import Path

from prosumer_daemon.config import load_site_config
from prosumer_daemon.control.baseline import RuleBasedController
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.optimization.mpc import MpcController
from prosumer_daemon.runtime.cycle import routes_for
from prosumer_daemon.runtime.envelope_stage import FlexStage
from prosumer_daemon.runtime.guard import guard_for

REPO = Path(__file__).resolve().parents[2]

def repo_file(rel: str) -> Path:
    """A shipped config file: relative to the working directory, else to the source tree."""
    p = Path(rel)
    return p if p.exists() else REPO / rel

def load_site(path: str | Path) -> SiteParams:
    return load_site_config(path)

def build_controller(site: SiteParams, name: str = "mpc", mode: str | None = None):
    if name == "mpc":
        return MpcController(site, mode=mode)
    if name == "baseline":
        return RuleBasedController(site)
    raise ValueError(f"unknown controller {name!r} (mpc, baseline)")

def memory_field(site: SiteParams):
    """The virtual building's field devices in process (``simulate``): one in-memory PLC and
    one inverter with the example maps' points for ``site`` (``adapters.sim.memory_device``)."""
    from adapters.points import load_point_map
    from adapters.sim.memory_device import MemoryDevice, testbed_maps
    from prosumer_daemon.simulation.testbed import Field, PlantDevice

    plc_map, inv_map = testbed_maps(
        site, load_point_map(repo_file("config/points/plc-opcua.example.yaml")),
        load_point_map(repo_file("config/points/inverter-modbus.example.yaml")))
    plc, inv = MemoryDevice(plc_map), MemoryDevice(inv_map)

    def reader(dev):
        async def values():
            return dev.values
        return values

    plant = [PlantDevice(d.name, frozenset(n for n, p in d.map.points.items() if p.writable),
                         reader(d), d.map.points["p_pv_limit_kw"].max
                         if "p_pv_limit_kw" in d.map.points else None) for d in (plc, inv)]
    maps = [plc_map, inv_map]
    return Field(routes_for([(plc, plc_map), (inv, inv_map)]), guard_for(site, maps), plant)

def build_daemon(config: str | Path, *, dry_run: bool = False, suffix: str = ""):
    """The production Cycle from a daemon config (``runtime/daemon_config.py``): SqlHistorian
    and SqlAuditStore from the environment, one OPC UA / Modbus device per point map, the
    forecast table + historian persistence as forecasts, the file channel if configured."""
    from adapters.dso.channels import Channels
    from adapters.dso.files import FileChannel
    from adapters.ev_schedule import EvSchedule
    from adapters.historian_sql import SqlAuditStore, SqlHistorian, engine_from_env, load_mapping
    from adapters.journal import FileWriteJournal
    from adapters.points import load_point_map
    from prosumer_daemon.forecasting.builder import ForecastBuilder, ForecastSettings
    from prosumer_daemon.preflight import device_for, read_forecast_table
    from prosumer_daemon.runtime.cycle import Cycle, CycleOptions
    from prosumer_daemon.runtime.daemon_config import load_daemon_config
    from prosumer_daemon.runtime.forecast_source import HistorianForecasts
    from prosumer_daemon.runtime.scheduler import WallClock

    cfg = load_daemon_config(config)
    site = load_site(cfg.site)
    mapping = load_mapping(cfg.historian)
    c, a = mapping.connection, mapping.audit
    engine = engine_from_env(c.url, url_env=c.url_env, password_env=c.password_env,
                             credentials_env=c.credentials_env,
                             connect_timeout_s=c.connect_timeout_s)
    audit_engine = engine if a is None else engine_from_env(
        a.url, url_env=a.url_env, password_env=a.password_env, credentials_env=a.credentials_env,
        connect_timeout_s=a.connect_timeout_s)
    audit = SqlAuditStore(audit_engine, "prosumer_audit" if a is None else a.table,
                          retention_days=None if a is None else a.retention_days)
    historian = SqlHistorian(engine, mapping)
    table = read_forecast_table(cfg.forecast_table)
    builder = ForecastBuilder(site, ForecastSettings().for_table(), 0, table, [])
    maps = [load_point_map(p) for p in cfg.points]
    devices = [(device_for(pm), pm) for pm in maps]
    mpc = MpcController(site)
    channels, http = [], None
    if cfg.dso_folder is not None:
        channels.append(FileChannel(cfg.dso_folder))
    if cfg.dso_http is not None:
        http = http_api_for(cfg)
        channels.append(http[1])
    channel = None if not channels else channels[0] if len(channels) == 1 else Channels(channels)
    flex = flex_stage(site, mpc, channel, site_id=cfg.site_id, historian=historian,
                      state_path=cfg.flex_state)
    ev = EvSchedule(cfg.ev_schedule) if cfg.ev_schedule is not None else None
    cycle = Cycle(site, historian=historian,
                  forecasts=HistorianForecasts(builder, historian, ev_schedule=ev),
                  controller=mpc, rules=RuleBasedController(site), guard=guard_for(site, maps),
                  routes=routes_for(devices), audit=audit, envelope=flex,
                  options=CycleOptions(site_id=cfg.site_id, solve_deadline_s=cfg.solve_deadline_s,
                                       dry_run=dry_run, cycle_id_suffix=suffix),
                  journal=(FileWriteJournal(cfg.write_journal)
                           if cfg.write_journal is not None else None),
                  clock=WallClock())  # the lease is dated from the real clock, never from t0
    return cycle, cfg, http

def http_api_for(cfg):
    """The DSO HTTP API of a daemon config: ``(FastAPI app, HttpChannel)``; the token file is
    re-read when it changes (``FileTokens``)."""
    from adapters.dso.auth import FileTokens
    from adapters.dso.http_api import create_app
    from adapters.dso.http_channel import HttpChannel

    h = cfg.dso_http
    channel = HttpChannel(cfg.site_id, max_pending=h.max_pending,
                          max_pending_bytes=h.max_pending_bytes)
    app = create_app(channel, FileTokens(h.site_tokens_file), max_body_bytes=h.max_body_bytes,
                     docs=h.docs)
    return app, channel


def flex_stage(site: SiteParams, mpc: MpcController, channel=None, *, site_id: str = "site",
               historian=None, state_path: Path | None = None,
               latest_path: Path | None = None) -> FlexStage:
    """The envelope phase with its DSO state file (``state_path``) and the latest envelope as a
    file (``latest_path``), both written atomically (``adapters.state_file``)."""
    from adapters.state_file import JsonStateFile

    return FlexStage(site, mpc, channel, site_id=site_id, historian=historian,
                     state=None if state_path is None else JsonStateFile(state_path),
                     latest=None if latest_path is None else JsonStateFile(latest_path, indent=1))
