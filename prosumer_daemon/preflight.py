"""``prosumer-daemon check --config DAEMON.yaml``: the read-only pre-flight of a deployment.

Validates every file the daemon reads (daemon config, site, historian mapping, point maps, EV
schedule, forecast table), reads the newest sample of every controller signal from the
historian, and connects to every field device **read-only** to verify every mapped point
against the device (OPC UA: node, DataType, ValueRank, access; Modbus: registers readable on the
unit id). Nothing is written anywhere. The result is one table (device, point, address/node,
type, value, unit, status) and a problem count; ``check`` exits non-zero on any problem.

Part of the composition root (it builds the real adapters, like ``app.py``; the import check
allows both). ``once --dry-run`` runs the same device checks before its dry cycle.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Iterable
from datetime import UTC, datetime, timedelta
from pathlib import Path

from adapters.errors import MapMismatch
from adapters.points import PointCheck, PointMap, load_point_map
from prosumer_daemon.errors import ProsumerError

FORECAST_COLUMNS = ("t_amb_c", "ghi_w_per_m2", "ci_g_per_kwh")


def read_forecast_table(path: Path):
    """The forecast table (``time_utc`` index in UTC, the weather and carbon columns)."""
    import pandas as pd

    from prosumer_daemon.errors import DataError

    try:
        table = pd.read_csv(path, index_col="time_utc", parse_dates=True)
        table.index = pd.DatetimeIndex(table.index, tz="UTC") if table.index.tz is None \
            else table.index.tz_convert("UTC")
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DataError(f"{path}: cannot read the forecast table: {err}") from err
    return table


def _file_row(what: str, path: Path | str, status: str = "ok", value=None) -> PointCheck:
    return PointCheck("file", what, str(path), "", value, "", status)


def _problem(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def check_forecast_table(path: Path, now_utc: datetime) -> PointCheck:
    import numpy as np

    try:
        table = read_forecast_table(path)
    except ProsumerError as err:
        return _file_row("forecast_table", path, _problem(err))
    missing = [c for c in FORECAST_COLUMNS if c not in table.columns]
    if missing:
        return _file_row("forecast_table", path, f"missing column(s) {', '.join(missing)} "
                         f"(has {', '.join(map(str, table.columns))})")
    if table.empty:
        return _file_row("forecast_table", path, "no rows")
    bad = [c for c in FORECAST_COLUMNS if not np.isfinite(table[c].to_numpy(float)).all()]
    if bad:
        return _file_row("forecast_table", path, f"non-finite values in {', '.join(bad)}")
    end = table.index.max().to_pydatetime()
    span = f"{table.index.min():%Y-%m-%dT%H:%MZ} … {end:%Y-%m-%dT%H:%MZ}"
    if end < now_utc + timedelta(hours=24):
        return _file_row("forecast_table", path, f"ends {end:%Y-%m-%dT%H:%MZ}: the next 24 h "
                         "are not covered (is the forecast job running?)", span)
    return _file_row("forecast_table", path, "ok", span)


def device_for(pm: PointMap):
    """The field-device adapter of a point map (OPC UA or Modbus)."""
    from adapters.modbus.device import ModbusDevice
    from adapters.opcua.device import OpcUaDevice

    return OpcUaDevice(pm) if pm.device.protocol == "opcua" else ModbusDevice(pm)


async def check_devices(maps: Iterable[PointMap]) -> list[PointCheck]:
    """Connect read-only to each device and verify its points (one row per point; a device that
    cannot be reached is one row)."""
    rows: list[PointCheck] = []
    for pm in maps:
        dev = device_for(pm)
        where = pm.device.endpoint or f"{pm.device.host}:{pm.device.port} unit {pm.device.unit_id}"
        try:
            rows += await dev.inspect()
        except MapMismatch as err:  # e.g. the namespace is not on the server
            rows += [PointCheck(pm.device.name, "(device)", where, "", None, "", p)
                     for p in err.problems]
        except Exception as err:
            rows.append(PointCheck(pm.device.name, "(device)", where, "", None, "",
                                   f"cannot connect: {type(err).__name__}: {_problem(err)}"))
        finally:
            with contextlib.suppress(Exception):  # closing is best effort
                await dev.close()
    return rows


def historian_url_problem(cfg, environ=None) -> str:
    """Why the production commands (``run``, ``once``, ``check``) must not start on this
    historian (empty when they may): no URL given explicitly (``$PROSUMER_HISTORIAN_URL`` or
    the mapping's ``connection.url``), or a SQLite URL naming a file that does not exist — a
    daemon on an empty historian would show "running" and never control anything. The embedded
    SQLite historian is ``demo``'s alone."""
    import os

    import sqlalchemy as sa

    from adapters.historian_sql import load_mapping

    env = os.environ if environ is None else environ
    c = load_mapping(cfg.historian).connection
    raw = env.get(c.url_env) or c.url
    if not raw:
        return (f"no historian URL: set ${c.url_env} (the unit reads /etc/prosumer-daemon/env) "
                f"or connection.url in {cfg.historian}; the embedded SQLite historian is for "
                "`prosumer-daemon demo` only")
    try:
        url = sa.make_url(raw)
    except sa.exc.ArgumentError:
        return ""  # engine_from_env names the bad URL (without its password)
    if url.get_backend_name() == "sqlite":
        db = url.database
        if db in (None, "", ":memory:") or (db.startswith("file:") and (
                "mode=memory" in db or db.split("?")[0] in ("file:", "file::memory:"))):
            return (f"the historian URL {url.render_as_string(hide_password=True)} is an "
                    "in-memory SQLite database: nothing is ever measured there")
        if db.startswith("file:"):  # an SQLite URI naming a file
            db = db[len("file:"):].split("?")[0]
        if not Path(db).is_absolute():
            return (f"the historian URL {url.render_as_string(hide_password=True)} names a "
                    "relative SQLite file (it would depend on the working directory): give an "
                    "absolute path, sqlite:////var/lib/…")
        if not Path(db).exists():
            return (f"the historian database {db} does not exist (the daemon never creates an "
                    "empty historian; is the path right?)")
    return ""


def require_historian_url(config: str | Path, environ=None) -> None:
    """``ConfigError`` naming the cause when ``historian_url_problem`` finds one."""
    from prosumer_daemon.errors import ConfigError
    from prosumer_daemon.runtime.daemon_config import load_daemon_config

    cfg = load_daemon_config(config)
    problem = historian_url_problem(cfg, environ)
    if problem:
        raise ConfigError(f"{cfg.historian}: {problem}", [(str(cfg.historian), problem)])


def check_historian(cfg, site, now_utc: datetime) -> list[PointCheck]:
    """The newest sample of every signal the cycle reads (one SELECT per table; read-only)."""
    from adapters.historian_sql import SqlHistorian, engine_for, load_mapping

    mapping = load_mapping(cfg.historian)
    c = mapping.connection
    problem = historian_url_problem(cfg)
    if problem:
        return [PointCheck("historian", "(connection)", "", "", None, "", problem)]
    try:
        engine = engine_for(c)
    except ProsumerError as err:
        return [PointCheck("historian", "(connection)", "", "", None, "", _problem(err))]
    from prosumer_daemon.runtime.cycle import state_signals

    signals = state_signals(site)
    hist = SqlHistorian(engine, mapping)
    try:
        samples = hist.latest(signals, now_utc)
    finally:
        engine.dispose()
    rows = []
    for name, s in samples.items():
        sig = mapping.signals.get(name)
        where = "" if sig is None else f"{sig.table}:{sig.tag or sig.column}"
        when = "" if s.t_utc is None else f" at {s.t_utc:%Y-%m-%dT%H:%MZ}"
        rows.append(PointCheck("historian", name, where, "", s.value,
                               "" if sig is None else (sig.unit or ""),
                               f"ok{when}" if s.ok else s.problem))
    return rows


def preflight(config: str | Path, now_utc: datetime | None = None, *,
              files_only: bool = False) -> list[PointCheck]:
    """Every row of ``check`` (files, historian, devices); rows whose status does not start
    with "ok" are problems. ``files_only`` (``check --files-only``): the configuration files
    alone — no historian, no device, and the data files written at run time (forecast table, EV
    schedule) only where they exist already."""
    from adapters.ev_schedule import EvSchedule
    from prosumer_daemon.config import check_site_config
    from prosumer_daemon.runtime.daemon_config import load_daemon_config

    now_utc = now_utc or datetime.now(UTC)
    try:
        cfg = load_daemon_config(config)
    except ProsumerError as err:
        return [_file_row("daemon config", config, _problem(err))]
    rows = [_file_row("daemon config", config)]
    site = None
    try:
        checked = check_site_config(cfg.site)
        site = checked.site
        rows.append(_file_row("site", cfg.site))
        rows += [_file_row("site", cfg.site, f"ok; warning: {w}") for w in checked.warnings]
    except ProsumerError as err:
        rows.append(_file_row("site", cfg.site, _problem(err)))
    from adapters.historian_sql import load_mapping

    try:
        load_mapping(cfg.historian)
        rows.append(_file_row("historian mapping", cfg.historian))
        mapping_ok = True
    except ProsumerError as err:
        rows.append(_file_row("historian mapping", cfg.historian, _problem(err)))
        mapping_ok = False
    maps = []
    for p in cfg.points:
        try:
            maps.append(load_point_map(p))
            rows.append(_file_row("point map", p))
        except ProsumerError as err:
            rows.append(_file_row("point map", p, _problem(err)))
    not_yet = "ok; not there yet (written at run time; not checked with --files-only)"
    if cfg.ev_schedule is not None and files_only and not cfg.ev_schedule.exists():
        rows.append(_file_row("ev_schedule", cfg.ev_schedule, not_yet))
    elif cfg.ev_schedule is not None:
        ev = EvSchedule(cfg.ev_schedule)
        sessions = ev.sessions()
        rows.append(_file_row("ev_schedule", cfg.ev_schedule, ev.last_error or "ok",
                              f"{len(sessions)} sessions"))
    if cfg.forecast_table is None:  # forecasts from the services of ``forecasts:`` only
        pass
    elif files_only and not cfg.forecast_table.exists():
        rows.append(_file_row("forecast_table", cfg.forecast_table, not_yet))
    else:
        rows.append(check_forecast_table(cfg.forecast_table, now_utc))
    if files_only:
        return rows
    if site is not None and mapping_ok:
        rows += check_historian(cfg, site, now_utc)
    rows += asyncio.run(check_devices(maps))
    return rows


def is_problem(row: PointCheck) -> bool:
    return not row.status.startswith("ok")


def table(rows: list[PointCheck]) -> str:
    """The rows as a fixed-width text table with a problem count."""
    head = ("device", "point", "address/node", "type", "value", "unit", "status")

    def value(v) -> str:
        if v is None:
            return "—"
        return f"{v:.6g}" if isinstance(v, float) else str(v)

    body = [(r.device, r.point, r.address, r.type, value(r.value), r.unit, r.status)
            for r in rows]
    widths = [min(max(len(h), *(len(b[i]) for b in body)) if body else len(h), 48)
              for i, h in enumerate(head[:-1])]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head[:-1], widths, strict=True)) + "  status"]
    for b in body:
        lines.append("  ".join(c[:w].ljust(w) for c, w in zip(b[:-1], widths, strict=True))
                     + "  " + b[-1])
    n = sum(is_problem(r) for r in rows)
    lines.append(f"{n} problem(s)" if n else "all checks passed")
    return "\n".join(lines)
