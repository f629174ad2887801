"""Pydantic models of the twin's YAML (``StrictModel``: unknown keys refused, frozen): types,
ranges, defaults.

Field by field documentation: ``config/twin.example.yaml``. Loading, cross-section checks, error
reporting and the conversion to ``TwinParams`` live in ``twin.config``.
"""

from __future__ import annotations

from datetime import datetime
from functools import partial
from typing import Annotated, Literal

from pydantic import (
    AfterValidator,
    AllowInfNan,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
)

from prosumer_daemon.yamlconfig import (
    StrictModel,
    check_timezone,
    parse_clock,
    parse_local_datetime,
    require,
)

# ---------------------------------------------------------------------------------- value types

Num = Annotated[float, Strict(), AllowInfNan(False)]
Int = Annotated[int, Strict()]
Pos = Annotated[Num, require(lambda v: v > 0, "must be > 0")]
NonNeg = Annotated[Num, require(lambda v: v >= 0, "must be ≥ 0")]
Frac = Annotated[Num, require(lambda v: 0 <= v <= 1, "must be in [0, 1]")]
Eff = Annotated[Num, require(lambda v: 0 < v <= 1, "must be in (0, 1]")]
Pct = Annotated[Num, require(lambda v: 0 <= v <= 100, "must be in [0, 100] %")]
Azimuth = Annotated[Num, require(lambda v: 0 <= v <= 360, "must be in [0, 360] degrees")]
Profile = Annotated[list[Frac], Field(min_length=24, max_length=24)]


_CLOCK_MESSAGE = 'must be a local time "HH:MM" from 00:00 to 24:00'

Clock = Annotated[int, BeforeValidator(
    partial(parse_clock, message=_CLOCK_MESSAGE, two_digit_hours=False))]
LocalTime = Annotated[datetime, BeforeValidator(partial(parse_local_datetime, accept_dates=False))]


# --------------------------------------------------------------------------------------- schema


class TwinInfo(StrictModel):
    name: str = Field(min_length=1)
    timezone: Annotated[str, AfterValidator(check_timezone)] = "Europe/Zurich"
    dt_s: Annotated[Int, require(lambda v: 1 <= v <= 60 and 60 % v == 0,
                                 "must divide 60 (e.g. 60, 30, 20, 15, 10)")] = 60
    pwm_period_min: Annotated[Int, require(lambda v: v >= 1 and 15 % v == 0,
                                           "must divide 15 (1, 3, 5 or 15)")] = 15


class GlazingCfg(StrictModel):
    aperture_m2: NonNeg
    azimuth_deg: Azimuth | None = 180.0


class RoomCfg(StrictModel):
    model_config = ConfigDict(coerce_numbers_to_str=True)
    name: str = Field(min_length=1)
    c_air_kwh_per_k: Pos
    c_slab_kwh_per_k: Pos
    ua_air_slab_kw_per_k: Pos
    ua_air_amb_kw_per_k: NonNeg
    ua_slab_amb_kw_per_k: NonNeg = 0.0
    ua_air_boundary_kw_per_k: NonNeg = 0.0
    glazing: list[GlazingCfg] = []
    solar_to_slab_frac: Frac = 0.6
    internal_gain_peak_kw: NonNeg = 0.0
    internal_to_slab_frac: Frac = 0.3
    phi_on_kw: Pos = 2.0


class AdjacencyCfg(StrictModel):
    model_config = ConfigDict(coerce_numbers_to_str=True)
    rooms: tuple[str, str]
    ua_kw_per_k: NonNeg


class OccupancyCfg(StrictModel):
    weekday: Profile
    weekend: Profile
    daily_variation_std: NonNeg = 0.0


class WindowEventCfg(StrictModel):
    model_config = ConfigDict(coerce_numbers_to_str=True, populate_by_name=True)
    room: str
    start: LocalTime = Field(alias="from")
    end: LocalTime = Field(alias="to")
    ua_kw_per_k: NonNeg


class AiringCfg(StrictModel):
    model_config = ConfigDict(coerce_numbers_to_str=True)
    rooms: list[str] = Field(min_length=1)
    events_per_day: NonNeg
    duration_min: tuple[Pos, Pos]
    between: tuple[Clock, Clock]
    ua_kw_per_k: NonNeg


class WindowsCfg(StrictModel):
    events: list[WindowEventCfg] = []
    airing: AiringCfg | None = None


class CopCfg(StrictModel):
    carnot_efficiency: Eff = 0.45
    condenser_approach_k: NonNeg = 3.0
    evaporator_approach_k: NonNeg = 6.0
    min_lift_k: Pos = 10.0
    cop_min: Pos = 1.0
    cop_max: Pos = 8.0
    defrost_penalty_frac: Annotated[Num, require(lambda v: 0 <= v < 1, "must be in [0, 1)")] = 0.0
    defrost_band_c: tuple[Num, Num] = (-7.0, 4.0)


class ActuationCfg(StrictModel):
    bias_std: NonNeg = 0.0
    noise_std: NonNeg = 0.0


class HeatingCurveCfg(StrictModel):
    t_supply_design_c: Num = 32.0
    t_amb_design_c: Annotated[Num, require(lambda v: v < 20, "must be below 20 °C")] = -8.0
    t_supply_at_20c_c: Num = 24.0
    t_supply_min_c: Num = 22.0
    t_supply_max_c: Num = 40.0


