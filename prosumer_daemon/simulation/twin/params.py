"""Frozen parameters of the digital twin (plant simulator); built by ``twin.config`` from YAML.

These are the *plant's* parameters, deliberately independent of the controller's
(``prosumer_daemon.domain.params``): the twin never reads the controller's models or numbers, so
the mismatch between the two is real. Every field is documented in ``config/twin.example.yaml``.

Units are in the names: kW, kWh, kWh/K, kW/K, °C, K, %, h, min, s, m², L, degrees.
Naive ``datetime`` values are local wall time in ``TwinParams.timezone``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from datetime import datetime
from typing import Literal


@dataclass(frozen=True)
class Glazing:
    """One glazed façade (or skylight): ``aperture_m2`` = window area × g-value × frame factor;
    ``azimuth_deg`` clockwise from north (180 = south), None = horizontal (receives GHI)."""

    aperture_m2: float
    azimuth_deg: float | None = 180.0


@dataclass(frozen=True)
class RoomTwinParams:
    """Two-node room: air (+ furniture, light walls) and the slow ceiling-panel/slab node.

    The heat pump's heat goes into the slab node; solar and internal gains are split between the
    two nodes; both lose heat to ambient; the air node also exchanges heat with a fixed-temperature
    boundary (corridor, neighbouring units) and, through ``TwinParams.adjacency``, other rooms.
    """

    name: str
    c_air_kwh_per_k: float
    c_slab_kwh_per_k: float
    ua_air_slab_kw_per_k: float
    ua_air_amb_kw_per_k: float
    ua_slab_amb_kw_per_k: float = 0.0
    ua_air_boundary_kw_per_k: float = 0.0
    glazing: tuple[Glazing, ...] = ()
    solar_to_slab_frac: float = 0.6
    internal_gain_peak_kw: float = 0.0
    internal_to_slab_frac: float = 0.3
    phi_on_kw: float = 2.0
    """Thermal power into the panel while the room's valve is open (PWM on-level)."""


@dataclass(frozen=True)
class Adjacency:
    """Conductance between the air nodes of two rooms (internal wall, door gaps)."""

    room_a: str
    room_b: str
    ua_kw_per_k: float


@dataclass(frozen=True)
class OccupancyParams:
    """Hourly local-time fractions (24 values in [0, 1]) of each room's peak internal gain, and a
    seeded day-to-day multiplicative variation (factor max(0, 1 + std·N(0, 1)), one per day)."""

    weekday: tuple[float, ...]
    weekend: tuple[float, ...]
    daily_variation_std: float = 0.0


@dataclass(frozen=True)
class WindowEvent:
    """A window opened in ``room`` from ``start_local`` to ``end_local`` (local wall time): adds
    ``ua_kw_per_k`` between the room's air node and ambient for that time."""

    room: str
    start_local: datetime
    end_local: datetime
    ua_kw_per_k: float


@dataclass(frozen=True)
class AiringParams:
    """Seeded random airing: per room and local day a Poisson number of openings with mean
    ``events_per_day``, starts uniform in [``window_start_min``, ``window_end_min``) after local
    midnight, durations uniform in [``duration_min_lo``, ``duration_min_hi``] minutes."""

    rooms: tuple[str, ...]
    events_per_day: float
    duration_min_lo: float
    duration_min_hi: float
    window_start_min: int
    window_end_min: int
    ua_kw_per_k: float


@dataclass(frozen=True)
class ActuationError:
    """Multiplicative error of delivered thermal power: (1 + bias + noise), with a bias drawn once
    per actuator from N(0, bias_std) and noise drawn per PWM period from N(0, noise_std)."""

    bias_std: float = 0.0
    noise_std: float = 0.0


@dataclass(frozen=True)
class CopParams:
    """COP = η·T_cond/(T_cond − T_evap) [K], T_cond = water + condenser approach, T_evap = source
    − evaporator approach; lift ≥ ``min_lift_k``; × (1 − defrost penalty) for an ambient source
    inside the frosting band; clipped to [cop_min, cop_max]."""

    carnot_efficiency: float = 0.45
    condenser_approach_k: float = 3.0
    evaporator_approach_k: float = 6.0
    min_lift_k: float = 10.0
    cop_min: float = 1.0
    cop_max: float = 8.0
    defrost_penalty_frac: float = 0.0
    defrost_band_c: tuple[float, float] = (-7.0, 4.0)


