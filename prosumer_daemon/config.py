"""The site configuration: YAML file → validated pydantic models → ``SiteParams``.

This module reads the site YAML file (and nothing else) and turns it into the frozen dataclasses of
``prosumer_daemon.domain.params``; the core never sees the YAML or these pydantic models. The
schema is documented field by field in ``config/site.example.yaml``.

Every problem is reported at once in one ``ConfigError``, each as
``<yaml.path[2].field> (line N): <message> (got <value>)``; ``ConfigError.problems`` holds the
pairs ``("<path> (line N)", "<message> (got <value>)")``. Checking happens in two passes: pydantic
checks every field (types, ranges, "HH:MM" times, band lo ≤ hi, soc_min < departure SOC, …); when
those pass, the checks that span sections run (unique room names, horizon steps against
``model_dt_min``, big-M against the device maxima). YAML duplicate keys are reported too.

Public API: ``load_site_config``, ``parse_site_config``, ``check_config_main``.
"""

from __future__ import annotations

import difflib
import sys
import types
import typing
from dataclasses import dataclass
from datetime import date, datetime
from pathlib import Path
from typing import Annotated, Any, Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import yaml
from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from prosumer_daemon.domain.params import (
    BandException,
    BandRule,
    BandSchedule,
    BatteryParams,
    DhwParams,
    FlexParams,
    GridParams,
    GridSpec,
    PvParams,
    RoomParams,
    SiteParams,
    SolverOptions,
    SpaceHeatingParams,
    Weights,
)
from prosumer_daemon.errors import ConfigError

# ---------------------------------------------------------------------------------------------
# Value types


def _require(ok: typing.Callable[[Any], bool], message: str) -> AfterValidator:
    def check(value):
        if not ok(value):
            raise ValueError(message)
        return value

    return AfterValidator(check)


Num = Annotated[float, Strict(), AllowInfNan(False)]  # a finite number; ints accepted, "1.5" not
Count = Annotated[int, Strict()]
Positive = Annotated[Num, _require(lambda v: v > 0, "must be > 0")]
NonNegative = Annotated[Num, _require(lambda v: v >= 0, "must be ≥ 0")]
NonPositive = Annotated[Num, _require(lambda v: v <= 0, "must be ≤ 0")]
Efficiency = Annotated[Num, _require(lambda v: 0 < v <= 1, "must be in (0, 1]")]
StableA = Annotated[Num, _require(lambda v: 0 < v <= 1, "must be in (0, 1] (a stable model)")]
Percent = Annotated[Num, _require(lambda v: 0 <= v <= 100, "must be in [0, 100] %")]
AtLeastOne = Annotated[Count, _require(lambda v: v >= 1, "must be an integer ≥ 1")]

WEEKDAYS = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")
_FULL_WEEKDAYS = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")


def _weekday(value: Any) -> int:
    name = value.strip().lower() if isinstance(value, str) else None
    if name in WEEKDAYS:
        return WEEKDAYS.index(name)
    if name in _FULL_WEEKDAYS:
        return _FULL_WEEKDAYS.index(name)
    raise ValueError("must be a weekday name: " + ", ".join(WEEKDAYS))


def _clock_minutes(value: Any) -> int:
    """ "HH:MM" → minutes after local midnight; "24:00" (= 1440) is allowed as an end."""
    message = 'must be a time "HH:MM" from 00:00 to 24:00'
    text = value.strip() if isinstance(value, str) else ""
    hh, sep, mm = text.partition(":")
    if not (sep and hh.isdigit() and mm.isdigit() and len(hh) <= 2 and len(mm) == 2):
        raise ValueError(message)
    minutes = int(hh) * 60 + int(mm)
    if int(mm) > 59 or minutes > 24 * 60:
        raise ValueError(message)
    return minutes


