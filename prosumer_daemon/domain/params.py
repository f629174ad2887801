"""Frozen parameter dataclasses for every asset and for the optimisation.

Plain data, no IO. The YAML schema in ``prosumer_daemon.config`` validates user input and
converts it into these objects; everything inside the core takes these, never dicts.

Discrete-time model coefficients are given for the *base step* ``SiteParams.model_dt_min``
(15 min by default) and resampled exactly onto coarser steps by ``prosumer_daemon.models.resample``.
Units are in the field names (kW, kWh, °C, %, h, g/kWh); signs follow the paper: consumption
positive, PV output and discharging negative.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class BandRule:
    """A weekly band override: on ``weekdays`` (0 = Monday) from ``start_min`` to ``end_min``
    (minutes after local midnight, end exclusive, end may be 1440) the band is [lo_c, hi_c]."""

    weekdays: tuple[int, ...]
    start_min: int
    end_min: int
    lo_c: float
    hi_c: float


@dataclass(frozen=True)
class BandException:
    """A dated override in local time: from ``start_local`` to ``end_local`` (ISO, naive local)."""

    start_local: str
    end_local: str
    lo_c: float
    hi_c: float


@dataclass(frozen=True)
class BandSchedule:
    """A comfort band as a local-time weekly schedule: default band, weekly rules (later rules win),
    dated exceptions (win over rules)."""

    default_lo_c: float
    default_hi_c: float
    rules: tuple[BandRule, ...] = ()
    exceptions: tuple[BandException, ...] = ()
    plan_margin_k: float = 0.0  # the MPC plans above lo + m (back-off, see optimization.inputs)
    plan_margin_hi_k: float = 0.0  # … and below hi − m_hi


@dataclass(frozen=True)
class RoomParams:
    """One room (eqn:sh_model) on the base step:
    T[k+1] = a·T[k] + b_kw·φ[k] + e_amb·T_amb[k] + e_irr·G[k] + c_k.

    ``b_k_per_kwh_step``: K per kW of thermal input held for one base step;
    ``e_amb``: per K of ambient; ``e_irr_k_per_w_m2``: K per W/m² of irradiance;
    ``c_k``: constant offset per step (internal gains), K.
    """

    name: str
    a: float
    b_k_per_kw: float
    e_amb: float
    e_irr_k_per_w_m2: float
    c_k: float
    band: BandSchedule
    phi_max_kw: float | None = None


@dataclass(frozen=True)
class SpaceHeatingParams:
    """Space-heating heat pump (eqn:sh_cop, eqn:power_up_low_constr_SH)."""

    cop: float
    p_max_kw: float


@dataclass(frozen=True)
class DhwParams:
    """DHW tank and on/off heat pump (eqn:dhw_model … eqn:power_up_low_constr_DHW), base step:
    T[k+1] = a·T[k] + b_k_per_kw·φ[k] + e_k_per_l·m_draw[k] + e_amb·T_amb[k] + c_k
    with m_draw in litres per base step."""

    a: float
    b_k_per_kw: float
    e_k_per_l: float
    c_k: float
    cop: float
    p_max_kw: float
    band: BandSchedule
    e_amb: float = 0.0


@dataclass(frozen=True)
class BatteryParams:
    """Stationary battery or EV (eqn:ebat_model … eqn:EV_soc_bound_dep), SOC in %.

    ``self_loss_pct_per_h``: relative loss of stored energy per hour.
    ``departure_soc_pct``: EV only, the target at each departure (soft, DESIGN §4).
    ``taper_band_pct``: within this band of full (empty) the BMS derates the charge (discharge)
    limit linearly to zero (CC-CV); every plan and bound keeps to it (0: no derating).
    ``self_consumption_mode``: battery only, see the field.
    """

    capacity_kwh: float
    p_ch_max_kw: float
    p_ds_max_kw: float
    eta_ch: float
    eta_ds: float
    self_loss_pct_per_h: float
    soc_min_pct: float
    departure_soc_pct: float | None = None
    departure_margin_pct: float = 0.0  # EV: the MPC plans for the target + this margin
    taper_band_pct: float = 0.0
    # battery only: the inverter has its own self-consumption mode, and the MPC hands a step to
    # it when its plan balances the house with the battery (see ``optimization.mpc``)
    self_consumption_mode: bool = False


@dataclass(frozen=True)
class PvArray:
    """Where the PV array is and how it faces (for plane-of-array irradiance): degrees, azimuth
    clockwise from north."""

    latitude_deg: float
    longitude_deg: float
    tilt_deg: float
    azimuth_deg: float
    albedo: float = 0.2


@dataclass(frozen=True)
class PvParams:
    """PV regression eqn:pv: P̂_pv = β0 + β1·G + β2·T_amb (kW, ≤ 0), G in W/m² (GHI, or the
    plane-of-array irradiance of ``array`` when the forecaster transposes)."""

    beta0_kw: float
    beta1_kw_per_w_m2: float
    beta2_kw_per_c: float
    curtailment: bool = False
    array: PvArray | None = None


@dataclass(frozen=True)
class GridParams:
    """Grid connection: big-M of eqn:net_exchange_max/min in kW."""

    big_m_kw: float


@dataclass(frozen=True)
class Weights:
    """Objective weights (eqn:cost_function) in g CO₂-equivalent per unit penalty·h.

    w1: above-band slacks (rooms, tank), Huber; w2: below-band slacks, Huber;
    w3: squared SOC slacks (% ²); w4: squared tracking error (kW²) during a DSO request;
    w_ev_departure: linear, per % of departure SOC missed (DESIGN §4 deviation 1);
    terminal_share: the energy stored at the horizon's end (battery, EV, tank; electric
    equivalent) is credited at this share of the horizon's mean carbon intensity (0: no terminal
    value, the paper; see ``optimization.problem``).
    """

    w1: float
    w2: float
    w3: float
    w4: float
    w_ev_departure: float
    huber_delta_k: float
    terminal_share: float = 0.0


BinarySteps = int | None  # number of leading steps with binaries; None = all steps


@dataclass(frozen=True)
class SolverOptions:
    """Solver policy (DESIGN §4)."""

    mode: str = "milp"  # "milp" (HiGHS) or "relaxed" (Clarabel, exact penalties)
    time_limit_s: float = 10.0
    mip_rel_gap: float = 0.01
    threads: int = 1
    huber_segments: int = 4
    soc_slack_segments: int = 4
    dhw_binary_steps: BinarySteps = 4
    battery_binary_steps: BinarySteps = 4
    ev_binary_steps: BinarySteps = 4
    grid_binary_steps: BinarySteps = 4


@dataclass(frozen=True)
class FlexParams:
    """Flexibility envelope and DSO requests (DESIGN §5).

    ``rho_h``: time constant of the decaying weight e^{−t/ρ} of the bound objectives J↑/J↓;
    ``reward_g_per_kwh``: size of that reward, small next to the comfort weights so the bounds do
    not buy comfort violations; ``min_lead_time_min``: a request must start at least this long
    after it arrives; ``tolerance_kw``: default tracking tolerance; ``rebound_horizon_h``: how long
    after a window delivery is watched for rebound; ``envelope_validity_min``: an envelope's
    lifetime after its cycle; ``grid_target_mode``: during an accepted window the battery
    inverter holds the flexible sum at the requested power itself (its grid-setpoint mode; the
    inverter's point map must have ``p_flex_target_kw`` and ``flex_target_enable``); off: the
    15-min setpoints are followed open loop. ``power_margin_kw`` / ``energy_margin_kwh``: what the
    published envelope keeps back from the computed limits and energy bounds (never past the
    baseline), so a request at the edge leaves the plant headroom for what the models and
    forecasts do not see (heat-pump switching, battery taper, forecast errors);
    ``energy_margin_rel``: the share of the energy room (bound − baseline) kept back at first —
    the FlexService raises it, from the measured delivery shortfalls, as requests settle;
    ``plan_tolerance_share``: the verification and the MPC hold an accepted window within this
    share of the request's tolerance, so what the plan does not foresee (heat-pump switching, a
    battery tapering near full) has the rest of the tolerance to land in.
    ``battery_reserve_kw``: with ``grid_target_mode``, the battery power a plan keeps free in each
    direction on window steps (and the energy bounds on every step), so the inverter's loop can
    absorb what the other assets do differently from the plan within a quarter hour.
    ``soc_headroom_pct``: on window steps (and in the energy bounds) battery and EV keep this
    much charge free below 100 % and the battery as much above 0 % (a store already beyond
    only may not go further): room for what the held power meets off-plan.
    ``comfort_margin_k``: from a window's start to its end plus the rebound horizon, the MPC and
    the verification plan the rooms this much above their lower bound (soft, like the bound):
    a reserve against disturbances the plan cannot see while the power is held.
    """

    rho_h: float = 6.0
    reward_g_per_kwh: float = 1.0
    min_lead_time_min: int = 15
    tolerance_kw: float = 0.5
    rebound_horizon_h: float = 3.0
    envelope_validity_min: int = 30
    grid_target_mode: bool = True
    power_margin_kw: float = 0.5
    energy_margin_kwh: float = 0.5
    energy_margin_rel: float = 0.1
    plan_tolerance_share: float = 0.5
    battery_reserve_kw: float = 1.5
    comfort_margin_k: float = 0.3
    soc_headroom_pct: float = 3.0


@dataclass(frozen=True)
class GridSpec:
    """The optimisation time grid: step lengths in minutes (multiples of the base step)."""

    step_minutes: tuple[int, ...]


@dataclass(frozen=True)
class SiteParams:
    """Everything the controller needs to know about one site."""

    name: str
    timezone: str
    model_dt_min: int
    rooms: tuple[RoomParams, ...]
    space_heating: SpaceHeatingParams
    dhw: DhwParams
    battery: BatteryParams
    ev: BatteryParams
    pv: PvParams
    grid: GridParams
    weights: Weights
    horizon: GridSpec
    solver: SolverOptions = field(default_factory=SolverOptions)
    flex: FlexParams = field(default_factory=FlexParams)

    @property
    def room_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.rooms)

    @property
    def battery_reserve_kw(self) -> float:
        """The battery power kept free in each direction during windows (0 without the
        grid-target mode; at most 40 % of the smaller power limit, so a band remains)."""
        f, b = self.flex, self.battery
        if not f.grid_target_mode:
            return 0.0
        return min(f.battery_reserve_kw, 0.4 * min(b.p_ch_max_kw, b.p_ds_max_kw))