@dataclass(frozen=True)
class HeatingCurve:
    """Supply temperature linear in ambient: ``t_supply_at_20c_c`` at 20 °C, ``t_supply_design_c``
    at ``t_amb_design_c``, clipped to [t_supply_min_c, t_supply_max_c]."""

    t_supply_design_c: float = 32.0
    t_amb_design_c: float = -8.0
    t_supply_at_20c_c: float = 24.0
    t_supply_min_c: float = 22.0
    t_supply_max_c: float = 40.0


@dataclass(frozen=True)
class SpaceHeatingTwinParams:
    """Air-source heat pump for the ceiling panels, one on/off valve (PWM) per room."""

    cop: CopParams
    phi_max_kw: float
    """Heat pump thermal capacity; if the open valves ask for more, all are scaled down."""
    p_aux_kw: float = 0.0
    """Circulation pump etc., drawn while any valve is open."""
    supply_mode: Literal["panel", "heating_curve"] = "panel"
    panel_delta_k: float = 6.0
    """Panel mode: supply = warmest open room's slab temperature + ``panel_delta_k``."""
    heating_curve: HeatingCurve = HeatingCurve()
    min_on_min: float = 5.0
    actuation: ActuationError = ActuationError()


@dataclass(frozen=True)
class DhwHeatPumpParams:
    """Fixed-speed on/off heat pump whose condenser coil heats ``condenser_layers`` (inclusive,
    0 = bottom), the coldest water first (see ``twin.tank``). Thermal power
    φ = φ_nom·(1 + k_src·(T_src − T_src,ref) + k_cond·(T_w − T_cond,ref)) and the COP use T_w, the
    coldest condenser layer (condensing temperature T_w + approach). A high-limit thermostat
    stops the pump when T_w reaches ``t_cutout_c`` (all water around the coil is at the unit's
    maximum) and locks it out until T_w < ``t_cutout_c − cutout_hysteresis_k``."""

    condenser_layers: tuple[int, int]
    phi_nominal_kw: float
    cop: CopParams
    t_cond_ref_c: float = 50.0
    t_source_ref_c: float = 7.0
    capacity_per_k_cond: float = -0.008
    capacity_per_k_source: float = 0.02
    source: Literal["ambient", "plant_room"] = "ambient"
    t_cutout_c: float = 65.0
    cutout_hysteresis_k: float = 3.0
    actuation: ActuationError = ActuationError()


@dataclass(frozen=True)
class TankTwinParams:
    """Stratified hot-water tank: ``layers`` equal volumes, bottom (0) to top (layers − 1)."""

    volume_l: float
    layers: int
    ua_kw_per_k: float
    heat_pump: DhwHeatPumpParams
    height_to_diameter: float = 2.5
    k_eff_w_per_m_k: float = 1.2
    rho_cp_kj_per_l_k: float = 4.12
    t_plant_room_c: float = 18.0
    t_cold_c: float = 10.0
    t_tap_c: float = 40.0
    tap_flow_l_per_min: float = 6.0
    top_sensor_layer: int | None = None
    """Layer of the top sensor (default: the top layer)."""


@dataclass(frozen=True)
class StorageTwinParams:
    """Battery (stationary or EV): AC-side powers, charge > 0; SOC always within 0–100 %.
    Within ``taper_band_pct`` of full (empty) the charge (discharge) limit falls linearly to 0."""

    capacity_kwh: float
    p_ch_max_kw: float
    p_ds_max_kw: float
    eta_ch: float
    eta_ds: float
    self_discharge_pct_per_day: float = 0.0
    taper_band_pct: float = 0.0


