"""Virtual-experiment scenarios as data (YAML): the period, the configs, the twin's seed and the
forecast errors. Parsing and path resolution only; the experiment itself is in ``experiment``.

Shipped scenarios live in ``simulation/scenarios/<name>.yaml`` and are found by name; a path to a
user's own file works too. Relative config paths are resolved against the scenario file's folder,
then against the working directory.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import date, datetime, time, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from prosumer_daemon.errors import ConfigError
from prosumer_daemon.forecasting.builder import ForecastSettings

SHIPPED = Path(__file__).parent / "scenarios"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ForecastSettingsModel(_Strict):
    weather_sigma_t_c_per_sqrt_h: float = Field(0.4, ge=0)
    weather_sigma_ghi_rel_per_sqrt_h: float = Field(0.08, ge=0)
    weather_issue_every_h: float = Field(12.0, gt=0)
    carbon: str = Field("perfect", pattern="^(perfect|noisy)$")
    carbon_sigma_rel_per_sqrt_h: float = Field(0.03, ge=0)
    load_tau_h: float = Field(1.5, gt=0)


class ScenarioModel(_Strict):
    name: str
    description: str = ""
    timezone: str = "Europe/Zurich"
    start: date = Field(description="first day of the test period (local midnight)")
    days: int = Field(7, ge=1, le=60)
    history_start: date = Field(description="first day of the twin history (identification)")
    site: str
    twin: str
    seed: int = 0
    forecasts: ForecastSettingsModel = Field(default_factory=ForecastSettingsModel)
    identify: bool = True

    @field_validator("timezone")
    @classmethod
    def _tz(cls, v: str) -> str:
        try:
            ZoneInfo(v)
        except Exception as err:
            raise ValueError(f"unknown time zone {v!r}") from err
        return v


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    timezone: str
    start_utc: datetime
    end_utc: datetime
    history_start_utc: datetime
    site_path: Path
    twin_path: Path
    seed: int
    forecasts: ForecastSettings
    identify: bool

    @property
    def days(self) -> float:
        return (self.end_utc - self.start_utc).total_seconds() / 86400.0


def _local_midnight_utc(d: date, tz: str) -> datetime:
    return datetime.combine(d, time(0), tzinfo=ZoneInfo(tz)).astimezone(ZoneInfo("UTC"))


def _resolve(p: str, base: Path) -> Path:
    cand = Path(p)
    if cand.is_absolute():
        return cand
    for root in (base, Path.cwd()):
        if (root / cand).exists():
            return (root / cand).resolve()
    raise ConfigError(f"scenario: file {p!r} not found next to the scenario ({base}) or in the "
                      f"working directory ({Path.cwd()})")


def load_scenario(name_or_path: str, *, start: date | None = None, days: int | None = None,
                  seed: int | None = None) -> Scenario:
    """A shipped scenario by name or a YAML file; ``start``/``days``/``seed`` override it."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SHIPPED / f"{name_or_path}.yaml"
        if not path.exists():
            names = sorted(p.stem for p in SHIPPED.glob("*.yaml"))
            raise ConfigError(f"unknown scenario {name_or_path!r}; shipped: {', '.join(names)}")
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: {err}") from err
    try:
        m = ScenarioModel.model_validate(raw)
    except ValidationError as err:
        lines = [f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']} (got {e.get('input')!r})"
                 for e in err.errors()]
        raise ConfigError(f"{path}: " + "; ".join(lines)) from err
    d0 = start or m.start
    n_days = days or m.days
    if m.history_start >= d0:
        raise ConfigError(f"{path}: history_start {m.history_start} must be before start {d0}")
    start_utc = _local_midnight_utc(d0, m.timezone)
    return Scenario(
        name=m.name, description=m.description, timezone=m.timezone, start_utc=start_utc,
        end_utc=_local_midnight_utc(d0 + timedelta(days=n_days), m.timezone),
        history_start_utc=_local_midnight_utc(m.history_start, m.timezone),
        site_path=_resolve(m.site, path.parent), twin_path=_resolve(m.twin, path.parent),
        seed=m.seed if seed is None else seed,
        forecasts=ForecastSettings(**m.forecasts.model_dump()), identify=m.identify,
    )
