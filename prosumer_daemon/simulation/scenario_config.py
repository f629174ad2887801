"""Virtual-experiment scenarios as data (YAML): the period, the configs, the twin's seed and the
forecast errors. Parsing and path resolution only; the experiment itself is in ``experiment``.

Shipped scenarios live in ``simulation/scenarios/<name>.yaml`` and are found by name; a path to a
user's own file works too. Relative config paths are resolved against the scenario file's folder,
then against the working directory. The file is read and reported by the shared loader
``prosumer_daemon.yamlconfig`` (unknown and duplicate keys refused, every problem as
``<yaml.path> (line N): <message> (got <value>)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import date, datetime, time, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

from pydantic import Field, field_validator

from prosumer_daemon.errors import ConfigError
from prosumer_daemon.forecasting.builder import ForecastSettings
from prosumer_daemon.simulation.scenario_data import ScenarioData
from prosumer_daemon.yamlconfig import StrictModel, load

SHIPPED = Path(__file__).parent / "scenarios"
SUBJECT = "scenario"
#: the forecasts ``oracle:`` can make perfect for the realistic MPC
ORACLE_PARTS = ("weather", "pv", "load", "dhw", "ev")


class ForecastSettingsModel(StrictModel):
    weather_sigma_t_c_per_sqrt_h: float = Field(0.4, ge=0)
    weather_sigma_ghi_rel_per_sqrt_h: float = Field(0.08, ge=0)
    weather_issue_every_h: float = Field(12.0, gt=0)
    carbon: str = Field("perfect", pattern="^(perfect|noisy|history)$")
    carbon_sigma_rel_per_sqrt_h: float = Field(0.03, ge=0)
    load_tau_h: float = Field(1.5, gt=0)
    load_profile_days: int = Field(14, ge=0, le=60)
    dhw_model: str = Field("profile", pattern="^(week_ago|profile)$")
    dhw_profile_days: int = Field(21, ge=1, le=60)
    pv_model: str = Field("ghi", pattern="^(ghi|poa)$")


def _time_zone(v: str) -> str:
    try:
        ZoneInfo(v)
    except Exception as err:
        raise ValueError(f"unknown time zone {v!r}") from err
    return v


class ScenarioDataModel(StrictModel):
    """The scenario's own input tables (``scenario_data``); paths relative to the scenario."""

    weather: str
    carbon: str
    load: str
    hot_water: str
    ev_sessions: str | None = None
    timezone: str = "UTC"

    @field_validator("timezone")
    @classmethod
    def _tz(cls, v: str) -> str:
        return _time_zone(v)


class ScenarioModel(StrictModel):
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
    data: ScenarioDataModel | None = Field(
        None, description="own input tables; default: the shipped Nov–Dec 2021 reference data")
    oracle: list[str] = Field(
        default_factory=list,
        description="forecasts the realistic MPC takes from the truth (ablation: what each "
                    f"forecast costs); any of {', '.join(ORACLE_PARTS)}")

    @field_validator("oracle")
    @classmethod
    def _oracle(cls, v: list[str]) -> list[str]:
        bad = [x for x in v if x not in ORACLE_PARTS]
        if bad:
            raise ValueError(f"unknown oracle part(s) {', '.join(bad)} "
                             f"(choose from {', '.join(ORACLE_PARTS)})")
        return v

    @field_validator("timezone")
    @classmethod
    def _tz(cls, v: str) -> str:
        return _time_zone(v)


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
    data: ScenarioData | None = None  # None: the shipped reference data
    oracle: tuple[str, ...] = ()  # forecasts the realistic MPC takes from the truth

    @property
    def days(self) -> float:
        return (self.end_utc - self.start_utc).total_seconds() / 86400.0


def _local_midnight_utc(d: date, tz: str) -> datetime:
    return datetime.combine(d, time(0), tzinfo=ZoneInfo(tz)).astimezone(ZoneInfo("UTC"))


def _resolve(p: str, base: Path) -> Path | None:
    """An absolute path as it is, a relative one next to the scenario or in the working directory
    (None: in neither)."""
    cand = Path(p)
    if cand.is_absolute():
        return cand
    for root in (base, Path.cwd()):
        if (root / cand).exists():
            return (root / cand).resolve()
    return None


def load_scenario(name_or_path: str, *, start: date | None = None, days: int | None = None,
                  seed: int | None = None, oracle: tuple[str, ...] | None = None) -> Scenario:
    """A shipped scenario by name or a YAML file; ``start``/``days``/``seed``/``oracle``
    override it."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SHIPPED / f"{name_or_path}.yaml"
        if not path.exists():
            names = sorted(p.stem for p in SHIPPED.glob("*.yaml"))
            raise ConfigError(f"unknown scenario {name_or_path!r}; shipped: {', '.join(names)}")
    doc, m = load(path, ScenarioModel, SUBJECT)
    bad = sorted(set(oracle or ()) - set(ORACLE_PARTS))
    if bad:
        raise ConfigError(f"oracle: unknown part(s) {', '.join(bad)} "
                          f"(choose from {', '.join(ORACLE_PARTS)})")
    d0 = start or m.start
    n_days = days or m.days
    problems = []
    if m.history_start >= d0:
        problems.append(doc.at(("history_start",), f"must be before start ({d0})"))
    files = {key: _resolve(getattr(m, key), path.parent) for key in ("site", "twin")}
    where = f"next to the scenario ({path.parent}) or in the working directory ({Path.cwd()})"
    problems += [doc.at((key,), f"file not found {where}")
                 for key, found in files.items() if found is None]
    data = None
    if m.data is not None:
        tables = {key: _resolve(getattr(m.data, key), path.parent)
                  for key in ("weather", "carbon", "load", "hot_water", "ev_sessions")
                  if getattr(m.data, key) is not None}
        problems += [doc.at(("data", key), f"file not found {where}")
                     for key, found in tables.items() if found is None]
        if all(v is not None for v in tables.values()):
            data = ScenarioData(**tables, timezone=m.data.timezone)
    if problems:
        raise doc.error(SUBJECT, problems)
    start_utc = _local_midnight_utc(d0, m.timezone)
    return Scenario(
        name=m.name, description=m.description, timezone=m.timezone, start_utc=start_utc,
        end_utc=_local_midnight_utc(d0 + timedelta(days=n_days), m.timezone),
        history_start_utc=_local_midnight_utc(m.history_start, m.timezone),
        site_path=files["site"], twin_path=files["twin"],
        seed=m.seed if seed is None else seed,
        forecasts=ForecastSettings(**m.forecasts.model_dump()), identify=m.identify,
        data=data, oracle=tuple(m.oracle) if oracle is None else tuple(oracle),
    )