def _local_datetime(value: Any) -> datetime:
    """ISO local date-time without offset ("2021-12-24T00:00"; a bare date means midnight)."""
    message = 'must be a local date-time "YYYY-MM-DDTHH:MM" without a UTC offset'
    if isinstance(value, str):
        try:
            value = datetime.fromisoformat(value.strip())
        except ValueError:
            raise ValueError(message) from None
    if isinstance(value, date) and not isinstance(value, datetime):
        value = datetime(value.year, value.month, value.day)
    if not isinstance(value, datetime) or value.tzinfo is not None:
        raise ValueError(message)
    return value


def _binary_steps(value: Any) -> int | None:
    """An integer ≥ 0 or "all" (→ None: binaries on every step)."""
    if value == "all":
        return None
    if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
        return value
    raise ValueError('must be an integer ≥ 0 or "all"')


def _timezone(value: str) -> str:
    try:
        ZoneInfo(value)
    except (ZoneInfoNotFoundError, ValueError, OSError):  # OSError: e.g. "Europe" is a folder
        raise ValueError("unknown time zone; use an IANA name such as Europe/Zurich") from None
    return value


def _band(value: tuple[float, float]) -> tuple[float, float]:
    if value[0] > value[1]:
        raise ValueError("band [lo, hi] needs lo ≤ hi")
    return value


Band = Annotated[tuple[Num, Num], AfterValidator(_band)]
Clock = Annotated[int, BeforeValidator(_clock_minutes)]
Weekday = Annotated[int, BeforeValidator(_weekday)]
LocalDateTime = Annotated[datetime, BeforeValidator(_local_datetime)]
BinarySteps = Annotated[int | None, BeforeValidator(_binary_steps)]

# ---------------------------------------------------------------------------------------------
# Schema


