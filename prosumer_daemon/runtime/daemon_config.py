"""The daemon's own configuration file (``run``/``once --config FILE``): where everything is.

YAML (pydantic, unknown keys rejected); relative paths are resolved against the file's folder::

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

Secrets are never here: database URL/password and PLC credentials come from the environment or
credential files (see the historian mapping and point maps). Touches: reads the YAML file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from prosumer_daemon.errors import ConfigError


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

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


def load_daemon_config(path: str | Path) -> DaemonConfig:
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: {err}", [(str(path), str(err))]) from err
    try:
        m = _Model.model_validate(raw)
    except ValidationError as err:
        problems = [(".".join(str(x) for x in e["loc"]) or "(top level)",
                     "unknown key" if e["type"] == "extra_forbidden" else e["msg"])
                    for e in err.errors()]
        raise ConfigError(f"{path}: " + "; ".join(f"{w}: {m}" for w, m in problems),
                          problems) from err
    base = path.resolve().parent

    def p(x: str | None) -> Path | None:
        return None if x is None else (Path(x) if Path(x).is_absolute() else base / x)

    return DaemonConfig(path, p(m.site), p(m.historian), tuple(p(x) for x in m.points),
                        p(m.forecast_table), p(m.dso_folder), p(m.status_file), m.site_id,
                        m.solve_deadline_s, m.grace_s, p(m.ev_schedule), p(m.write_journal),
                        p(m.flex_state))