@dataclass(frozen=True)
class GridTargetParams:
    """The battery inverter's local grid-target mode during a DSO window: a hybrid inverter in
    grid-setpoint mode with its own meter on the flexible circuits (what the paper's P counts:
    everything but the uncontrolled loads, as the field site meters them). Each second it reads
    the meter and moves its power so the metered sum meets the target; here that loop is
    averaged over each twin sub-step (``dt_s``) instead of being perfect.

    ``meter_delay_s``: age of the reading the loop acts on (smart-meter update and Modbus/bus
    polling, 0.2–2 s); ``response_tau_s``: first-order time constant of the inverter's power
    loop; ``ramp_kw_per_s``: its largest power change per second (gradient limit);
    ``meter_bias_rel``: the meter's calibration error, drawn once per run (seeded, std; an
    accuracy class 1 meter, IEC 62053-21, is within ±1 %); ``meter_noise_rel``: white noise of
    one reading (std, relative). Defaults: typical of hybrid inverters with an external meter
    (meter update ≈ 1 s, loop settling a few seconds, ramp ≈ 40 %/s of 5 kW); replace them by a
    step-response measurement of the site's inverter where one exists."""

    meter_delay_s: float = 1.0
    response_tau_s: float = 2.0
    ramp_kw_per_s: float = 2.0
    meter_bias_rel: float = 0.01
    meter_noise_rel: float = 0.005


@dataclass(frozen=True)
class PvTwinParams:
    """PV chain: solar position (NOAA), Erbs decomposition, isotropic transposition, ASHRAE beam
    IAM, Faiman cell temperature, PVWatts DC and inverter. See ``twin.solar``."""

    latitude_deg: float
    longitude_deg: float
    tilt_deg: float
    azimuth_deg: float
    p_dc0_kw: float
    p_ac0_kw: float
    gamma_pdc_per_k: float = -0.0037
    system_loss_frac: float = 0.10
    albedo: float = 0.2
    u0_w_per_m2_k: float = 25.0
    u1_w_s_per_m3_k: float = 6.84
    wind_m_per_s: float = 1.5
    iam_b0: float = 0.05
    eta_inv_nom: float = 0.96


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the (seeded, Gaussian) measurement noise; 0 = exact."""

    t_room_c: float = 0.0
    t_dhw_c: float = 0.0
    soc_pct: float = 0.0
    p_rel: float = 0.0
    """Relative std of the power meters (PV, uncontrolled load)."""
    dhw_draw_rel: float = 0.0


@dataclass(frozen=True)
class InitialState:
    """State at ``start_utc``. ``t_slab_c`` None: each slab starts at its room's air temperature;
    ``t_dhw_c``: one value (uniform tank) or one per layer, bottom first."""

    t_room_c: dict[str, float]
    t_dhw_c: float | tuple[float, ...] = 50.0
    soc_bat_pct: float = 50.0
    soc_ev_pct: float = 50.0
    t_slab_c: dict[str, float] | None = None


@dataclass(frozen=True)
class TwinParams:
    """Everything the twin needs besides the time series (inputs, EV sessions) and the seed."""

    name: str
    timezone: str
    rooms: tuple[RoomTwinParams, ...]
    space_heating: SpaceHeatingTwinParams
    dhw: TankTwinParams
    battery: StorageTwinParams
    ev: StorageTwinParams
    pv: PvTwinParams
    occupancy: OccupancyParams
    initial: InitialState
    adjacency: tuple[Adjacency, ...] = ()
    t_boundary_c: float = 20.0
    window_events: tuple[WindowEvent, ...] = ()
    airing: AiringParams | None = None
    sensors: SensorNoise = field(default_factory=SensorNoise)
    dt_s: int = 60
    pwm_period_min: int = 15
    grid_target: GridTargetParams = field(default_factory=GridTargetParams)

    @property
    def room_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.rooms)

    def without_errors(self) -> TwinParams:
        """The same plant with exact sensors and actuators (no noise, bias or actuation error)."""
        sh = replace(self.space_heating, actuation=ActuationError())
        hp = replace(self.dhw.heat_pump, actuation=ActuationError())
        gt = replace(self.grid_target, meter_bias_rel=0.0, meter_noise_rel=0.0)
        return replace(self, sensors=SensorNoise(), space_heating=sh,
                       dhw=replace(self.dhw, heat_pump=hp), grid_target=gt)

    def without_disturbances(self) -> TwinParams:
        """The same plant without window events, random airing and day-to-day gain variation."""
        occ = replace(self.occupancy, daily_variation_std=0.0)
        return replace(self, window_events=(), airing=None, occupancy=occ)