class _Strict(BaseModel):
    """Base of every schema model: unknown keys are errors, instances are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class WeeklyRuleConfig(_Strict):
    days: list[Weekday] = Field(min_length=1)
    start: Clock = Field(alias="from")
    end: Clock = Field(alias="to")
    band: Band

    @field_validator("end")
    @classmethod
    def _end_after_start(cls, end: int, info: ValidationInfo) -> int:
        start = info.data.get("start")
        if start is not None and end <= start:
            raise ValueError(
                f"must be later than from ({start // 60:02d}:{start % 60:02d}); "
                "split a rule that crosses midnight into two rules"
            )
        return end


class ExceptionConfig(_Strict):
    start: LocalDateTime = Field(alias="from")
    end: LocalDateTime = Field(alias="to")
    band: Band

    @field_validator("end")
    @classmethod
    def _end_after_start(cls, end: datetime, info: ValidationInfo) -> datetime:
        start = info.data.get("start")
        if start is not None and end <= start:
            raise ValueError(f"must be later than from ({start.isoformat(timespec='minutes')})")
        return end


class BandScheduleConfig(_Strict):
    default: Band
    weekly: list[WeeklyRuleConfig] = []
    exceptions: list[ExceptionConfig] = []
    plan_margin_k: NonNegative = 0.0
    plan_margin_hi_k: NonNegative = 0.0


class RoomModelConfig(_Strict):
    a: StableA
    b_k_per_kw: Positive
    e_amb: NonNegative
    e_irr_k_per_w_m2: NonNegative
    c_k: Num = 0.0


class RoomConfig(_Strict):
    # coerce_numbers_to_str: `name: 272` (a YAML number) is the room "272"
    model_config = ConfigDict(extra="forbid", frozen=True, coerce_numbers_to_str=True)
    name: str = Field(min_length=1)
    model: RoomModelConfig
    phi_max_kw: Positive | None = None
    comfort: BandScheduleConfig


class SiteInfoConfig(_Strict):
    name: str = Field(min_length=1)
    timezone: Annotated[str, AfterValidator(_timezone)] = "Europe/Zurich"


class SpaceHeatingConfig(_Strict):
    cop: Positive
    p_max_kw: Positive


class DhwModelConfig(_Strict):
    a: StableA
    b_k_per_kw: Positive
    e_k_per_l: NonPositive
    e_amb: NonNegative = 0.0
    c_k: Num = 0.0


class DhwConfig(_Strict):
    model: DhwModelConfig
    cop: Positive
    p_max_kw: Positive
    band: BandScheduleConfig


class BatteryConfig(_Strict):
    capacity_kwh: Positive
    p_ch_max_kw: Positive
    p_ds_max_kw: Positive
    eta_ch: Efficiency
    eta_ds: Efficiency
    self_loss_pct_per_h: Annotated[
        Num, _require(lambda v: 0 <= v < 100, "must be in [0, 100) % per hour")
    ] = 0.0
    soc_min_pct: Percent


class EvConfig(BatteryConfig):
    departure_soc_pct: Percent
    departure_margin_pct: Annotated[
        Num, _require(lambda v: 0 <= v <= 20, "must be in [0, 20] %")] = 0.0

    @field_validator("departure_soc_pct")
    @classmethod
    def _above_soc_min(cls, departure: float, info: ValidationInfo) -> float:
        soc_min = info.data.get("soc_min_pct")
        if soc_min is not None and departure <= soc_min:
            raise ValueError(f"must be greater than soc_min_pct ({soc_min:g})")
        return departure


class PvConfig(_Strict):
    beta0_kw: Num
    beta1_kw_per_w_m2: Annotated[
        Num, _require(lambda v: v <= 0, "must be ≤ 0 (PV output is negative)")
    ]
    beta2_kw_per_c: Num
    curtailment: Annotated[bool, Strict()] = False


class GridConfig(_Strict):
    big_m_kw: Positive


class WeightsConfig(_Strict):
    w1: NonNegative
    w2: NonNegative
    w3: NonNegative
    w4: NonNegative
    w_ev_departure: NonNegative
    huber_delta_k: Positive


class StepsConfig(_Strict):
    count: AtLeastOne
    minutes: AtLeastOne


DEFAULT_STEPS = (
    StepsConfig(count=4, minutes=15),
    StepsConfig(count=12, minutes=30),
    StepsConfig(count=17, minutes=60),
)


class HorizonConfig(_Strict):
    steps: list[StepsConfig] | None = Field(default=None, min_length=1)
    uniform: StepsConfig | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> HorizonConfig:
        if (self.steps is None) == (self.uniform is None):
            raise ValueError("give exactly one of steps (a list) or uniform")
        return self

    @property
    def blocks(self) -> list[StepsConfig]:
        return list(self.steps) if self.steps is not None else [self.uniform]


class BinariesConfig(_Strict):
    dhw: BinarySteps = 4
    battery: BinarySteps = 4
    ev: BinarySteps = 4
    grid: BinarySteps = 4


class SolverConfig(_Strict):
    mode: Literal["milp", "relaxed"] = "milp"
    time_limit_s: Positive = 10.0
    mip_rel_gap: Annotated[Num, _require(lambda v: 0 <= v < 1, "must be in [0, 1)")] = 0.01
    threads: AtLeastOne = 1
    huber_segments: AtLeastOne = 4
    soc_slack_segments: AtLeastOne = 4
    binaries: BinariesConfig = BinariesConfig()


class FlexConfig(_Strict):
    rho_h: Positive = 6.0
    reward_g_per_kwh: Positive = 1.0
    min_lead_time_min: Annotated[Num, _require(lambda v: 0 <= v <= 1440, "must be in [0, 1440]")
                                 ] = 15
    tolerance_kw: Positive = 0.5
    rebound_horizon_h: Annotated[Num, _require(lambda v: 0 <= v <= 24, "must be in [0, 24] h")
                                 ] = 3.0
    envelope_validity_min: AtLeastOne = 30


class SiteConfig(_Strict):
    site: SiteInfoConfig
    model_dt_min: Annotated[
        Count,
        _require(lambda v: v >= 1 and 60 % v == 0, "must divide 60 (e.g. 5, 10, 15, 30, 60)"),
    ] = 15
    rooms: list[RoomConfig] = Field(min_length=1)
    space_heating: SpaceHeatingConfig
    dhw: DhwConfig
    battery: BatteryConfig
    ev: EvConfig
    pv: PvConfig
    grid: GridConfig
    weights: WeightsConfig
    horizon: HorizonConfig = HorizonConfig(steps=list(DEFAULT_STEPS))
    solver: SolverConfig = SolverConfig()
    flex: FlexConfig = FlexConfig()


# ---------------------------------------------------------------------------------------------
# Checks across sections (run once every field is valid)

BIG_M_FACTOR = 1.5  # big_m_kw ≥ 1.5 × the sum of the device maxima (the margin: uncontrolled loads)
PV_REFERENCE_W_M2 = 1000.0
PV_REFERENCE_C = 40.0


def device_max_kw(cfg: SiteConfig) -> dict[str, float]:
    """Largest electrical power of each device in kW, as used by the big-M rule."""
    pv = cfg.pv
    return {
        "space heating": cfg.space_heating.p_max_kw,
        "DHW": cfg.dhw.p_max_kw,
        "battery": max(cfg.battery.p_ch_max_kw, cfg.battery.p_ds_max_kw),
        "EV": max(cfg.ev.p_ch_max_kw, cfg.ev.p_ds_max_kw),
        "PV": abs(pv.beta0_kw)
        + abs(pv.beta1_kw_per_w_m2) * PV_REFERENCE_W_M2
        + abs(pv.beta2_kw_per_c) * PV_REFERENCE_C,
    }


Loc = tuple[str | int, ...]


def _cross_checks(cfg: SiteConfig) -> list[tuple[Loc, str, Any]]:
    """Problems that span sections, as (loc, message, offending value)."""
    problems: list[tuple[Loc, str, Any]] = []

    first_index: dict[str, int] = {}
    for i, room in enumerate(cfg.rooms):
        if room.name in first_index:
            msg = f"duplicate room name (also rooms[{first_index[room.name]}])"
            problems.append((("rooms", i, "name"), msg, room.name))
        first_index.setdefault(room.name, i)

    dt = cfg.model_dt_min
    for i, block in enumerate(cfg.horizon.blocks):
        if block.minutes % dt:
            if cfg.horizon.steps is not None:
                loc: Loc = ("horizon", "steps", i, "minutes")
            else:
                loc = ("horizon", "uniform", "minutes")
            msg = f"must be a multiple of model_dt_min ({dt} min)"
            if "horizon" not in cfg.model_fields_set:
                msg += " (this is the default horizon: set horizon for this model_dt_min)"
            problems.append((loc, msg, block.minutes))

    maxima = device_max_kw(cfg)
    total = sum(maxima.values())
    if cfg.grid.big_m_kw < BIG_M_FACTOR * total:
        parts = " + ".join(f"{name} {kw:g}" for name, kw in maxima.items())
        msg = (
            f"must be ≥ {BIG_M_FACTOR:g} × the sum of the device maxima = "
            f"{BIG_M_FACTOR:g} × ({parts}) = {BIG_M_FACTOR * total:g} kW "
            f"with PV = |β0| + |β1|·{PV_REFERENCE_W_M2:g} W/m² + |β2|·{PV_REFERENCE_C:g} °C; "
            "the margin covers the uncontrolled loads"
        )
        problems.append((("grid", "big_m_kw"), msg, cfg.grid.big_m_kw))
    return problems


# ---------------------------------------------------------------------------------------------
# Conversion to the core's dataclasses


def _schedule(cfg: BandScheduleConfig) -> BandSchedule:
    rules = tuple(
        BandRule(
            weekdays=tuple(sorted(set(r.days))),
            start_min=r.start,
            end_min=r.end,
            lo_c=r.band[0],
            hi_c=r.band[1],
        )
        for r in cfg.weekly
    )
    exceptions = tuple(
        BandException(
            start_local=e.start.isoformat(),
            end_local=e.end.isoformat(),
            lo_c=e.band[0],
            hi_c=e.band[1],
        )
        for e in cfg.exceptions
    )
    return BandSchedule(cfg.default[0], cfg.default[1], rules, exceptions, cfg.plan_margin_k,
                        cfg.plan_margin_hi_k)


def _room(cfg: RoomConfig) -> RoomParams:
    m = cfg.model
    return RoomParams(
        name=cfg.name,
        a=m.a,
        b_k_per_kw=m.b_k_per_kw,
        e_amb=m.e_amb,
        e_irr_k_per_w_m2=m.e_irr_k_per_w_m2,
        c_k=m.c_k,
        band=_schedule(cfg.comfort),
        phi_max_kw=cfg.phi_max_kw,
    )


def _dhw(cfg: DhwConfig) -> DhwParams:
    m = cfg.model
    return DhwParams(
        a=m.a,
        b_k_per_kw=m.b_k_per_kw,
        e_k_per_l=m.e_k_per_l,
        c_k=m.c_k,
        cop=cfg.cop,
        p_max_kw=cfg.p_max_kw,
        band=_schedule(cfg.band),
        e_amb=m.e_amb,
    )


def _storage(cfg: BatteryConfig) -> BatteryParams:
    return BatteryParams(
        capacity_kwh=cfg.capacity_kwh,
        p_ch_max_kw=cfg.p_ch_max_kw,
        p_ds_max_kw=cfg.p_ds_max_kw,
        eta_ch=cfg.eta_ch,
        eta_ds=cfg.eta_ds,
        self_loss_pct_per_h=cfg.self_loss_pct_per_h,
        soc_min_pct=cfg.soc_min_pct,
        departure_soc_pct=getattr(cfg, "departure_soc_pct", None),
        departure_margin_pct=getattr(cfg, "departure_margin_pct", 0.0),
    )


def _solver(cfg: SolverConfig) -> SolverOptions:
    b = cfg.binaries
    return SolverOptions(
        mode=cfg.mode,
        time_limit_s=cfg.time_limit_s,
        mip_rel_gap=cfg.mip_rel_gap,
        threads=cfg.threads,
        huber_segments=cfg.huber_segments,
        soc_slack_segments=cfg.soc_slack_segments,
        dhw_binary_steps=b.dhw,
        battery_binary_steps=b.battery,
        ev_binary_steps=b.ev,
        grid_binary_steps=b.grid,
    )


def to_site_params(cfg: SiteConfig) -> SiteParams:
    """The validated schema as the core's frozen dataclasses."""
    return SiteParams(
        name=cfg.site.name,
        timezone=cfg.site.timezone,
        model_dt_min=cfg.model_dt_min,
        rooms=tuple(_room(r) for r in cfg.rooms),
        space_heating=SpaceHeatingParams(**cfg.space_heating.model_dump()),
        dhw=_dhw(cfg.dhw),
        battery=_storage(cfg.battery),
        ev=_storage(cfg.ev),
        pv=PvParams(
            beta0_kw=cfg.pv.beta0_kw,
            beta1_kw_per_w_m2=cfg.pv.beta1_kw_per_w_m2,
            beta2_kw_per_c=cfg.pv.beta2_kw_per_c,
            curtailment=cfg.pv.curtailment,
        ),
        grid=GridParams(big_m_kw=cfg.grid.big_m_kw),
        weights=Weights(**cfg.weights.model_dump()),
        horizon=GridSpec(tuple(b.minutes for b in cfg.horizon.blocks for _ in range(b.count))),
        solver=_solver(cfg.solver),
        flex=FlexParams(rho_h=cfg.flex.rho_h, reward_g_per_kwh=cfg.flex.reward_g_per_kwh,
                        min_lead_time_min=int(cfg.flex.min_lead_time_min),
                        tolerance_kw=cfg.flex.tolerance_kw,
                        rebound_horizon_h=cfg.flex.rebound_horizon_h,
                        envelope_validity_min=int(cfg.flex.envelope_validity_min)),
    )


