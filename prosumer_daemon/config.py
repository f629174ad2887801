"""The site configuration: YAML file → validated pydantic models → ``SiteParams``.

This module reads the site YAML file (and nothing else) and turns it into the frozen dataclasses of
``prosumer_daemon.domain.params``; the core never sees the YAML or these pydantic models. The
schema is documented field by field in ``config/site.example.yaml``.

The file is read and reported by the shared loader ``prosumer_daemon.yamlconfig`` (as every YAML
file of the project): every problem at once in one ``ConfigError``, each as
``<yaml.path[2].field> (line N): <message> (got <value>)``; ``ConfigError.problems`` holds the
pairs ``("<path> (line N)", "<message> (got <value>)")``. Checking happens in two passes: pydantic
checks every field (types, ranges, "HH:MM" times, band lo ≤ hi, soc_min < departure SOC, …); when
those pass, the checks that span sections run (unique room names, horizon steps against
``model_dt_min``, big-M against the device maxima). YAML duplicate keys are reported too.

The plausibility checks (comfort bands of rooms and tank within limits, the tank's weekly
Legionella rule unless ``dhw.legionella`` switches it off with a reason) run with them; the limits
are named in every message. Unusual but legal values are warnings (``site_warnings``), printed by
``check-config`` and logged by the service, never fatal.

Public API: ``load_site_config``, ``check_site_config`` (with the warnings), ``parse_site_config``,
``check_config_main``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from datetime import datetime
from functools import partial
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    AllowInfNan,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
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
    PvArray,
    PvParams,
    RoomParams,
    SiteParams,
    SolverOptions,
    SpaceHeatingParams,
    Weights,
)
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.yamlconfig import (
    NO_VALUE,
    Loc,
    Problem,
    StrictModel,
    YamlDocument,
    check_timezone,
    document,
    parse_clock,
    parse_local_datetime,
    read_yaml,
    require,
    validate,
)
from prosumer_daemon.yamlconfig import (
    yaml_path as yaml_path,  # re-exported: part of this module's API
)

# ---------------------------------------------------------------------------------------------
# Value types


Num = Annotated[float, Strict(), AllowInfNan(False)]  # a finite number; ints accepted, "1.5" not
Count = Annotated[int, Strict()]
Positive = Annotated[Num, require(lambda v: v > 0, "must be > 0")]
NonNegative = Annotated[Num, require(lambda v: v >= 0, "must be ≥ 0")]
NonPositive = Annotated[Num, require(lambda v: v <= 0, "must be ≤ 0")]
Efficiency = Annotated[Num, require(lambda v: 0 < v <= 1, "must be in (0, 1]")]
StableA = Annotated[Num, require(lambda v: 0 < v <= 1, "must be in (0, 1] (a stable model)")]
Percent = Annotated[Num, require(lambda v: 0 <= v <= 100, "must be in [0, 100] %")]
AtLeastOne = Annotated[Count, require(lambda v: v >= 1, "must be an integer ≥ 1")]

WEEKDAYS = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")
_FULL_WEEKDAYS = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")


def _weekday(value: Any) -> int:
    name = value.strip().lower() if isinstance(value, str) else None
    if name in WEEKDAYS:
        return WEEKDAYS.index(name)
    if name in _FULL_WEEKDAYS:
        return _FULL_WEEKDAYS.index(name)
    raise ValueError("must be a weekday name: " + ", ".join(WEEKDAYS))


_CLOCK_MESSAGE = 'must be a time "HH:MM" from 00:00 to 24:00'


def _binary_steps(value: Any) -> int | None:
    """An integer ≥ 0 or "all" (→ None: binaries on every step)."""
    if value == "all":
        return None
    if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
        return value
    raise ValueError('must be an integer ≥ 0 or "all"')


def _band(value: tuple[float, float]) -> tuple[float, float]:
    if value[0] > value[1]:
        raise ValueError("band [lo, hi] needs lo ≤ hi")
    return value


Band = Annotated[tuple[Num, Num], AfterValidator(_band)]
Clock = Annotated[int, BeforeValidator(partial(parse_clock, message=_CLOCK_MESSAGE))]
Weekday = Annotated[int, BeforeValidator(_weekday)]
LocalDateTime = Annotated[datetime, BeforeValidator(parse_local_datetime)]
BinarySteps = Annotated[int | None, BeforeValidator(_binary_steps)]

# ---------------------------------------------------------------------------------------------
# Schema


class WeeklyRuleConfig(StrictModel):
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


class ExceptionConfig(StrictModel):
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


def _none_is_empty(value: Any) -> Any:
    """``weekly:`` / ``exceptions:`` with nothing under them (YAML null) mean no entries; the
    checks below then say what is missing (e.g. the tank's Legionella rule)."""
    return [] if value is None else value


class BandScheduleConfig(StrictModel):
    default: Band
    weekly: Annotated[list[WeeklyRuleConfig], BeforeValidator(_none_is_empty)] = []
    exceptions: Annotated[list[ExceptionConfig], BeforeValidator(_none_is_empty)] = []
    plan_margin_k: NonNegative = 0.0
    plan_margin_hi_k: NonNegative = 0.0


class RoomModelConfig(StrictModel):
    a: StableA
    b_k_per_kw: Positive
    e_amb: NonNegative
    e_irr_k_per_w_m2: NonNegative
    c_k: Num = 0.0


class RoomConfig(StrictModel):
    # coerce_numbers_to_str: `name: 272` (a YAML number) is the room "272"
    model_config = ConfigDict(coerce_numbers_to_str=True)
    name: str = Field(min_length=1)
    model: RoomModelConfig
    phi_max_kw: Positive | None = None
    comfort: BandScheduleConfig


class SiteInfoConfig(StrictModel):
    name: str = Field(min_length=1)
    timezone: Annotated[str, AfterValidator(check_timezone)] = "Europe/Zurich"


class SpaceHeatingConfig(StrictModel):
    cop: Positive
    p_max_kw: Positive


class DhwModelConfig(StrictModel):
    a: StableA
    b_k_per_kw: Positive
    e_k_per_l: NonPositive
    e_amb: NonNegative = 0.0
    c_k: Num = 0.0


class LegionellaConfig(StrictModel):
    """``dhw.legionella``: only to switch the required weekly Legionella rule off, with a reason
    (e.g. the tank's own electric heater disinfects it on a timer)."""

    disabled: Annotated[bool, Strict()]
    reason: str | None = None

    @model_validator(mode="after")
    def _reason_when_disabled(self) -> LegionellaConfig:
        if self.disabled and len((self.reason or "").strip()) < 10:
            raise ValueError(
                "disabled: true needs a reason: say in words (≥ 10 characters) why the tank "
                "needs no weekly Legionella rule, e.g. reason: \"the electric heater's own timer "
                "heats the tank to 65 °C every Monday\"")
        return self


class DhwConfig(StrictModel):
    model: DhwModelConfig
    cop: Positive
    p_max_kw: Positive
    band: BandScheduleConfig
    legionella: LegionellaConfig | None = None


class BatteryConfig(StrictModel):
    capacity_kwh: Positive
    p_ch_max_kw: Positive
    p_ds_max_kw: Positive
    eta_ch: Efficiency
    eta_ds: Efficiency
    self_loss_pct_per_h: Annotated[
        Num, require(lambda v: 0 <= v < 100, "must be in [0, 100) % per hour")
    ] = 0.0
    soc_min_pct: Percent
    taper_band_pct: Annotated[Num, require(lambda v: 0 <= v < 50, "must be in [0, 50) %")] = 0.0


class StationaryBatteryConfig(BatteryConfig):
    # the hybrid inverter's own self-consumption mode may run the steps the MPC plans to
    # balance with the battery (point map: ``battery_self_consumption``)
    self_consumption_mode: Annotated[bool, Strict()] = False


class EvConfig(BatteryConfig):
    departure_soc_pct: Percent
    departure_margin_pct: Annotated[
        Num, require(lambda v: 0 <= v <= 20, "must be in [0, 20] %")] = 0.0

    @field_validator("departure_soc_pct")
    @classmethod
    def _above_soc_min(cls, departure: float, info: ValidationInfo) -> float:
        soc_min = info.data.get("soc_min_pct")
        if soc_min is not None and departure <= soc_min:
            raise ValueError(f"must be greater than soc_min_pct ({soc_min:g})")
        return departure


class PvArrayConfig(StrictModel):
    """The array's geometry: plane-of-array forecasts (forecast setting ``pv_model: poa``)."""

    latitude_deg: Annotated[Num, require(lambda v: -90 <= v <= 90, "must be in [-90, 90]")]
    longitude_deg: Annotated[Num, require(lambda v: -180 <= v <= 180, "must be in [-180, 180]")]
    tilt_deg: Annotated[Num, require(lambda v: 0 <= v <= 90, "must be in [0, 90]")]
    azimuth_deg: Annotated[Num, require(lambda v: 0 <= v < 360,
                                        "must be in [0, 360) (clockwise from north)")]
    albedo: Annotated[Num, require(lambda v: 0 <= v <= 1, "must be in [0, 1]")] = 0.2


class PvConfig(StrictModel):
    array: PvArrayConfig | None = None
    beta0_kw: Num
    beta1_kw_per_w_m2: Annotated[
        Num, require(lambda v: v <= 0, "must be ≤ 0 (PV output is negative)")
    ]
    beta2_kw_per_c: Num
    curtailment: Annotated[bool, Strict()] = False


class GridConfig(StrictModel):
    big_m_kw: Positive


class WeightsConfig(StrictModel):
    w1: NonNegative
    w2: NonNegative
    w3: NonNegative
    w4: NonNegative
    w_ev_departure: NonNegative
    huber_delta_k: Positive
    terminal_share: Annotated[Num, require(lambda v: 0 <= v <= 1, "must be in [0, 1]")] = 0.0


class StepsConfig(StrictModel):
    count: AtLeastOne
    minutes: AtLeastOne


DEFAULT_STEPS = (
    StepsConfig(count=4, minutes=15),
    StepsConfig(count=12, minutes=30),
    StepsConfig(count=17, minutes=60),
)


class HorizonConfig(StrictModel):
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


class BinariesConfig(StrictModel):
    dhw: BinarySteps = 4
    battery: BinarySteps = 4
    ev: BinarySteps = 4
    grid: BinarySteps = 4


class SolverConfig(StrictModel):
    mode: Literal["milp", "relaxed"] = "milp"
    time_limit_s: Positive = 10.0
    mip_rel_gap: Annotated[Num, require(lambda v: 0 <= v < 1, "must be in [0, 1)")] = 0.01
    threads: AtLeastOne = 1
    huber_segments: AtLeastOne = 4
    soc_slack_segments: AtLeastOne = 4
    binaries: BinariesConfig = BinariesConfig()


class FlexConfig(StrictModel):
    rho_h: Positive = 6.0
    reward_g_per_kwh: Positive = 1.0
    min_lead_time_min: Annotated[Num, require(lambda v: 0 <= v <= 1440, "must be in [0, 1440]")
                                 ] = 15
    tolerance_kw: Positive = 0.5
    rebound_horizon_h: Annotated[Num, require(lambda v: 0 <= v <= 24, "must be in [0, 24] h")
                                 ] = 3.0
    envelope_validity_min: AtLeastOne = 30
    grid_target_mode: bool = True
    power_margin_kw: Annotated[Num, require(lambda v: 0 <= v <= 5, "must be in [0, 5] kW")] = 0.5
    energy_margin_kwh: Annotated[Num, require(lambda v: 0 <= v <= 20,
                                              "must be in [0, 20] kWh")] = 0.5
    energy_margin_rel: Annotated[Num, require(lambda v: 0 <= v < 1, "must be in [0, 1)")] = 0.1
    plan_tolerance_share: Annotated[Num, require(lambda v: 0 < v <= 1,
                                                 "must be in (0, 1]")] = 0.5
    battery_reserve_kw: Annotated[Num, require(lambda v: 0 <= v <= 10,
                                               "must be in [0, 10] kW")] = 1.5
    comfort_margin_k: Annotated[Num, require(lambda v: 0 <= v <= 2, "must be in [0, 2] K")] = 0.3
    soc_headroom_pct: Annotated[Num, require(lambda v: 0 <= v <= 20,
                                             "must be in [0, 20] %")] = 3.0


class SiteConfig(StrictModel):
    site: SiteInfoConfig
    model_dt_min: Annotated[
        Count,
        require(lambda v: v >= 1 and 60 % v == 0, "must divide 60 (e.g. 5, 10, 15, 30, 60)"),
    ] = 15
    rooms: list[RoomConfig] = Field(min_length=1)
    space_heating: SpaceHeatingConfig
    dhw: DhwConfig
    battery: StationaryBatteryConfig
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
# Plausibility: limits (errors) and unusual but legal values (warnings)
#
# Every band of a schedule (default, each weekly rule, each exception) is checked; the message
# names the limit. Sources: Legionella multiply at 25–45 °C; their decimal reduction time is
# ≈ 2 min at 60 °C, 5–6 min at 55 °C and 80–124 min at 50 °C; WHO and HSE (ACOP L8) ask for hot
# water stored at ≥ 60 °C; heat-pump tanks run a weekly disinfection at ≈ 60 °C (the paper:
# 59–60 °C on Sunday 04:00–06:00). Rooms: WHO's housing guideline asks for ≥ 18 °C in the cold
# season, EN 16798-1 category II ends at 26 °C in summer; frost protection is the PLC's own job.

ROOM_BAND_C = (10.0, 30.0)  # a room's comfort band must lie within this range …
ROOM_MIN_WIDTH_K = 0.5      # … and be at least this wide (a room sensor's error; the MPC's
                            # planning band is kept ≥ 0.5 K wide)
ROOM_USUAL_C = (18.0, 26.0)  # outside: a warning
TANK_BAND_C = (20.0, 75.0)  # the tank's band (average temperature)
TANK_MIN_WIDTH_K = 1.0      # one on-step of the on/off heat pump adds ≈ 2 K
TANK_USUAL_C = (40.0, 65.0)  # below 40 °C no shower; above 65 °C scalding, a poor COP: warnings
LEGIONELLA_MIN_C = 55.0     # the weekly Legionella rule holds the tank at or above this …
LEGIONELLA_MIN_MINUTES = 60  # … for at least this long (≥ 10 decimal reductions at 55 °C)
LEGIONELLA_EXAMPLE = '- {days: [sun], from: "04:00", to: "06:00", band: [59.0, 60.0]}'
LONG_EXCEPTION_DAYS = 7     # a tank exception longer than a week can skip the weekly rule

_ROOM = (f"room comfort bands: {ROOM_BAND_C[0]:g}–{ROOM_BAND_C[1]:g} °C, "
         f"≥ {ROOM_MIN_WIDTH_K:g} K wide")
_TANK = f"tank bands: {TANK_BAND_C[0]:g}–{TANK_BAND_C[1]:g} °C, ≥ {TANK_MIN_WIDTH_K:g} K wide"
_LEGIONELLA = (f"the tank needs a weekly rule holding ≥ {LEGIONELLA_MIN_C:g} °C for "
               f"≥ {LEGIONELLA_MIN_MINUTES} min: Legionella die within minutes at 55–60 °C but "
               "take hours at 50 °C")


def _bands(schedule: BandScheduleConfig, loc: Loc) -> list[tuple[Loc, tuple[float, float]]]:
    """Every band of a schedule with its YAML location."""
    out: list[tuple[Loc, tuple[float, float]]] = [((*loc, "default"), schedule.default)]
    out += [((*loc, "weekly", i, "band"), r.band) for i, r in enumerate(schedule.weekly)]
    out += [((*loc, "exceptions", i, "band"), e.band) for i, e in enumerate(schedule.exceptions)]
    return out


def _band_limits(loc: Loc, band: tuple[float, float], limits: tuple[float, float],
                 min_width_k: float, what: str, rule: str) -> list[tuple[Loc, str, Any]]:
    lo, hi = band
    problems: list[tuple[Loc, str, Any]] = []
    if lo < limits[0]:
        problems.append((loc, f"lower bound {lo:g} °C is below the limit for {what}, "
                              f"{limits[0]:g} °C ({rule})", band))
    if hi > limits[1]:
        hint = "; °F? temperatures are in °C" if what == "a room" and hi > 50 else ""
        problems.append((loc, f"upper bound {hi:g} °C is above the limit for {what}, "
                              f"{limits[1]:g} °C ({rule}{hint})", band))
    if hi - lo < min_width_k - 1e-9:
        problems.append((loc, f"{hi - lo:g} K wide, narrower than the minimum for {what}, "
                              f"{min_width_k:g} K ({rule})", band))
    return problems


def _longest_hot_minutes(rules) -> int:
    """The longest stretch of the week the given weekly rules cover without a break: rules that
    touch are one stretch (a rule split at midnight, as the schedule format asks)."""
    week = 7 * 1440
    spans = sorted((d * 1440 + r.start, d * 1440 + r.end) for r in rules for d in r.days)
    merged: list[list[int]] = []
    for a, b in spans:
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    if len(merged) > 1 and merged[-1][1] >= week and merged[0][0] == 0:  # Sunday → Monday
        merged[0][0] = merged.pop()[0] - week
    return max((b - a for a, b in merged), default=0)


def _legionella(dhw: DhwConfig) -> list[tuple[Loc, str, Any]]:
    """The tank's weekly Legionella rule: required unless ``dhw.legionella.disabled``."""
    if dhw.legionella is not None and dhw.legionella.disabled:
        return []
    weekly = dhw.band.weekly
    hot = [i for i, r in enumerate(weekly) if r.band[0] >= LEGIONELLA_MIN_C]
    if _longest_hot_minutes([weekly[i] for i in hot]) >= LEGIONELLA_MIN_MINUTES:
        return []
    off = ('; or, if the tank is disinfected otherwise, switch the rule off with '
           'dhw.legionella: {disabled: true, reason: "…"}')
    if hot:  # hot enough, too short
        i = max(hot, key=lambda j: weekly[j].end - weekly[j].start)
        r = weekly[i]
        return [(("dhw", "band", "weekly", i, "to"),
                 f"the Legionella rule lasts {r.end - r.start} min, less than "
                 f"{LEGIONELLA_MIN_MINUTES} min ({_LEGIONELLA}){off}", NO_VALUE)]
    if weekly:  # rules, none hot enough: the warmest one is meant as the Legionella rule
        i = max(range(len(weekly)), key=lambda j: weekly[j].band[0])
        lo = weekly[i].band[0]
        return [(("dhw", "band", "weekly", i, "band"),
                 f"not a Legionella rule: lower bound {lo:g} °C is below "
                 f"{LEGIONELLA_MIN_C:g} °C ({_LEGIONELLA}){off}", weekly[i].band)]
    return [(("dhw", "band", "weekly"),
             f"no Legionella rule: {_LEGIONELLA}; add one, e.g. {LEGIONELLA_EXAMPLE}{off}",
             NO_VALUE)]


def _plausibility(cfg: SiteConfig) -> list[tuple[Loc, str, Any]]:
    """Values outside the plausibility limits (errors), as (loc, message, offending value)."""
    problems: list[tuple[Loc, str, Any]] = []
    for i, room in enumerate(cfg.rooms):
        for loc, band in _bands(room.comfort, ("rooms", i, "comfort")):
            problems += _band_limits(loc, band, ROOM_BAND_C, ROOM_MIN_WIDTH_K, "a room", _ROOM)
    for loc, band in _bands(cfg.dhw.band, ("dhw", "band")):
        problems += _band_limits(loc, band, TANK_BAND_C, TANK_MIN_WIDTH_K, "the tank", _TANK)
    return problems + _legionella(cfg.dhw)


def site_warnings(cfg: SiteConfig) -> list[tuple[Loc, str, Any]]:
    """Unusual but legal values, as (loc, message, value): printed by ``check-config``, logged
    by the service; never fatal."""
    out: list[tuple[Loc, str, Any]] = []
    usual = ROOM_USUAL_C
    for i, room in enumerate(cfg.rooms):
        for loc, (lo, hi) in _bands(room.comfort, ("rooms", i, "comfort")):
            if lo < usual[0]:
                out.append((loc, f"lower bound {lo:g} °C is unusually low for an occupied room "
                                 f"(WHO: ≥ {usual[0]:g} °C in the cold season; the limit is "
                                 f"{ROOM_BAND_C[0]:g} °C)", (lo, hi)))
            if hi > usual[1]:
                out.append((loc, f"upper bound {hi:g} °C is unusually high for a room "
                                 f"(EN 16798-1 category II: ≤ {usual[1]:g} °C; the limit is "
                                 f"{ROOM_BAND_C[1]:g} °C)", (lo, hi)))
    tank = cfg.dhw.band
    for loc, (lo, hi) in _bands(tank, ("dhw", "band")):
        if lo < TANK_USUAL_C[0]:
            out.append((loc, f"lower bound {lo:g} °C: a tank below {TANK_USUAL_C[0]:g} °C "
                             "cannot give a 40 °C shower, and 25–45 °C is where Legionella "
                             "multiply", (lo, hi)))
        if hi > TANK_USUAL_C[1]:
            out.append((loc, f"upper bound {hi:g} °C is above {TANK_USUAL_C[1]:g} °C: scalding "
                             "risk at the taps and a poor heat-pump COP; most heat-pump tanks "
                             "stop at 60–65 °C", (lo, hi)))
    for i, e in enumerate(tank.exceptions):
        days = (e.end - e.start).total_seconds() / 86400
        if days > LONG_EXCEPTION_DAYS and e.band[0] < LEGIONELLA_MIN_C:
            out.append((("dhw", "band", "exceptions", i), f"lasts {days:g} days below "
                        f"{LEGIONELLA_MIN_C:g} °C: an exception wins over the weekly rules, so "
                        "the tank skips its Legionella rule meanwhile", NO_VALUE))
    leg = cfg.dhw.legionella
    if leg is not None and leg.disabled:
        out.append((("dhw", "legionella"), f"the weekly Legionella rule is switched off: "
                                           f"{leg.reason.strip()}", NO_VALUE))
    return out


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
        taper_band_pct=cfg.taper_band_pct,
        self_consumption_mode=getattr(cfg, "self_consumption_mode", False),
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
            array=None if cfg.pv.array is None else PvArray(**cfg.pv.array.model_dump()),
        ),
        grid=GridParams(big_m_kw=cfg.grid.big_m_kw),
        weights=Weights(**cfg.weights.model_dump()),
        horizon=GridSpec(tuple(b.minutes for b in cfg.horizon.blocks for _ in range(b.count))),
        solver=_solver(cfg.solver),
        flex=FlexParams(rho_h=cfg.flex.rho_h, reward_g_per_kwh=cfg.flex.reward_g_per_kwh,
                        min_lead_time_min=int(cfg.flex.min_lead_time_min),
                        tolerance_kw=cfg.flex.tolerance_kw,
                        rebound_horizon_h=cfg.flex.rebound_horizon_h,
                        envelope_validity_min=int(cfg.flex.envelope_validity_min),
                        grid_target_mode=cfg.flex.grid_target_mode,
                        power_margin_kw=cfg.flex.power_margin_kw,
                        energy_margin_kwh=cfg.flex.energy_margin_kwh,
                        energy_margin_rel=cfg.flex.energy_margin_rel,
                        plan_tolerance_share=cfg.flex.plan_tolerance_share,
                        battery_reserve_kw=cfg.flex.battery_reserve_kw,
                        comfort_margin_k=cfg.flex.comfort_margin_k,
                        soc_headroom_pct=cfg.flex.soc_headroom_pct),
    )


