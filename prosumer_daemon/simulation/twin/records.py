"""Plain data the twin exchanges with its user: command, measurement, state, step record.

Units in the names (kW, kWh, °C, %, L, h); times are aware UTC datetimes. Signs as the paper:
consumption positive; PV output and battery/EV discharging negative; grid import ``p_gtb_kw ≥ 0``,
export ``p_btg_kw ≤ 0``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime


@dataclass(frozen=True)
class TwinCommand:
    """Setpoints for one step, held over it.

    ``phi_sh_kw``: requested mean *thermal* power per room [kW] (missing rooms: 0), realised by
    PWM; ``dhw_on``: DHW heat pump on for the step; ``p_bat_kw`` / ``p_ev_kw``: AC power, charge
    > 0 (the EV's is ignored while it is away); ``p_pv_limit_kw``: inverter AC limit [kW, ≥ 0]
    or None (no curtailment); ``p_flex_target_kw``: grid-target mode of the battery inverter
    during a DSO window — it then sets its power every sub-step so that SH + DHW + battery + EV +
    PV equals the target as far as its limits allow, and ``p_bat_kw`` is ignored;
    ``battery_self_consumption``: the inverter's own self-consumption mode — every sub-step it
    reads the meter (everything else: loads, heat pumps, EV, PV) and charges from the PV surplus
    or discharges to cover the net demand, never from the grid; ``p_bat_kw`` is ignored;
    ``p_import_cap_kw`` / ``p_export_cap_kw``: the inverter's grid-limit mode during a DSO limit
    window — it follows ``p_bat_kw`` but discharges (charges) more where the metered grid import
    (export) would exceed the cap, with the grid-target loop's meter and dynamics.
    """

    phi_sh_kw: Mapping[str, float] = field(default_factory=dict)
    dhw_on: bool = False
    p_bat_kw: float = 0.0
    p_ev_kw: float = 0.0
    p_pv_limit_kw: float | None = None
    p_flex_target_kw: float | None = None
    battery_self_consumption: bool = False
    p_import_cap_kw: float | None = None
    p_export_cap_kw: float | None = None


@dataclass(frozen=True)
class TwinMeasurement:
    """What the controller's historian would show at ``t_utc``; sensor noise included unless this
    is ``.truth``. ``p_pv_kw`` (≤ 0), ``p_fix_kw`` and ``dhw_draw_l`` (mixed tap water, litres)
    belong to the last completed step (before the first step: the input interval ending at the
    start, NaN if the inputs do not contain it). ``soc_ev_pct`` is the car's SOC also while away.
    """

    t_utc: datetime
    t_room_c: dict[str, float]
    t_dhw_avg_c: float
    t_dhw_top_c: float
    soc_bat_pct: float
    soc_ev_pct: float
    ev_connected: bool
    p_pv_kw: float
    p_fix_kw: float
    dhw_draw_l: float
    truth: TwinMeasurement | None = None


@dataclass(frozen=True)
class TwinState:
    """The full true state (for tests, plots and KPIs; the controller never sees it)."""

    t_utc: datetime
    t_air_c: dict[str, float]
    t_slab_c: dict[str, float]
    t_dhw_layers_c: tuple[float, ...]
    e_bat_kwh: float
    e_ev_kwh: float
    soc_bat_pct: float
    soc_ev_pct: float
    ev_connected: bool

    @property
    def t_dhw_avg_c(self) -> float:
        return sum(self.t_dhw_layers_c) / len(self.t_dhw_layers_c)


@dataclass(frozen=True)
class EnergyBalance:
    """Heat flows over a step [kWh]: heat pump input, gains (solar + internal), losses (to
    ambient, boundary or plant room), net exchange to neighbouring rooms, hot water drawn
    (relative to cold water) and the change of stored heat. ``residual_kwh`` is 0 up to rounding."""

    heat_in_kwh: float
    gains_kwh: float
    loss_kwh: float
    exchange_out_kwh: float
    drawn_kwh: float
    stored_delta_kwh: float

    @property
    def residual_kwh(self) -> float:
        return (self.heat_in_kwh + self.gains_kwh - self.loss_kwh - self.exchange_out_kwh
                - self.drawn_kwh - self.stored_delta_kwh)

    @property
    def scale_kwh(self) -> float:
        """Sum of the magnitudes of all terms (the reference for a relative residual)."""
        return (abs(self.heat_in_kwh) + abs(self.gains_kwh) + abs(self.loss_kwh)
                + abs(self.exchange_out_kwh) + abs(self.drawn_kwh) + abs(self.stored_delta_kwh))


@dataclass(frozen=True)
class StepRecord:
    """What happened during one ``DigitalTwin.step``: powers are means over the step [kW].

    ``p_gtb_kw`` / ``p_btg_kw`` are the means of the sub-step import / export, so import and export
    within one step are not netted (p_gtb_kw + p_btg_kw = p_net_kw). Temperatures and SOCs are the
    true values at the end of the step. ``dhw_cutout``: the high-limit thermostat kept the DHW heat
    pump off while it was commanded on; ``dhw_tap_shortfall_kwh``: heat missing because the top of
    the tank was colder than the tap temperature; ``ev_departures``: (time, SOC %) of each
    departure in the step; ``window_open_frac``: share of the step with a window open per room.
    """

    t_start_utc: datetime
    t_end_utc: datetime
    p_sh_kw: float
    phi_sh_kw: dict[str, float]
    p_dhw_kw: float
    phi_dhw_kw: float
    p_bat_kw: float
    p_ev_kw: float
    p_pv_kw: float
    p_pv_available_kw: float
    p_fix_kw: float
    p_net_kw: float
    p_gtb_kw: float
    p_btg_kw: float
    cop_sh: float | None
    cop_dhw: float | None
    t_amb_c: float
    dhw_draw_l: float
    dhw_hot_l: float
    dhw_tap_shortfall_kwh: float
    dhw_cutout: bool
    ev_connected: bool
    ev_connected_frac: float
    ev_trip_kwh: float
    ev_trip_shortfall_kwh: float
    ev_departures: tuple[tuple[datetime, float], ...]
    window_open_frac: dict[str, float]
    t_room_c: dict[str, float]
    t_slab_c: dict[str, float]
    t_dhw_avg_c: float
    t_dhw_top_c: float
    t_dhw_layers_c: tuple[float, ...]
    soc_bat_pct: float
    soc_ev_pct: float
    rooms: dict[str, EnergyBalance]
    room_network: EnergyBalance
    tank: EnergyBalance

    @property
    def duration_h(self) -> float:
        return (self.t_end_utc - self.t_start_utc).total_seconds() / 3600.0