# ---------------------------------------------------------------------------------------------
# Error reporting: YAML path, line and offending value


@dataclass(frozen=True)
class _Problem:
    loc: Loc
    message: str
    value: Any = None
    has_value: bool = True


def yaml_path(loc: Loc) -> str:
    """('rooms', 1, 'model', 'a') → 'rooms[1].model.a'."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _mapping_items(node: yaml.Node) -> list[tuple[yaml.Node, yaml.Node]]:
    """Key/value node pairs of a mapping, including those merged in with ``<<: *anchor``."""
    items = []
    for key, value in node.value:
        if key.tag == "tag:yaml.org,2002:merge":
            merged = value.value if isinstance(value, yaml.SequenceNode) else [value]
            for m in merged:
                if isinstance(m, yaml.MappingNode):
                    items.extend(_mapping_items(m))
        else:
            items.append((key, value))
    return items


def _line_of(root: yaml.Node | None, loc: Loc) -> int | None:
    """1-based line of the deepest node of ``loc`` found in the composed YAML tree."""
    if root is None:
        return None
    node, line = root, root.start_mark.line + 1
    for part in loc:
        if isinstance(node, yaml.MappingNode) and isinstance(part, str):
            found = [(k, v) for k, v in _mapping_items(node) if k.value == part]
            if not found:
                break
            key, node = found[-1]  # the last duplicate wins, as in yaml.safe_load
            line = key.start_mark.line + 1
        elif (
            isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value)
        ):
            node = node.value[part]
            line = node.start_mark.line + 1
        else:
            break
    return line


def _duplicate_keys(node: yaml.Node, loc: Loc = ()) -> list[_Problem]:
    """YAML silently keeps the last of two equal keys; an operator wants to hear about it."""
    problems: list[_Problem] = []
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                if key.value in seen:
                    msg = f"duplicate key (first on line {seen[key.value]}); the last one would win"
                    problems.append(_Problem((*loc, key.value), msg, has_value=False))
                seen.setdefault(key.value, key.start_mark.line + 1)
                problems += _duplicate_keys(value, (*loc, key.value))
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            problems += _duplicate_keys(item, (*loc, i))
    return problems


def _allowed_keys(loc: Loc) -> list[str] | None:
    """The keys the schema allows in the mapping that contains ``loc[-1]`` (None if unknown)."""
    tp: Any = SiteConfig
    for part in loc[:-1]:
        if isinstance(part, int):
            continue  # list items: the list type was unwrapped with its field
        if not (isinstance(tp, type) and issubclass(tp, BaseModel)):
            return None
        fields = {f.alias or name: f for name, f in tp.model_fields.items()}
        if part not in fields:
            return None
        tp = fields[part].annotation
        while args := typing.get_args(tp):  # unwrap list[X] and X | None
            if typing.get_origin(tp) in (typing.Union, types.UnionType):
                tp = next(a for a in args if a is not type(None))
            elif typing.get_origin(tp) is list:
                tp = args[0]
            else:
                break
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [f.alias or name for name, f in tp.model_fields.items()]
    return None


def _from_pydantic(err: dict) -> _Problem:
    loc, kind = tuple(err["loc"]), err["type"]
    if kind == "missing":
        return _Problem(loc, "required key is missing", has_value=False)
    if kind == "extra_forbidden":
        message = "unknown key"
        allowed = _allowed_keys(loc)
        if allowed:
            close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
            message += f" (did you mean {close[0]}?)" if close else ""
            message += "; allowed: " + ", ".join(allowed)
        return _Problem(loc, message, err.get("input"))
    message = err["msg"].removeprefix("Value error, ")
    return _Problem(loc, message, err.get("input"))


def _raw_at(data: Any, loc: Loc, default: Any) -> Any:
    """The value at ``loc`` as the user wrote it (``default`` if it is not there)."""
    for part in loc:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return default
    return data


def _short_repr(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _raise(source: str, problems: list[_Problem], root: yaml.Node | None) -> typing.NoReturn:
    entries = []
    for p in problems:
        line = _line_of(root, p.loc)
        where = yaml_path(p.loc) + (f" (line {line})" if line is not None else "")
        message = p.message + (f" (got {_short_repr(p.value)})" if p.has_value else "")
        entries.append((where, message))
    count = f"{len(entries)} problem" + ("s" if len(entries) != 1 else "")
    text = f"{source}: {count} in the site configuration:\n" + "\n".join(
        f"  {where}: {message}" for where, message in entries
    )
    raise ConfigError(text, entries)


def _parse(data: Any, source: str, root: yaml.Node | None) -> SiteParams:
    problems = _duplicate_keys(root) if root is not None else []
    if data is None:
        raise ConfigError(f"{source}: the configuration is empty", [(source, "empty")])
    try:
        cfg = SiteConfig.model_validate(data)
    except ValidationError as err:
        problems += [_from_pydantic(e) for e in err.errors()]
        _raise(source, problems, root)
    problems += [
        _Problem(loc, msg, _raw_at(data, loc, value)) for loc, msg, value in _cross_checks(cfg)
    ]
    if problems:
        _raise(source, problems, root)
    return to_site_params(cfg)


# ---------------------------------------------------------------------------------------------
# Public API


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that keeps plain scalars with a colon as strings.

    YAML 1.1 reads an unquoted ``20:00`` as the base-60 integer 1200 (but ``08:00`` as a string)
    and ``2021-12-24T00:00:00`` as a datetime; an operator means the text in both cases.
    """

    _AS_STRING = frozenset(
        ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float", "tag:yaml.org,2002:timestamp")
    )

    def resolve(self, kind, value, implicit):
        tag = super().resolve(kind, value, implicit)
        if kind is yaml.ScalarNode and implicit[0] and ":" in value and tag in self._AS_STRING:
            return "tag:yaml.org,2002:str"
        return tag