# ---------------------------------------------------------------------------------------------
# Public API


@dataclass(frozen=True)
class SiteCheck:
    """A valid site file: its ``SiteParams`` and its warnings (unusual but legal values), each
    as ``<yaml.path> (line N): <message> (got <value>)``."""

    site: SiteParams
    warnings: tuple[str, ...] = ()


def _parse(doc: YamlDocument) -> SiteCheck:
    def checks(cfg: SiteConfig) -> list[Problem]:
        # the value as written, else the checked one
        found = _cross_checks(cfg) + _plausibility(cfg)
        return [doc.at(loc, msg, value) for loc, msg, value in found]

    cfg = validate(doc, SiteConfig, "site configuration", checks=checks)
    warnings = tuple(dict.fromkeys(": ".join(doc.entry(doc.at(loc, msg, value)))
                                   for loc, msg, value in site_warnings(cfg)))
    return SiteCheck(to_site_params(cfg), warnings)


def parse_site_config(data: dict, source: str = "<dict>") -> SiteParams:
    """Validate an already-loaded mapping (same rules as the file; no line numbers)."""
    return _parse(document(data, source)).site


def load_site_config(path: str | Path) -> SiteParams:
    """Read, validate and convert the site YAML file; ``ConfigError`` lists every problem."""
    return _parse(read_yaml(path)).site


def check_site_config(path: str | Path) -> SiteCheck:
    """``load_site_config`` with the warnings (``SiteCheck``); ``ConfigError`` as there."""
    return _parse(read_yaml(path))


def check_config_main(path: str | Path) -> int:
    """``check-config``: print OK and a summary (exit code 0) or every problem to stderr (1)."""
    try:
        checked = check_site_config(path)
    except ConfigError as err:
        count = f"{len(err.problems)} problem" + ("s" if len(err.problems) != 1 else "")
        print(f"{path}: {count}", file=sys.stderr)
        for where, message in err.problems:
            print(f"{where}: {message}", file=sys.stderr)
        return 1
    site = checked.site
    steps = site.horizon.step_minutes
    n = len(checked.warnings)
    print(
        f"OK: {path} (site {site.name}: {len(site.rooms)} rooms, "
        f"horizon {len(steps)} steps / {sum(steps) / 60:g} h)"
        + (f", {n} warning" + ("s" if n != 1 else "") if n else "")
    )
    for warning in checked.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return 0
