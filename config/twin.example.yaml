# Digital twin (plant simulator) of the Cai & Heer building (Empa NEST, UMAR unit).
#
# The twin is the *plant* of the virtual experiment: a higher-fidelity model than the
# controller's (config/site.example.yaml), with its own, deliberately different numbers, so that
# model mismatch, identification and robustness matter. It never reads the site file.
# Load it with prosumer_daemon.simulation.twin.load_twin_config(path); an error names the YAML
# path, the line and the value, e.g. "rooms[1].c_air_kwh_per_k (line 52): must be > 0 (got -1)";
# an unknown or misspelt key is an error too.
#
# Units are in the key names: _kw, _kwh, _kwh_per_k (heat capacity), _kw_per_k (conductance),
# _c (°C), _k (kelvin), _pct (0–100), _frac (0–1), _min, _s, _m2, _l (litres), _deg.
# Local times ("HH:MM", "YYYY-MM-DDTHH:MM") are in twin.timezone, DST-aware.
#
# Where the numbers come from: the paper gives no plant data; these are first-principles
# estimates for ≈ 25 m² rooms with water-based ceiling panels (a concrete slab node), a 300 L tank
# and the paper's battery and EV. Replace them by a calibration on measurements where available
# (the paper's twin was calibrated on one year of 1-min data, CV-RMSE 0.09).

twin:
  name: NEST UMAR digital twin
  timezone: Europe/Zurich      # IANA name for local-time schedules (occupancy, windows)
  dt_s: 60                     # internal step [s]; must divide 60 (60, 30, 20, 15, 10, …)
  pwm_period_min: 15           # PWM period of the space-heating valves [min]; divides 15

# ------------------------------------------------------------------------------------- rooms
# Each room is two nodes: air (+ furniture and light partitions) and the slow ceiling-panel /
# concrete-slab node into which the heat pump's heat goes.
#   c_air_kwh_per_k, c_slab_kwh_per_k   heat capacities [kWh/K]
#   ua_air_slab_kw_per_k                panel ↔ air (convective + radiative, h ≈ 9 W/m²K × area)
#   ua_air_amb_kw_per_k                 air ↔ outdoors: windows, walls, infiltration
#   ua_slab_amb_kw_per_k                slab ↔ outdoors: slab edge / thermal bridges (default 0)
#   ua_air_boundary_kw_per_k            air ↔ corridor / other units held at t_boundary_c (default 0)
#   glazing                             list of {aperture_m2, azimuth_deg}: aperture = window
#                                       area × g-value × frame factor [m²]; azimuth clockwise from
#                                       north (180 = south) of a vertical façade, or null for a
#                                       horizontal skylight (receives GHI)
#   solar_to_slab_frac                  share of solar gains absorbed by the slab node (default 0.6)
#   internal_gain_peak_kw               internal gains at occupancy fraction 1 [kW] (default 0)
#   internal_to_slab_frac               radiative share of internal gains to the slab (default 0.3)
#   phi_on_kw                           thermal power into the panel while its valve is open [kW]
# Total loss coefficients (air + slab + boundary) are ≈ 29/36/26 W/K and capacities ≈ 3 kWh/K
# (the controller's first-order models assume 25/30/22 W/K and 2.5/2.5/2.2 kWh/K).
rooms:
  - name: "272"                # living room, south façade
    c_air_kwh_per_k: 0.6
    c_slab_kwh_per_k: 2.4
    ua_air_slab_kw_per_k: 0.18
    ua_air_amb_kw_per_k: 0.020
    ua_slab_amb_kw_per_k: 0.003
    ua_air_boundary_kw_per_k: 0.006
    glazing:
      - {aperture_m2: 2.0, azimuth_deg: 180}
    solar_to_slab_frac: 0.6
    internal_gain_peak_kw: 0.20
    internal_to_slab_frac: 0.3
    phi_on_kw: 2.0
  - name: "273"                # corner room: south and west façades, more loss and glazing
    c_air_kwh_per_k: 0.6
    c_slab_kwh_per_k: 2.4
    ua_air_slab_kw_per_k: 0.18
    ua_air_amb_kw_per_k: 0.027
    ua_slab_amb_kw_per_k: 0.005
    ua_air_boundary_kw_per_k: 0.004
    glazing:
      - {aperture_m2: 1.5, azimuth_deg: 180}
      - {aperture_m2: 1.2, azimuth_deg: 270}
    solar_to_slab_frac: 0.6
    internal_gain_peak_kw: 0.15
    internal_to_slab_frac: 0.3
    phi_on_kw: 2.0
  - name: "274"                # smaller room, south façade
    c_air_kwh_per_k: 0.5
    c_slab_kwh_per_k: 2.0
    ua_air_slab_kw_per_k: 0.15
    ua_air_amb_kw_per_k: 0.018
    ua_slab_amb_kw_per_k: 0.003
    ua_air_boundary_kw_per_k: 0.005
    glazing:
      - {aperture_m2: 1.6, azimuth_deg: 180}
    solar_to_slab_frac: 0.6
    internal_gain_peak_kw: 0.15
    internal_to_slab_frac: 0.3
    phi_on_kw: 2.0

