"""The daemon's own configuration file (``run``/``once --config FILE``): where everything is.

YAML, read and reported by the shared loader ``prosumer_daemon.yamlconfig`` (unknown and duplicate
keys refused, every problem as ``<yaml.path> (line N): <message> (got <value>)``); relative paths
are resolved against the file's folder::

    site: site.yaml                        # the site model (config/site.example.yaml)
    historian: historian.yaml              # historian mapping (config/historian.example.yaml)
    points: [plc-opcua.yaml, inverter-modbus.yaml]   # one point map per field device
    forecast_table: /var/lib/prosumer-daemon/forecasts.csv   # time_utc, t_amb_c, ghi_w_per_m2,
                                           # ci_g_per_kwh on 15 min (written by a fetch job);
                                           # optional when `forecasts:` names other sources
    forecasts:                             # optional: weather and carbon from services
      weather:                             # source: open-meteo | table
        source: open-meteo
        latitude: 47.40
        longitude: 8.61
        pv_arrays: [{name: roof, tilt_deg: 30, azimuth_deg: 0}]   # Open-Meteo angles
        refresh_min: 60                    # ask again after (a failed fetch: every cycle)
        max_age_h: 6                       # older: the inputs are degraded (climatology)
      carbon:                              # source: electricity-maps | table
        source: electricity-maps
        zone: CH
        token_file: ${CREDENTIALS_DIRECTORY}/electricitymaps-token
        emission_factor_type: lifecycle    # or direct: as the scenario data
        refresh_min: 15
        max_age_h: 3                       # older: history profile + persistence
      fetch_budget_s: 10                   # the most a cycle waits on all services together
      archive: /var/lib/prosumer-daemon/forecasts.sqlite   # every issued forecast (SQLite
                                           # file), or {url_env: VAR} for PostgreSQL
    dso_folder: /var/lib/prosumer-daemon/dso   # optional: file channel for envelopes/requests
    ev_schedule: /var/lib/prosumer-daemon/ev.csv  # optional: the driver's plan (arrival_utc,
                                           # departure_utc[,trip_kwh]); without it the EV is
                                           # never planned as connected
    status_file: /run/prosumer-daemon/status.json
    write_journal: /var/lib/prosumer-daemon/write-journal.json   # optional, recommended: notes
                                           # each write batch so a batch a killed process left
                                           # half applied is flagged after the restart; must be
                                           # on persistent storage (/run is emptied on stop)
    flex_state: /var/lib/prosumer-daemon/flex-state.json   # optional, recommended with a DSO
                                           # channel: accepted requests survive a restart
    site_id: building-1
    solve_deadline_s: 120
    grace_s: 180
    dso_http:                              # optional: the DSO HTTP API, served by `run`
      listen: 127.0.0.1                    # the address to bind (a LAN address for a DSO)
      port: 8787
      site_tokens_file: ${CREDENTIALS_DIRECTORY}/dso-tokens   # systemd LoadCredential=
      max_pending: 1000                    # requests queued between two cycles (429 beyond)
      max_pending_bytes: 16000000          # … and their bytes
      max_body_bytes: 256000               # one request body (413 beyond)
      docs: false                          # /openapi.json and /docs (token required) on/off
    dso_openadr3:                          # optional: the DSO over OpenADR 3.1.0 (the VEN)
      vtn_url: https://vtn.dso.example/openadr3/3.1.0
      client_id: building-1
      client_secret_file: ${CREDENTIALS_DIRECTORY}/openadr3-secret   # LoadCredential=
      program: flex-zurich-north           # the program, by programName
      ven_name: building-1                 # registered (idempotently) by name
      resource_name: building-1-grid-connection
      poll_s: 60                           # GET /events every poll_s
      request_payload_types:               # event payload type → request kind
        IMPORT_CAPACITY_LIMIT: IMPORT_LIMIT
        EXPORT_CAPACITY_LIMIT: EXPORT_LIMIT
        X_FLEX_POWER_TARGET: POWER
      envelope_event: null                 # the envelope event's eventName (null: the event
                                           # whose reportDescriptors ask for BASELINE and
                                           # that carries no request)
      state_dir: /var/lib/prosumer-daemon/openadr3   # outbox and seen events (default:
                                           # beside flex_state)
      callback:                            # optional: webhook subscription (polling stays)
        listen: 0.0.0.0
        port: 8790
        url: http://192.168.10.5:8790/openadr3/notify
    status_page:                           # optional: the operator's page (/status) and /metrics
      access: loopback                     # loopback: clients on 127.0.0.1/::1 only; token: an
                                           # operator token (bearer or the page's login)
      operator_tokens_file: ${CREDENTIALS_DIRECTORY}/operator-tokens   # access: token
      listen: 127.0.0.1                    # without dso_http only (with it, the page is on the
      port: 8788                           # DSO API's server)

Secrets are never here: database URL/password and PLC credentials come from the environment or
credential files (see the historian mapping and point maps). Touches: reads the YAML file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from prosumer_daemon.yamlconfig import StrictModel, load

SUBJECT = "daemon configuration"


class DsoHttpConfig(StrictModel):
    """The DSO HTTP API of ``run`` (``adapters/dso/http_api.py``)."""

    listen: str = Field("127.0.0.1", min_length=1)
    port: int = Field(8787, ge=0, le=65535)  # 0: any free port (tests)
    site_tokens_file: str = Field(min_length=1)
    max_pending: int = Field(1000, ge=1, le=100_000)
    max_pending_bytes: int = Field(16_000_000, ge=1_000, le=1_000_000_000)
    max_body_bytes: int = Field(256_000, ge=1_000, le=10_000_000)
    docs: bool = False


class CallbackConfig(StrictModel):
    """``dso_openadr3.callback``: where the VEN listens for the VTN's webhook notifications."""

    listen: str = Field("127.0.0.1", min_length=1)
    port: int = Field(ge=1, le=65535)
    url: str = Field(pattern=r"^https?://[^\s]+$", max_length=8000)


