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
    forecast sources (``forecast_inputs``) + historian persistence as forecasts, the DSO
    channels configured (file folder, HTTP API, OpenADR 3 VEN; several at once: ``Channels``).
    Close the VEN's worker with :func:`close_channels` after ``cycle.close()``."""
    import pandas as pd

    from adapters.dso.channels import Channels
    from adapters.dso.files import FileChannel
    from adapters.ev_schedule import EvSchedule
    from adapters.historian_sql import SqlAuditStore, SqlHistorian, engine_for, load_mapping
    from adapters.journal import FileWriteJournal
    from adapters.points import load_point_map
    from prosumer_daemon.forecasting.builder import ForecastBuilder, ForecastSettings
    from prosumer_daemon.preflight import device_for
    from prosumer_daemon.runtime.cycle import Cycle, CycleOptions
    from prosumer_daemon.runtime.daemon_config import load_daemon_config
    from prosumer_daemon.runtime.forecast_source import HistorianForecasts
    from prosumer_daemon.runtime.forecast_sources import AnnotatedAudit
    from prosumer_daemon.runtime.scheduler import WallClock

    cfg = load_daemon_config(config)
    site = load_site(cfg.site)
    mapping = load_mapping(cfg.historian)
    a = mapping.audit
    engine = engine_for(mapping.connection)
    audit_engine = engine if a is None else engine_for(a)
    audit = SqlAuditStore(audit_engine, "prosumer_audit" if a is None else a.table,
                          retention_days=None if a is None else a.retention_days)
    historian = SqlHistorian(engine, mapping)
    inputs = forecast_inputs(cfg)  # weather and carbon: sources, cache, fallbacks, archive
    builder = ForecastBuilder(site, ForecastSettings().for_table(), 0, pd.DataFrame(), [])
    maps = [load_point_map(p) for p in cfg.points]
    devices = [(device_for(pm), pm) for pm in maps]
    mpc = MpcController(site)
    channels, http = [], None
    if cfg.dso_folder is not None:
        channels.append(FileChannel(cfg.dso_folder))
    if cfg.dso_http is not None:
        http = http_api_for(cfg)
        channels.append(http[1])
    if cfg.dso_openadr3 is not None:
        channels.append(ven_channel_for(cfg.dso_openadr3, cfg.site_id))
    channel = None if not channels else channels[0] if len(channels) == 1 else Channels(channels)
    flex = flex_stage(site, mpc, channel, site_id=cfg.site_id, historian=historian,
                      state_path=cfg.flex_state)
    ev = EvSchedule(cfg.ev_schedule) if cfg.ev_schedule is not None else None
    cycle = Cycle(site, historian=historian,
                  forecasts=HistorianForecasts(builder, historian, ev_schedule=ev,
                                               inputs=inputs),
                  controller=mpc, rules=RuleBasedController(site), guard=guard_for(site, maps),
                  routes=routes_for(devices), audit=AnnotatedAudit(audit, inputs), envelope=flex,
                  options=CycleOptions(site_id=cfg.site_id, solve_deadline_s=cfg.solve_deadline_s,
                                       dry_run=dry_run, cycle_id_suffix=suffix),
                  journal=(FileWriteJournal(cfg.write_journal)
                           if cfg.write_journal is not None else None),
                  clock=WallClock())  # the lease is dated from the real clock, never from t0
    return cycle, cfg, http

def forecast_sources(cfg) -> dict:
    """The forecast sources of a daemon config (``cfg.forecasts``): input name (``weather``,
    ``carbon``) → (``ForecastSource`` adapter, ``SourcePolicy``)."""
    from datetime import timedelta

    from adapters.forecast import ElectricityMapsCarbon, OpenMeteoWeather, PvArray, TableSource
    from prosumer_daemon.runtime.forecast_sources import SourcePolicy

    fc = cfg.forecasts
    out = {}
    for key in ("weather", "carbon"):
        c = getattr(fc, key)
        http = {"timeout_s": c.timeout_s, "retries": c.retries}
        if c.base_url:
            http["base_url"] = c.base_url
        if c.source == "table":
            cols = (("t_amb_c", "ghi_w_per_m2") if key == "weather" else ("ci_g_per_kwh",))
            src = TableSource(c.path, cols)
        elif c.source == "open-meteo":
            src = OpenMeteoWeather(c.latitude, c.longitude, resolution=c.resolution,
                                   models=c.models, **http,
                                   arrays=[PvArray(a.name, a.tilt_deg, a.azimuth_deg)
                                           for a in c.pv_arrays])
        else:
            src = ElectricityMapsCarbon(c.zone, c.token_file, **http,
                                        emission_factor_type=c.emission_factor_type)
        deadline = min(fc.fetch_budget_s * 2, (c.retries + 1) * c.timeout_s + 2 * c.retries)
        policy = SourcePolicy(
            refresh=timedelta(minutes=c.refresh_min), max_age=timedelta(hours=c.max_age_h),
            fetch_deadline_s=deadline,
            history_every=(timedelta(hours=1) if key == "carbon" and c.history else None),
            profile_days=getattr(c, "profile_days", 3),
            climatology_days=getattr(c, "climatology_days", 7),
            fallback_value=getattr(c, "fallback_ci_g_per_kwh", None))
        out[key] = (src, policy)
    return out


