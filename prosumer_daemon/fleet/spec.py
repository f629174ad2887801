"""The fleet specification: YAML → validated models → a ``FleetPlan`` (every building resolved).

A fleet file (``config/fleet.example.yaml`` documents every key) holds the period every building
is simulated over, the controllers (those of ``simulate --compare``), the instants whose
envelopes are aggregated, the base site and twin configurations the buildings are derived from,
an explicit list of ``buildings`` and/or a seeded ``generator`` that draws them from
distributions. Read and reported by the shared loader ``prosumer_daemon.yamlconfig``: unknown
and duplicate keys refused, every problem at once as ``<yaml.path> (line N): <message> (got
<value>)``. Checks across sections (ids unique, the generator's distributions inside each
field's range, the instants inside the test period, the period inside the shipped data) run once
every field is valid.

A generated building's parameters depend only on the fleet seed and its index (one
``numpy`` generator per building), so adding buildings never changes the earlier ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import date, datetime, time, timedelta
from pathlib import Path
from typing import Annotated, Any, Literal
from zoneinfo import ZoneInfo

import numpy as np
from pydantic import (
    AfterValidator,
    BeforeValidator,
    Field,
    StrictBool,
    ValidationError,
    create_model,
    model_validator,
)

from prosumer_daemon.yamlconfig import (
    Problem,
    StrictModel,
    YamlDocument,
    check_timezone,
    pydantic_message,
    read_yaml,
    validate,
    yaml_path,
)

SUBJECT = "fleet specification"
CONTROLLERS = ("mpc", "baseline", "selfconsumption", "perfect")
#: the shipped reference tables (``simulation.reference_data``): hot-water draws from
#: 2021-11-01 local; the last day kept free for one horizon and the tables' margin
DATA_FIRST_DAY = date(2021, 11, 2)
DATA_LAST_DAY = date(2021, 12, 29)
ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"


# ------------------------------------------------------------------------------------ buildings

class BuildingData(StrictModel):
    """A building's own input tables (``scenario_data`` formats), replacing the generated ones;
    paths relative to the fleet file."""

    weather: str | None = None
    carbon: str | None = None
    load: str | None = None
    hot_water: str | None = None
    ev_sessions: str | None = None
    timezone: Annotated[str, AfterValidator(check_timezone)] = "UTC"


class BuildingSpec(StrictModel):
    """One building as a variation of the base site and twin (defaults: the base building)."""

    id: str = Field(pattern=ID_PATTERN)
    rooms: int = Field(3, ge=1, le=30, description="rooms, each a copy of a base room in turn")
    size_scale: float = Field(1.0, gt=0.2, le=5, description="room size: capacities, panels, "
                              "glazing and internal gains scale with it")
    insulation_scale: float = Field(1.0, ge=0.2, le=5, description="heat-loss coefficients "
                                    "to outdoors × this (per unit of size)")
    glazing_scale: float = Field(1.0, ge=0, le=5, description="glazing aperture × this")
    heat_pump_kw_th: float | None = Field(None, gt=0, le=200, description="space-heating heat "
                                          "pump, thermal [kW]; default 2 kW per room × size")
    tank_l: float = Field(300.0, ge=50, le=2000, description="DHW tank volume [L]")
    battery_kwh: float = Field(17.5, ge=0, le=200, description="0: no battery")
    battery_kw: float | None = Field(None, gt=0, le=100, description="charge/discharge limit; "
                                     "default capacity × 5/17.5, at least 1 kW")
    ev: StrictBool = Field(True, description="an EV with the shipped sessions (shifted)")
    ev_capacity_kwh: float = Field(50.0, gt=0, le=200)
    ev_kw: float = Field(7.0, gt=0, le=50)
    ev_shift_h: float = Field(0.0, ge=-12, le=12, description="sessions moved by this [h]")
    ev_trip_scale: float = Field(1.0, ge=0, le=3, description="energy driven × this")
    pv_kwp: float = Field(10.0, ge=0, le=100)
    pv_azimuth_deg: float = Field(180.0, ge=0, lt=360)
    pv_tilt_deg: float = Field(30.0, ge=0, le=90)
    load_scale: float = Field(1.0, gt=0, le=10, description="uncontrolled load × this")
    load_shift_h: float = Field(0.0, ge=-12, le=12, description="load profile moved by this")
    hot_water_scale: float = Field(1.0, ge=0, le=10, description="hot-water draws × this "
                                   "(occupants)")
    hot_water_shift_h: float = Field(0.0, ge=-12, le=12)
    window_events: StrictBool = Field(True, description="the base twin's scheduled window "
                                      "openings, on every room copied from their room")
    seed: int | None = Field(None, description="twin and forecast seed (default from the "
                             "fleet seed and the building's index)")
    data: BuildingData | None = None


#: the fields a generator may draw (every parameter of a building but its id, seed and data)
DRAWN = tuple(n for n in BuildingSpec.model_fields if n not in ("id", "seed", "data"))
_INT_FIELDS = {"rooms"}
_BOOL_FIELDS = {"ev", "window_events"}


class Dist(StrictModel):
    """A distribution to draw one parameter from: exactly one of ``uniform: [lo, hi]``,
    ``normal: [mean, std]`` (with ``clip: [lo, hi]``), ``integers: [lo, hi]`` (inclusive),
    ``choice: [...]`` (optional ``weights``) or ``bernoulli: p`` (true with probability p).
    ``round_to``: the draw rounded to a multiple of this."""

    uniform: tuple[float, float] | None = None
    normal: tuple[float, float] | None = None
    clip: tuple[float, float] | None = None
    integers: tuple[int, int] | None = None
    choice: list[StrictBool | int | float] | None = Field(None, min_length=1)
    weights: list[Annotated[float, Field(ge=0)]] | None = None
    bernoulli: float | None = Field(None, ge=0, le=1)
    round_to: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _one(self) -> Dist:
        kinds = [k for k in ("uniform", "normal", "integers", "choice", "bernoulli")
                 if getattr(self, k) is not None]
        if len(kinds) != 1:
            raise ValueError("give exactly one of uniform, normal, integers, choice, bernoulli"
                             + (f" (got {', '.join(kinds)})" if kinds else ""))
        for k in ("uniform", "integers", "clip"):
            v = getattr(self, k)
            if v is not None and v[1] < v[0]:
                raise ValueError(f"{k} needs [lo, hi] with lo ≤ hi")
        if self.normal is not None:
            if self.clip is None:
                raise ValueError("a normal draw needs clip: [lo, hi] (the field's range)")
            if self.normal[1] < 0:
                raise ValueError("normal needs [mean, std] with std ≥ 0")
        if self.weights is not None:
            if self.choice is None or len(self.weights) != len(self.choice):
                raise ValueError("weights needs a choice of the same length")
            if sum(self.weights) <= 0:
                raise ValueError("weights must not all be 0")
        return self

    def support(self) -> list[Any]:
        """The extreme values a draw can take (to check them against the field's range)."""
        if self.uniform is not None:
            return [self._round(v) for v in self.uniform]
        if self.normal is not None:
            return [self._round(v) for v in self.clip]
        if self.integers is not None:
            return list(self.integers)
        if self.choice is not None:
            return list(self.choice)
        return [True, False]

    def _round(self, v: float) -> float:
        return float(round(v / self.round_to) * self.round_to) if self.round_to else float(v)

    def draw(self, rng: np.random.Generator) -> Any:
        if self.uniform is not None:
            v = rng.uniform(*self.uniform)
        elif self.normal is not None:
            v = float(np.clip(rng.normal(*self.normal), *self.clip))
        elif self.integers is not None:
            return int(rng.integers(self.integers[0], self.integers[1] + 1))
        elif self.choice is not None:
            p = None
            if self.weights is not None:
                w = np.asarray(self.weights, float)
                p = w / w.sum()
            return self.choice[int(rng.choice(len(self.choice), p=p))]
        else:
            return bool(rng.random() < self.bernoulli)
        v = self._round(v)
        if self.uniform is not None:  # rounding stays inside the range
            v = float(np.clip(v, *self.uniform))
        elif self.normal is not None:
            v = float(np.clip(v, *self.clip))
        return v


def _draw(v: Any) -> Any:
    """A plain value or a distribution mapping (one message, not one per union branch)."""
    if v is None or isinstance(v, bool | int | float | Dist):
        return v
    if isinstance(v, dict):
        try:
            return Dist.model_validate(v)
        except ValidationError as err:
            raise ValueError("; ".join(
                (f"{yaml_path(tuple(e['loc']))}: " if e["loc"] else "")
                + pydantic_message(e, Dist) for e in err.errors())) from None
    raise ValueError("must be a value or a distribution {uniform | normal | integers | choice "
                     "| bernoulli: …}")


Draw = Annotated[Any, BeforeValidator(_draw)]

GeneratorFields = create_model(
    "GeneratorFields", __base__=StrictModel,
    **{name: (Draw, None) for name in DRAWN},
)


class GeneratorSpec(GeneratorFields):
    """``count`` buildings ``<id_prefix>-0001`` … drawn from the distributions given (a plain
    value: every building the same; a field left out: the base building's)."""

    count: int = Field(ge=1, le=100_000)
    id_prefix: str = Field("b", pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,40}$")


# --------------------------------------------------------------------------------------- fleet

class PeriodSpec(StrictModel):
    start: date = Field(description="first day of the test period (local midnight)")
    days: int = Field(1, ge=1, le=60)
    history_days: int = Field(7, ge=1, le=28, description="twin history before start "
                              "(identification)")
    timezone: Annotated[str, AfterValidator(check_timezone)] = "Europe/Zurich"


class BaseSpec(StrictModel):
    site: str = "site.example.yaml"
    twin: str = "twin.example.yaml"


class FleetSpec(StrictModel):
    name: str = Field(pattern=ID_PATTERN)
    description: str = ""
    seed: int = 0
    period: PeriodSpec
    controllers: list[Literal["mpc", "baseline", "selfconsumption", "perfect"]] = Field(
        default_factory=lambda: list(CONTROLLERS), min_length=1)
    envelope_at: list[str] = Field(default_factory=list, description='local "HH:MM" on the '
                                   'first test day or "YYYY-MM-DDTHH:MM"')
    identify: StrictBool = True
    base: BaseSpec = Field(default_factory=BaseSpec)
    buildings: list[BuildingSpec] = Field(default_factory=list)
    generator: GeneratorSpec | None = None


# -------------------------------------------------------------------------------- the plan

@dataclass(frozen=True)
class FleetPlan:
    """A validated fleet with every building resolved (``load_fleet``)."""

    name: str
    description: str
    seed: int
    start: date
    days: int
    history_start: date
    timezone: str
    controllers: tuple[str, ...]
    instants_utc: tuple[datetime, ...]
    identify: bool
    base_site: Path
    base_twin: Path
    buildings: tuple[BuildingSpec, ...]
    source: Path

    @property
    def start_utc(self) -> datetime:
        return local_midnight_utc(self.start, self.timezone)

    @property
    def end_utc(self) -> datetime:
        return local_midnight_utc(self.start + timedelta(days=self.days), self.timezone)

    @property
    def history_start_utc(self) -> datetime:
        return local_midnight_utc(self.history_start, self.timezone)


def local_midnight_utc(d: date, tz: str) -> datetime:
    return datetime.combine(d, time(0), tzinfo=ZoneInfo(tz)).astimezone(ZoneInfo("UTC"))


def _resolve(p: str, base: Path) -> Path | None:
    cand = Path(p)
    if cand.is_absolute():
        return cand if cand.exists() else None
    for root in (base, Path.cwd()):
        if (root / cand).exists():
            return (root / cand).resolve()
    return None


def generated(gen: GeneratorSpec, fleet_seed: int) -> list[BuildingSpec]:
    """The generator's buildings: building ``i`` from its own generator seeded by
    ``(fleet_seed, i)``; fields drawn in a fixed order."""
    width = max(4, len(str(gen.count)))
    out = []
    for i in range(gen.count):
        rng = np.random.default_rng([fleet_seed, i])
        values: dict[str, Any] = {}
        for name in DRAWN:
            v = getattr(gen, name)
            if isinstance(v, Dist):
                v = v.draw(rng)
            if v is None:
                continue
            if name in _INT_FIELDS:
                v = int(round(v))
            values[name] = v
        out.append(BuildingSpec(id=f"{gen.id_prefix}-{i + 1:0{width}d}", **values))
    return out


def _generator_problems(doc: YamlDocument, gen: GeneratorSpec) -> list[Problem]:
    """Each distribution's extremes must be legal values of its field."""
    problems = []
    for name in DRAWN:
        v = getattr(gen, name)
        if v is None:
            continue
        values = v.support() if isinstance(v, Dist) else [v]
        for x in values:
            if name in _BOOL_FIELDS and not isinstance(x, bool):
                problems.append(doc.at(("generator", name), "needs true/false values "
                                       "(a plain value, choice or bernoulli)"))
                break
            if name in _INT_FIELDS and not isinstance(x, bool):
                x = int(round(x))
            try:
                BuildingSpec.model_validate({"id": "x", name: x})
            except ValidationError as err:
                msg = err.errors()[0]["msg"].removeprefix("Value error, ")
                where = ("generator", name)
                problems.append(doc.at(where, f"the draws reach {x!r}: {msg}"))
                break
    return problems


def _instant(text: str, first_day: date, tz: str) -> datetime:
    """``HH:MM`` (on ``first_day``) or ``YYYY-MM-DDTHH:MM`` local → aware UTC."""
    s = text.strip()
    try:
        if "T" in s or len(s) > 5:
            t = datetime.fromisoformat(s)
            if t.tzinfo is not None:
                raise ValueError
        else:
            hh, mm = s.split(":")
            t = datetime.combine(first_day, time(int(hh), int(mm)))
    except ValueError:
        raise ValueError('must be a local "HH:MM" or "YYYY-MM-DDTHH:MM" without offset') from None
    return t.replace(tzinfo=ZoneInfo(tz)).astimezone(ZoneInfo("UTC"))


def plan_from(doc: YamlDocument, spec: FleetSpec, source: Path, *, days: int | None = None,
              controllers: tuple[str, ...] | None = None) -> FleetPlan:
    """The resolved plan of a valid spec; ``days``/``controllers`` override the file's."""
    problems: list[Problem] = []
    per = spec.period
    n_days = days or per.days
    ctl = tuple(controllers) if controllers else tuple(spec.controllers)
    bad = [c for c in ctl if c not in CONTROLLERS]
    if bad:
        problems.append(doc.at(("controllers",), f"unknown controller(s) {', '.join(bad)} "
                               f"(choose from {', '.join(CONTROLLERS)})", list(ctl)))
    if len(set(ctl)) != len(ctl):
        problems.append(doc.at(("controllers",), "a controller is named twice", list(ctl)))
    history_start = per.start - timedelta(days=per.history_days)
    buildings = list(spec.buildings)
    if spec.generator is not None:
        problems += _generator_problems(doc, spec.generator)
        if not problems:
            buildings += generated(spec.generator, spec.seed)
    if not buildings and not problems:
        problems.append(doc.at(("buildings",), "the fleet has no building: give buildings "
                               "and/or a generator"))
    seen: dict[str, int] = {}
    for i, b in enumerate(buildings):
        if b.id in seen:
            loc = ("buildings", i, "id") if i < len(spec.buildings) else ("generator",
                                                                          "id_prefix")
            problems.append(doc.at(loc, f"duplicate building id {b.id!r} (also building "
                                   f"{seen[b.id] + 1})", b.id))
        seen.setdefault(b.id, i)
    own_all = all(b.data is not None and None not in (b.data.weather, b.data.carbon,
                                                      b.data.load, b.data.hot_water)
                  for b in buildings) if buildings else False
    if not own_all and (history_start < DATA_FIRST_DAY
                        or per.start + timedelta(days=n_days) > DATA_LAST_DAY):
        problems.append(doc.at(("period",), f"history ({per.history_days} days before start) "
                               f"and test period ({n_days} days) must lie within "
                               f"{DATA_FIRST_DAY} … {DATA_LAST_DAY} (the shipped tables; "
                               "buildings with their own data tables are not bound by it)"))
    start_utc = local_midnight_utc(per.start, per.timezone)
    end_utc = local_midnight_utc(per.start + timedelta(days=n_days), per.timezone)
    instants = []
    for i, text in enumerate(spec.envelope_at):
        try:
            t = _instant(text, per.start, per.timezone)
        except ValueError as err:
            problems.append(doc.at(("envelope_at", i), str(err)))
            continue
        if t.minute % 15 or t.second:
            problems.append(doc.at(("envelope_at", i), "must be on a quarter hour"))
        elif not start_utc <= t < end_utc:
            problems.append(doc.at(("envelope_at", i), "must lie in the test period "
                                   f"({per.start} + {n_days} days, {per.timezone})"))
        elif t in instants:
            problems.append(doc.at(("envelope_at", i), "named twice"))
        else:
            instants.append(t)
    files = {}
    where = f"next to the fleet file ({source.parent}) or in the working directory"
    for key in ("site", "twin"):
        found = _resolve(getattr(spec.base, key), source.parent)
        if found is None:
            problems.append(doc.at(("base", key), f"file not found {where}"))
        files[key] = found
    for i, b in enumerate(spec.buildings):
        if b.data is None:
            continue
        for key in ("weather", "carbon", "load", "hot_water", "ev_sessions"):
            p = getattr(b.data, key)
            if p is not None and _resolve(p, source.parent) is None:
                problems.append(doc.at(("buildings", i, "data", key), f"file not found {where}"))
    if problems:
        raise doc.error(SUBJECT, problems)
    resolved = []
    for i, b in enumerate(buildings):
        upd: dict[str, Any] = {}
        if b.seed is None:
            upd["seed"] = int(np.random.default_rng([spec.seed, 7919, i]).integers(0, 2**31 - 1))
        if b.data is not None:
            upd["data"] = b.data.model_copy(update={
                k: str(_resolve(getattr(b.data, k), source.parent))
                for k in ("weather", "carbon", "load", "hot_water", "ev_sessions")
                if getattr(b.data, k) is not None})
        resolved.append(b.model_copy(update=upd))
    return FleetPlan(
        name=spec.name, description=spec.description, seed=spec.seed, start=per.start,
        days=n_days, history_start=history_start, timezone=per.timezone, controllers=ctl,
        instants_utc=tuple(sorted(instants)), identify=spec.identify,
        base_site=files["site"], base_twin=files["twin"], buildings=tuple(resolved),
        source=source.resolve())


def load_fleet(path: str | Path, *, days: int | None = None,
               controllers: tuple[str, ...] | None = None) -> FleetPlan:
    """Read, validate and resolve a fleet file; ``ConfigError`` lists every problem."""
    doc = read_yaml(path)
    spec = validate(doc, FleetSpec, SUBJECT)
    return plan_from(doc, spec, Path(path), days=days, controllers=controllers)