class DsoOpenadr3Config(StrictModel):
    """The DSO over OpenADR 3.1.0: the building as a VEN (``adapters/dso/openadr3``)."""

    vtn_url: str = Field(pattern=r"^https?://[^\s]+$", max_length=2000)
    client_id: str = Field(min_length=1, max_length=4096)
    client_secret_file: str = Field(min_length=1)
    program: str = Field(min_length=1, max_length=128)
    ven_name: str = Field(min_length=1, max_length=128)
    resource_name: str = Field(min_length=1, max_length=128)
    poll_s: float = Field(60.0, ge=0.2, le=3600)
    request_payload_types: dict[str, Literal["POWER", "IMPORT_LIMIT", "EXPORT_LIMIT"]] = Field(
        default_factory=lambda: {"IMPORT_CAPACITY_LIMIT": "IMPORT_LIMIT",
                                 "EXPORT_CAPACITY_LIMIT": "EXPORT_LIMIT"},
        min_length=1, max_length=16)
    envelope_event: str | None = Field(None, min_length=1, max_length=128)
    state_dir: str | None = Field(None, min_length=1)
    timeout_s: float = Field(5.0, gt=0, le=60)
    retries: int = Field(2, ge=0, le=5)
    outbox_max: int = Field(5000, ge=10, le=1_000_000)
    callback: CallbackConfig | None = None

    @model_validator(mode="after")
    def _payload_type_names(self):
        for name in self.request_payload_types:
            if not 1 <= len(name) <= 128 or not name.strip() or name != name.strip():
                raise ValueError(f"request_payload_types: {name!r} is not a payload type name "
                                 "(1 to 128 characters, no surrounding spaces)")
        return self


class _SourceConfig(StrictModel):
    """What every forecast source has: when to ask again and how old its forecast may get."""

    refresh_min: float = Field(gt=0, le=24 * 60)
    max_age_h: float = Field(gt=0, le=72)
    timeout_s: float = Field(5.0, gt=0, le=60)
    retries: int = Field(2, ge=0, le=5)
    base_url: str | None = Field(None, pattern=r"^https?://[^\s]+$")
    path: str | None = None  # source table: the CSV (default: forecast_table)


class PvArrayConfig(StrictModel):
    name: str = Field(min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_-]+$")
    tilt_deg: float = Field(ge=0, le=90)
    azimuth_deg: float = Field(ge=-180, le=180)  # Open-Meteo: 0 south, -90 east, 90 west


class WeatherSourceConfig(_SourceConfig):
    """``forecasts.weather``: Open-Meteo (``latitude``, ``longitude`` required) or the table."""

    source: Literal["open-meteo", "table"]
    refresh_min: float = Field(60.0, gt=0, le=24 * 60)
    max_age_h: float = Field(6.0, gt=0, le=72)
    latitude: float | None = Field(None, ge=-90, le=90)
    longitude: float | None = Field(None, ge=-180, le=180)
    resolution: Literal["auto", "minutely_15", "hourly"] = "auto"
    models: str | None = Field(None, min_length=1)
    pv_arrays: list[PvArrayConfig] = Field(default_factory=list, max_length=8)
    climatology_days: int = Field(7, ge=1, le=7)

    @model_validator(mode="after")
    def _needs(self):
        if self.source == "open-meteo" and (self.latitude is None or self.longitude is None):
            raise ValueError("source open-meteo needs latitude and longitude")
        return self