# Heat exchange between the air nodes of adjacent rooms (internal wall ≈ 10 m² × U ≈ 2 W/m²K).
adjacency:
  - {rooms: ["272", "273"], ua_kw_per_k: 0.02}
  - {rooms: ["273", "274"], ua_kw_per_k: 0.02}

t_boundary_c: 20.0             # corridor / neighbouring units [°C] (ua_air_boundary_kw_per_k)

# ------------------------------------------------------------------------- internal gains
# Hourly fractions (24 values, local time, hour 0 first) of each room's internal_gain_peak_kw on
# weekdays (Mon–Fri) and weekends; each local day is multiplied by max(0, 1 + std·N(0,1)) (seeded).
occupancy:
  #         0    1    2    3    4    5    6    7    8    9   10   11   12   13   14   15   16   17   18   19   20   21   22   23
  weekday: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.8, 1.0, 0.6, 0.2, 0.2, 0.2, 0.3, 0.2, 0.2, 0.2, 0.3, 0.6, 1.0, 1.0, 1.0, 0.9, 0.7, 0.6]
  weekend: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.6, 0.9, 1.0, 0.8, 0.7, 0.9, 0.8, 0.6, 0.6, 0.7, 0.8, 1.0, 1.0, 1.0, 0.9, 0.7, 0.6]
  daily_variation_std: 0.25

# ---------------------------------------------------------------------- window openings
# A window open adds ua_kw_per_k between the room's air and outdoors for its duration
# (a fully opened window of ≈ 1 m² exchanges ≈ 0.1 m³/s ≈ 0.12 kW/K).
#   events: scheduled openings {room, from, to, ua_kw_per_k}, local "YYYY-MM-DDTHH:MM" (end
#           exclusive). The example reproduces the paper's long openings of Room 273 (grey
#           periods 1–5, "extended window openings for hygiene") in the reference week of the
#           virtual experiment (from Monday 15 November 2021, scenarios/nov-2021.yaml); the
#           paper gives no dates. Wednesday 17th is left calm: tests/integration uses it as a
#           one-day closed loop with a tight comfort bound.
#   airing: optional seeded random short airing: per room and local day a Poisson number of
#           openings (mean events_per_day) starting uniformly between the two local times, each
#           lasting uniformly duration_min [shortest, longest] minutes. Leave out (or null) for none.
windows:
  events:
    - {room: "273", from: "2021-11-15T09:30", to: "2021-11-15T12:00", ua_kw_per_k: 0.12}
    - {room: "273", from: "2021-11-16T13:00", to: "2021-11-16T15:30", ua_kw_per_k: 0.12}
    - {room: "273", from: "2021-11-18T14:00", to: "2021-11-18T17:00", ua_kw_per_k: 0.12}
    - {room: "273", from: "2021-11-19T10:00", to: "2021-11-19T12:30", ua_kw_per_k: 0.12}
    - {room: "273", from: "2021-11-20T11:00", to: "2021-11-20T13:00", ua_kw_per_k: 0.12}
  airing:
    rooms: ["272", "273", "274"]
    events_per_day: 1.0
    duration_min: [5, 20]
    between: ["07:00", "22:00"]
    ua_kw_per_k: 0.10

