"""The daemon's own configuration file (``run``/``once --config FILE``): where everything is.

YAML, read and reported by the shared loader ``prosumer_daemon.yamlconfig`` (unknown and duplicate
keys refused, every problem as ``<yaml.path> (line N): <message> (got <value>)``); relative paths
are resolved against the file's folder::

    site: site.yaml                        # the site model (config/site.example.yaml)
    historian: historian.yaml              # historian mapping (config/historian.example.yaml)
    points: [plc-opcua.yaml, inverter-modbus.yaml]   # one point map per field device
    forecast_table: /var/lib/prosumer-daemon/forecasts.csv   # time_utc, t_amb_c, ghi_w_per_m2,
                                           # ci_g_per_kwh on 15 min (written by a fetch job)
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

Secrets are never here: database URL/password and PLC credentials come from the environment or
credential files (see the historian mapping and point maps). Touches: reads the YAML file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from pydantic import Field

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


class _Model(StrictModel):
    site: str
    historian: str
    points: list[str] = Field(min_length=1)
    forecast_table: str
    dso_folder: str | None = None
    status_file: str | None = None
    write_journal: str | None = None
    flex_state: str | None = None
    ev_schedule: str | None = None
    site_id: str = Field("site", min_length=1, max_length=64)
    solve_deadline_s: float = Field(120.0, gt=0, le=600)
    grace_s: float = Field(180.0, gt=0, le=900)
    dso_http: DsoHttpConfig | None = None


@dataclass(frozen=True)
class DaemonConfig:
    source: Path
    site: Path
    historian: Path
    points: tuple[Path, ...]
    forecast_table: Path
    dso_folder: Path | None
    status_file: Path | None
    site_id: str
    solve_deadline_s: float
    grace_s: float
    ev_schedule: Path | None = None
    write_journal: Path | None = None
    flex_state: Path | None = None
    dso_http: DsoHttpConfig | None = None  # site_tokens_file resolved (variables expanded)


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
    return DaemonConfig(path, p(m.site), p(m.historian), tuple(p(x) for x in m.points),
                        p(m.forecast_table), p(m.dso_folder), p(m.status_file), m.site_id,
                        m.solve_deadline_s, m.grace_s, p(m.ev_schedule), p(m.write_journal),
                        p(m.flex_state), http)