class CarbonSourceConfig(_SourceConfig):
    """``forecasts.carbon``: Electricity Maps (``zone``, ``token_file`` required) or the
    table."""

    source: Literal["electricity-maps", "table"]
    refresh_min: float = Field(15.0, gt=0, le=24 * 60)
    max_age_h: float = Field(3.0, gt=0, le=72)
    zone: str | None = Field(None, min_length=1, max_length=32)
    token_file: str | None = Field(None, min_length=1)
    emission_factor_type: Literal["lifecycle", "direct"] = "lifecycle"
    history: bool = True  # also read the last 24 h (the fallback's memory)
    profile_days: int = Field(3, ge=1, le=7)
    fallback_ci_g_per_kwh: float | None = Field(None, ge=0, le=2000)

    @model_validator(mode="after")
    def _needs(self):
        if self.source == "electricity-maps" and (self.zone is None or self.token_file is None):
            raise ValueError("source electricity-maps needs zone and token_file (the token "
                             "itself never goes into YAML)")
        return self


class ArchiveConfig(StrictModel):
    """``forecasts.archive`` as a mapping: a database URL from the environment (PostgreSQL)."""

    url_env: str = Field(pattern=r"^[A-Z_][A-Z0-9_]*$")
    password_env: str | None = Field(None, pattern=r"^[A-Z_][A-Z0-9_]*$")
    credentials_env: str | None = Field(None, pattern=r"^[A-Z_][A-Z0-9_]*$")
    table: str = Field("prosumer_forecasts", pattern=r"^[A-Za-z_][A-Za-z0-9_]*$")


class ForecastsConfig(StrictModel):
    """``forecasts:`` — where weather and carbon intensity come from
    (``runtime.forecast_sources``)."""

    weather: WeatherSourceConfig = WeatherSourceConfig(source="table")
    carbon: CarbonSourceConfig = CarbonSourceConfig(source="table")
    fetch_budget_s: float = Field(10.0, gt=0, le=25)  # < the cycle's 30-s forecast deadline
    fetch_horizon_h: float = Field(48.0, ge=24, le=168)
    archive: str | ArchiveConfig | None = None


class StatusPageConfig(StrictModel):
    """The operator's status page and ``/metrics`` (``adapters/http_status``)."""

    access: Literal["loopback", "token"] = "loopback"
    operator_tokens_file: str | None = Field(None, min_length=1)
    listen: str = Field("127.0.0.1", min_length=1)
    port: int = Field(8788, ge=0, le=65535)  # 0: any free port (tests)


class _Model(StrictModel):
    site: str
    historian: str
    points: list[str] = Field(min_length=1)
    forecast_table: str | None = None
    forecasts: ForecastsConfig | None = None
    dso_folder: str | None = None
    status_file: str | None = None
    write_journal: str | None = None
    flex_state: str | None = None
    ev_schedule: str | None = None
    site_id: str = Field("site", min_length=1, max_length=64)
    solve_deadline_s: float = Field(120.0, gt=0, le=600)
    grace_s: float = Field(180.0, gt=0, le=900)
    dso_http: DsoHttpConfig | None = None
    dso_openadr3: DsoOpenadr3Config | None = None
    status_page: StatusPageConfig | None = None


@dataclass(frozen=True)
class DaemonConfig:
    source: Path
    site: Path
    historian: Path
    points: tuple[Path, ...]
    forecast_table: Path | None
    dso_folder: Path | None
    status_file: Path | None
    site_id: str
    solve_deadline_s: float
    grace_s: float
    ev_schedule: Path | None = None
    write_journal: Path | None = None
    flex_state: Path | None = None
    dso_http: DsoHttpConfig | None = None  # site_tokens_file resolved (variables expanded)
    # where weather and carbon come from; paths resolved (``forecasts`` absent: both from
    # ``forecast_table``, the table source)
    forecasts: ForecastsConfig = ForecastsConfig()
    status_page: StatusPageConfig | None = None  # operator_tokens_file resolved likewise
    # client_secret_file resolved likewise, state_dir resolved (default: beside flex_state)
    dso_openadr3: DsoOpenadr3Config | None = None


def load_daemon_config(path: str | Path) -> DaemonConfig:
    """Read and validate the daemon YAML file; ``ConfigError`` lists every problem."""
    path = Path(path)
    doc, m = load(path, _Model, SUBJECT)
    base = path.resolve().parent

    def p(x: str | None) -> Path | None:
        return None if x is None else (Path(x) if Path(x).is_absolute() else base / x)

    http = m.dso_http
    if http is not None:
        tokens = os.path.expandvars(http.site_tokens_file)
        if "$" in tokens:
            raise doc.error(SUBJECT, [doc.at(
                ("dso_http", "site_tokens_file"), "names an environment variable that is not set "
                "(under systemd, CREDENTIALS_DIRECTORY comes with LoadCredential=)")])
        http = http.model_copy(update={"site_tokens_file": str(p(tokens))})
    forecasts = _forecasts(doc, m, p)
    return DaemonConfig(path, p(m.site), p(m.historian), tuple(p(x) for x in m.points),
                        p(m.forecast_table), p(m.dso_folder), p(m.status_file), m.site_id,
                        m.solve_deadline_s, m.grace_s, p(m.ev_schedule), p(m.write_journal),
                        p(m.flex_state), http, forecasts,
                        status_page=_status_page(doc, m, p),
                        dso_openadr3=_openadr3(doc, m, p))