# ----------------------------------------------------------------------- space heating
# Air-source heat pump feeding the ceiling panels; each room has an on/off valve driven by PWM:
# the controller's mean thermal power for a room over a PWM period becomes one pulse of
# phi_on_kw from the start of the period, rounded to the time step, at least min_on_min long
# (shorter requests round to min_on_min or to nothing).
space_heating:
  phi_max_kw: 6.0              # heat pump thermal capacity [kW]; more requested → all scaled down
  p_aux_kw: 0.03               # circulation pump [kW] while any valve is open
  min_on_min: 5.0              # minimum valve on-time [min]
  supply_mode: panel           # panel: supply = warmest open slab + panel_delta_k;
  panel_delta_k: 6.0           #   heating_curve: linear in outdoor temperature (below)
  heating_curve:               # used only with supply_mode: heating_curve
    t_supply_design_c: 32.0    #   supply at the design outdoor temperature
    t_amb_design_c: -8.0
    t_supply_at_20c_c: 24.0    #   supply at 20 °C outdoors
    t_supply_min_c: 22.0
    t_supply_max_c: 40.0
  cop:                         # COP = η·T_cond/(T_cond − T_evap) [K], clipped; see DHW below
    carnot_efficiency: 0.45    #   η, fraction of the Carnot COP (0.4–0.5 for air-source units)
    condenser_approach_k: 3.0  #   T_cond = supply + approach
    evaporator_approach_k: 6.0 #   T_evap = outdoor − approach
    min_lift_k: 10.0
    cop_min: 1.0
    cop_max: 8.0
    defrost_penalty_frac: 0.08 #   COP × (1 − penalty) while outdoors is within defrost_band_c
    defrost_band_c: [-7.0, 4.0]
  actuation:                   # delivered = requested × (1 + bias + noise), seeded
    bias_std: 0.05             #   one bias per room valve, drawn once
    noise_std: 0.08            #   drawn per room and PWM period

# ------------------------------------------------------------------------- hot water
# Stratified tank of `layers` equal volumes (0 = bottom). Draws (litres of 40 °C mixed water
# per 15 min in the data) are tapped at tap_flow_l_per_min from the start of their interval; a
# mixing valve takes hot water from the top and cold mains water; cold water refills the bottom.
dhw:
  volume_l: 300
  layers: 10                   # 6 … 200
  ua_kw_per_k: 0.0022          # jacket loss to the plant room [kW/K], spread by surface area
  height_to_diameter: 2.5      # shape (jacket / end-cap areas, vertical conduction length)
  k_eff_w_per_m_k: 1.2         # effective vertical conductivity (water 0.64 + wall) [W/(m·K)]
  rho_cp_kj_per_l_k: 4.12      # volumetric heat capacity at ≈ 55 °C (0.985 kg/L × 4.18) [kJ/(L·K)]
  t_plant_room_c: 18.0
  t_cold_c: 10.0               # mains water [°C]
  t_tap_c: 40.0                # mixed tap water of the draw data [°C]
  tap_flow_l_per_min: 6.0      # mixed-water flow of a draw [L/min]
  top_sensor_layer: null       # layer of the top sensor (null: the top layer)
  heat_pump:                   # fixed-speed on/off heat pump, condenser in the lower-middle layers
    condenser_layers: [1, 4]   # inclusive layer range of the immersed condenser coil; it heats
                               #   the coldest of these layers first ("water filling")
    phi_nominal_kw: 3.0        # thermal power at the reference temperatures [kW]
    t_cond_ref_c: 50.0         # reference water temperature (coldest condenser layer)
    t_source_ref_c: 7.0        # reference source temperature
    capacity_per_k_cond: -0.008   # relative capacity change per K of condenser water
    capacity_per_k_source: 0.02   # relative capacity change per K of source
    source: ambient            # ambient (outdoor air) or plant_room (t_plant_room_c)
    t_cutout_c: 65.0           # high-limit thermostat: the pump stops when the coldest condenser
                               #   layer reaches this [°C] (max. water temperature of the unit)
    cutout_hysteresis_k: 3.0   #   and restarts once that layer is this much cooler [K]
    cop:
      carnot_efficiency: 0.45
      condenser_approach_k: 5.0
      evaporator_approach_k: 6.0
      min_lift_k: 10.0
      cop_min: 1.0
      cop_max: 6.0
      defrost_penalty_frac: 0.08
      defrost_band_c: [-7.0, 4.0]
    actuation:
      bias_std: 0.03
      noise_std: 0.05