def forecast_archive(cfg):
    """The forecast archive of a daemon config, or None: a SQLite file (``archive: PATH``) or a
    database URL from the environment (``archive: {url_env: …}``)."""
    from adapters.forecast import SqlForecastArchive
    from adapters.historian_sql import engine_from_env, make_engine

    a = cfg.forecasts.archive
    if a is None:
        return None
    if isinstance(a, str):
        Path(a).parent.mkdir(parents=True, exist_ok=True)
        return SqlForecastArchive(make_engine(f"sqlite:///{a}"))
    engine = engine_from_env(None, url_env=a.url_env,
                             password_env=a.password_env or a.url_env + "_PASSWORD",
                             credentials_env=a.credentials_env or a.url_env + "_CREDENTIALS")
    return SqlForecastArchive(engine, a.table)


def forecast_inputs(cfg):
    """``runtime.forecast_sources.ForecastInputs`` of a daemon config: its sources, budget
    and archive."""
    from prosumer_daemon.runtime.forecast_sources import ForecastInputs

    fc = cfg.forecasts
    return ForecastInputs(forecast_sources(cfg), archive=forecast_archive(cfg),
                          fetch_budget_s=fc.fetch_budget_s, fetch_horizon_h=fc.fetch_horizon_h)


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


def ven_channel_for(o, site_id: str, *, clock=None, state_dir: Path | None = None,
                    start: bool = True):
    """The OpenADR 3 VEN channel of a ``dso_openadr3`` block (``runtime.daemon_config``): the
    secret read from its file, the capacity limits' payload types plus the configured ones;
    ``clock`` (default: the wall clock) dates what the VEN receives."""
    from adapters.dso.openadr3.channel import (
        CallbackSettings,
        VenChannel,
        VenSettings,
        read_secret,
    )
    from adapters.dso.openadr3.mapping import DEFAULT_PAYLOAD_TYPES

    cb = o.callback
    settings = VenSettings(
        o.vtn_url, o.client_id, read_secret(o.client_secret_file), program=o.program,
        ven_name=o.ven_name, resource_name=o.resource_name, poll_s=o.poll_s,
        request_payload_types={**DEFAULT_PAYLOAD_TYPES, **o.request_payload_types},
        envelope_event=o.envelope_event, timeout_s=o.timeout_s, retries=o.retries,
        outbox_max=o.outbox_max,
        callback=None if cb is None else CallbackSettings(cb.listen, cb.port, cb.url))
    kw = {} if clock is None else {"clock": clock}
    return VenChannel(settings, site_id=site_id, state_dir=state_dir or Path(o.state_dir),
                      start=start, **kw)


def dso_channels(channel) -> list:
    """The channels behind ``channel`` (one, or a ``Channels``), in order."""
    if channel is None:
        return []
    return list(getattr(channel, "channels", [channel]))


def close_channels(cycle, flush_s: float | None = None) -> None:
    """Close the DSO channels of ``cycle`` that hold a worker (the OpenADR 3 VEN: it sends
    what its outbox holds for at most ``flush_s``, then keeps the rest on disk)."""
    stage = getattr(cycle, "envelope_stage", None)
    for ch in dso_channels(getattr(stage, "channel", None)):
        closer = getattr(ch, "close", None)
        if closer is not None:
            try:
                closer(flush_s)
            except Exception as err:  # closing is best effort
                cycle.log.warning("dso_channel_close_failed", error=str(err)[:300])


def flex_stage(site: SiteParams, mpc: MpcController, channel=None, *, site_id: str = "site",
               historian=None, state_path: Path | None = None,
               latest_path: Path | None = None) -> FlexStage:
    """The envelope phase with its DSO state file (``state_path``) and the latest envelope as a
    file (``latest_path``), both written atomically (``adapters.state_file``)."""
    from adapters.state_file import JsonStateFile

    return FlexStage(site, mpc, channel, site_id=site_id, historian=historian,
                     state=None if state_path is None else JsonStateFile(state_path),
                     latest=None if latest_path is None else JsonStateFile(latest_path, indent=1))