def _openadr3(doc, m: _Model, p) -> DsoOpenadr3Config | None:
    """``dso_openadr3`` with the secret file (variables expanded) and the state folder
    resolved; ConfigError naming the key when a variable is unset or no state folder can be
    told."""
    o = m.dso_openadr3
    if o is None:
        return None
    problems = []
    secret = os.path.expandvars(o.client_secret_file)
    if "$" in secret:
        problems.append(doc.at(("dso_openadr3", "client_secret_file"), "names an environment "
                               "variable that is not set (under systemd, CREDENTIALS_DIRECTORY "
                               "comes with LoadCredential=)"))
    state = o.state_dir
    if state is None and m.flex_state is not None:
        state = str(p(m.flex_state).parent / "openadr3")
    if state is None:
        problems.append(doc.at(("dso_openadr3",), "needs state_dir (where the outbox of reports "
                               "is kept across restarts) or a flex_state beside which it goes"))
    if problems:
        raise doc.error(SUBJECT, problems)
    return o.model_copy(update={"client_secret_file": str(p(secret)), "state_dir": str(p(state))})


def _status_page(doc, m: _Model, p) -> StatusPageConfig | None:
    """``status_page`` checked against ``access`` and ``dso_http``, its token file resolved."""
    page = m.status_page
    if page is None:
        return None
    problems = []
    if page.access == "token" and page.operator_tokens_file is None:
        problems.append(doc.at(("status_page", "access"), "access: token needs "
                               "status_page.operator_tokens_file (an operator token file)"))
    if page.access == "loopback" and page.operator_tokens_file is not None:
        problems.append(doc.at(("status_page", "operator_tokens_file"), "is used only with "
                               "access: token (loopback access takes no token)"))
    if m.dso_http is not None:
        for key in sorted({"listen", "port"} & page.model_fields_set):
            problems.append(doc.at(("status_page", key), "the status page is served by the "
                                   "DSO API's server (dso_http.listen/port) when dso_http is "
                                   "set: remove it"))
    tokens = page.operator_tokens_file
    if tokens is not None:
        tokens = os.path.expandvars(tokens)
        if "$" in tokens:
            problems.append(doc.at(
                ("status_page", "operator_tokens_file"), "names an environment variable that "
                "is not set (under systemd, CREDENTIALS_DIRECTORY comes with LoadCredential=)"))
    if problems:
        raise doc.error(SUBJECT, problems)
    return page if tokens is None else page.model_copy(
        update={"operator_tokens_file": str(p(tokens))})


def _forecasts(doc, m: _Model, p) -> ForecastsConfig:
    """``forecasts`` with every path resolved: a table source's ``path`` (default
    ``forecast_table``), the Electricity Maps ``token_file`` (variables expanded) and a SQLite
    ``archive`` file; ConfigError naming the key when a table source has no table."""
    if m.forecasts is None and m.forecast_table is None:
        raise doc.error(SUBJECT, [doc.at(("forecast_table",), "is required unless a "
                                         "forecasts: section names the weather and carbon "
                                         "sources")])
    fc = m.forecasts or ForecastsConfig()
    problems = []
    out = {}
    for key in ("weather", "carbon"):
        src = getattr(fc, key)
        upd = {}
        if src.source == "table":
            where = src.path or m.forecast_table
            if where is None:
                problems.append(doc.at(("forecasts", key, "source"),
                                       f"the table source needs forecast_table or "
                                       f"forecasts.{key}.path"))
                continue
            upd["path"] = str(p(where))
        if getattr(src, "token_file", None):
            token = os.path.expandvars(src.token_file)
            if "$" in token:
                problems.append(doc.at(("forecasts", key, "token_file"),
                                       "names an environment variable that is not set (under "
                                       "systemd, CREDENTIALS_DIRECTORY comes with "
                                       "LoadCredential=)"))
                continue
            upd["token_file"] = str(p(token))
        out[key] = src.model_copy(update=upd)
    if problems:
        raise doc.error(SUBJECT, problems)
    archive = fc.archive
    if isinstance(archive, str):
        archive = str(p(archive))
    return fc.model_copy(update={**out, "archive": archive})