# -------------------------------------------------------------------- battery and EV
# AC-side powers, charge > 0. SOC always stays within 0–100 %: a setpoint that cannot be
# delivered is clipped and the delivered power reported. Within taper_band_pct of full (empty)
# the charge (discharge) limit falls linearly to zero.
battery:                       # paper: 17.5 kWh, ±5 kW
  capacity_kwh: 17.0           # usable (a little below nameplate)
  p_ch_max_kw: 5.0
  p_ds_max_kw: 5.0
  eta_ch: 0.96
  eta_ds: 0.94
  self_discharge_pct_per_day: 0.15
  taper_band_pct: 5.0

ev:                            # paper: 50 kWh, ±7 kW bidirectional, simulated
  capacity_kwh: 50.0
  p_ch_max_kw: 7.0
  p_ds_max_kw: 7.0
  eta_ch: 0.93                 # charger + battery
  eta_ds: 0.91
  self_discharge_pct_per_day: 0.0
  taper_band_pct: 8.0

# ------------------------------------------------------------------------------- PV
# Model chain (numpy, same formulas as pvlib): NOAA solar position, Erbs decomposition of GHI,
# isotropic transposition, ASHRAE beam IAM, Faiman cell temperature, PVWatts DC and inverter.
# The geometry must be where the irradiance was measured: the reference weather is the DWD station
# Aachen (50.775 N, 6.083 E), so its coordinates are used, not the building's (Dübendorf).
pv:
  latitude_deg: 50.775
  longitude_deg: 6.083
  tilt_deg: 30.0
  azimuth_deg: 180.0           # clockwise from north
  p_dc0_kw: 10.0               # DC rating at STC [kWp]
  p_ac0_kw: 9.0                # inverter AC rating [kW]
  gamma_pdc_per_k: -0.0037     # power temperature coefficient [1/K]
  system_loss_frac: 0.14       # soiling, wiring, mismatch, availability … (PVWatts default 14 %)
  albedo: 0.2
  u0_w_per_m2_k: 25.0          # Faiman heat-loss coefficients
  u1_w_s_per_m3_k: 6.84
  wind_m_per_s: 1.5            # constant wind speed (the reference inputs have none)
  iam_b0: 0.05                 # ASHRAE incidence-angle modifier
  eta_inv_nom: 0.96            # PVWatts nominal inverter efficiency

# --------------------------------------------------------------------------- sensors
# Gaussian measurement noise (seeded by the time, so reproducible); 0 = exact.
sensors:
  t_room_c: 0.1                # std [K]
  t_dhw_c: 0.3                 # std [K] (average and top tank sensors)
  soc_pct: 0.5                 # std [%-points]
  p_rel: 0.02                  # relative std of the PV and load meters
  dhw_draw_rel: 0.05           # relative std of the water meter

# ------------------------------------------------------- battery inverter, grid-target mode
# During a DSO window the battery inverter may hold the flexible assets' sum at the requested
# power itself (a hybrid inverter in grid-setpoint mode with a meter on the flexible circuits).
# It acts on a meter reading that is late and not exact, with a power loop that takes time and
# a gradient limit; the twin averages that loop over each 1-min sub-step. Typical values (meter
# update ≈ 1 s, loop settling a few seconds, ≈ 40 %/s of 5 kW, class 1 meter ±1 %); replace
# them by a step-response test of the site's inverter.
grid_target:
  meter_delay_s: 1.0           # age of the reading the loop acts on [s]
  response_tau_s: 2.0          # first-order time constant of the power loop [s]
  ramp_kw_per_s: 2.0           # largest power change per second [kW/s]
  meter_bias_rel: 0.01         # calibration error, drawn once per run (std, relative)
  meter_noise_rel: 0.005       # noise of one reading (std, relative)

# ---------------------------------------------------------------------- initial state
# t_room_c: one value for every room or a mapping {room: °C}; t_slab_c likewise (null: as the
# air); t_dhw_c: one value (uniform tank) or one per layer, bottom first.
initial:
  t_room_c: 22.0
  t_slab_c: null
  t_dhw_c: 52.0
  soc_bat_pct: 50.0
  soc_ev_pct: 60.0