def parse_site_config(data: dict, source: str = "<dict>") -> SiteParams:
    """Validate an already-loaded mapping (same rules as the file; no line numbers)."""
    return _parse(data, source, None)


def load_site_config(path: str | Path) -> SiteParams:
    """Read, validate and convert the site YAML file; ``ConfigError`` lists every problem."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{source}: file not found", [(source, "file not found")]) from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{source}: cannot read: {err}", [(source, str(err))]) from err
    try:
        root = yaml.compose(text, Loader=_Loader)
        data = yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: safe
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{source} (line {mark.line + 1}, column {mark.column + 1})" if mark else source
        problem = getattr(err, "problem", None) or str(err)
        message = f"YAML syntax error: {problem}"
        raise ConfigError(f"{where}: {message}", [(where, message)]) from err
    return _parse(data, source, root)


def check_config_main(path: str | Path) -> int:
    """``check-config``: print OK and a summary (exit code 0) or every problem to stderr (1)."""
    try:
        site = load_site_config(path)
    except ConfigError as err:
        count = f"{len(err.problems)} problem" + ("s" if len(err.problems) != 1 else "")
        print(f"{path}: {count}", file=sys.stderr)
        for where, message in err.problems:
            print(f"{where}: {message}", file=sys.stderr)
        return 1
    steps = site.horizon.step_minutes
    print(
        f"OK: {path} (site {site.name}: {len(site.rooms)} rooms, "
        f"horizon {len(steps)} steps / {sum(steps) / 60:g} h)"
    )
    return 0