class SpaceHeatingCfg(StrictModel):
    phi_max_kw: Pos
    p_aux_kw: NonNeg = 0.0
    min_on_min: NonNeg = 5.0
    supply_mode: Literal["panel", "heating_curve"] = "panel"
    panel_delta_k: NonNeg = 6.0
    heating_curve: HeatingCurveCfg = HeatingCurveCfg()
    cop: CopCfg = CopCfg()
    actuation: ActuationCfg = ActuationCfg()


class DhwHeatPumpCfg(StrictModel):
    condenser_layers: tuple[Int, Int]
    phi_nominal_kw: Pos
    t_cond_ref_c: Num = 50.0
    t_source_ref_c: Num = 7.0
    capacity_per_k_cond: Num = -0.008
    capacity_per_k_source: Num = 0.02
    source: Literal["ambient", "plant_room"] = "ambient"
    t_cutout_c: Num = 65.0
    cutout_hysteresis_k: NonNeg = 3.0
    cop: CopCfg = CopCfg(condenser_approach_k=5.0)
    actuation: ActuationCfg = ActuationCfg()


class TankCfg(StrictModel):
    volume_l: Pos
    layers: Annotated[Int, require(lambda v: 6 <= v <= 200,
                                   "must be an integer from 6 to 200 (a stratified tank)")]
    ua_kw_per_k: NonNeg
    height_to_diameter: Pos = 2.5
    k_eff_w_per_m_k: NonNeg = 1.2
    rho_cp_kj_per_l_k: Pos = 4.12
    t_plant_room_c: Num = 18.0
    t_cold_c: Num = 10.0
    t_tap_c: Num = 40.0
    tap_flow_l_per_min: Pos = 6.0
    top_sensor_layer: Int | None = None
    heat_pump: DhwHeatPumpCfg


class StorageCfg(StrictModel):
    capacity_kwh: Pos
    p_ch_max_kw: NonNeg
    p_ds_max_kw: NonNeg
    eta_ch: Eff
    eta_ds: Eff
    self_discharge_pct_per_day: Annotated[Num, require(lambda v: 0 <= v < 100,
                                                       "must be in [0, 100) % per day")] = 0.0
    taper_band_pct: Annotated[Num, require(lambda v: 0 <= v < 50, "must be in [0, 50) %")] = 0.0


class PvCfg(StrictModel):
    latitude_deg: Annotated[Num, require(lambda v: -90 <= v <= 90, "must be in [-90, 90]")]
    longitude_deg: Annotated[Num, require(lambda v: -180 <= v <= 180, "must be in [-180, 180]")]
    tilt_deg: Annotated[Num, require(lambda v: 0 <= v <= 90, "must be in [0, 90] degrees")]
    azimuth_deg: Azimuth
    p_dc0_kw: NonNeg
    p_ac0_kw: Pos
    gamma_pdc_per_k: Num = -0.0037
    system_loss_frac: Annotated[Num, require(lambda v: 0 <= v < 1, "must be in [0, 1)")] = 0.14
    albedo: Frac = 0.2
    u0_w_per_m2_k: Pos = 25.0
    u1_w_s_per_m3_k: NonNeg = 6.84
    wind_m_per_s: NonNeg = 1.5
    iam_b0: NonNeg = 0.05
    eta_inv_nom: Eff = 0.96


class GridTargetCfg(StrictModel):
    meter_delay_s: NonNeg = 1.0
    response_tau_s: NonNeg = 2.0
    ramp_kw_per_s: Pos = 2.0
    meter_bias_rel: Annotated[Num, require(lambda v: 0 <= v < 0.2, "must be in [0, 0.2)")] = 0.01
    meter_noise_rel: Annotated[Num, require(lambda v: 0 <= v < 0.5, "must be in [0, 0.5)")] = 0.005


class SensorsCfg(StrictModel):
    t_room_c: NonNeg = 0.0
    t_dhw_c: NonNeg = 0.0
    soc_pct: NonNeg = 0.0
    p_rel: NonNeg = 0.0
    dhw_draw_rel: NonNeg = 0.0


class InitialCfg(StrictModel):
    model_config = ConfigDict(coerce_numbers_to_str=True)
    t_room_c: Num | dict[str, Num]
    t_slab_c: Num | dict[str, Num] | None = None
    t_dhw_c: Num | list[Num] = 50.0
    soc_bat_pct: Pct = 50.0
    soc_ev_pct: Pct = 50.0


class TwinCfg(StrictModel):
    twin: TwinInfo
    rooms: list[RoomCfg] = Field(min_length=1)
    adjacency: list[AdjacencyCfg] = []
    t_boundary_c: Num = 20.0
    occupancy: OccupancyCfg
    windows: WindowsCfg = WindowsCfg()
    space_heating: SpaceHeatingCfg
    dhw: TankCfg
    battery: StorageCfg
    ev: StorageCfg
    pv: PvCfg
    sensors: SensorsCfg = SensorsCfg()
    grid_target: GridTargetCfg = GridTargetCfg()
    initial: InitialCfg
