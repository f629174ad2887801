# Site configuration: the building of Cai & Heer (Empa NEST, UMAR unit).
#
# Check a file with `prosumer-daemon check-config <file>`. An error names the path, the line
# and the value, e.g. "rooms[1].model.a (line 57): must be in (0, 1] (a stable model) (got 1.5)".
# An unknown or misspelt key is an error too.
#
# Units are in the key names: _kw, _kwh, _pct (0–100), _c (°C), _k (kelvin), _min, _s.
# Signs follow the paper: consumption positive, PV output and discharging negative.
# Model coefficients are per *base step* (model_dt_min); coarser steps of the horizon are
# resampled exactly from them, so change them only if you change model_dt_min.
#
# Where the numbers come from: the paper gives no coefficients (they were identified on site),
# so the values below are first-principles estimates of a resistance-capacitance model,
# discretised with forward Euler on a 15-min step (Δt = 0.25 h):
#     a = 1 − Δt·UA/C      b = Δt/C      e_amb = 1 − a      e_irr = b·A_eff
# with UA the heat-loss coefficient [kW/K], C the effective capacitance [kWh/K] and A_eff the
# effective glazing area (window area × g-value) [m², i.e. kW per kW/m²]. (The exact
# zero-order-hold a = exp(−Δt·UA/C) differs by less than 1e-5 here.) Replace them by the
# coefficients of `prosumer-daemon identify` once measurements exist.

site:
  name: NEST UMAR
  timezone: Europe/Zurich      # IANA name; comfort schedules below are in this local time

model_dt_min: 15               # base step [min] of the model coefficients; must divide 60

# Comfort schedule (used for every room's `comfort` and for the tank's `band`):
#   default:    [lo, hi] °C, valid whenever nothing else applies
#   weekly:     list of rules {days, from, to, band}; days: mon tue wed thu fri sat sun;
#               from/to: local "HH:MM", end exclusive, "24:00" allowed as `to`; a rule cannot
#               cross midnight (write two rules). When rules overlap, the later one wins.
#   exceptions: list of {from, to, band} with local date-times "YYYY-MM-DDTHH:MM" (end
#               exclusive); an exception wins over every weekly rule.
#   plan_margin_k / plan_margin_hi_k: the MPC plans inside [lo + m, hi − m_hi] (kept ≥ 0.5 K
#               wide, never outside [lo, hi]): a back-off against forecast and model errors;
#               comfort is judged against [lo, hi]. Default 0.
# Paper: the unit's comfort zone is 22–23 °C, relaxed to 21–25 °C from 8 am to 8 pm (occupants
# are likely absent). The three rooms share it through the YAML anchor &umar_comfort.

rooms:
  - name: "272"                # living room, ≈25 m², water-based ceiling panels
    # UA = 25 W/K, C = 2.5 kWh/K (slow ceiling panels + concrete slab; τ = C/UA = 100 h),
    # glazing 4 m² × g 0.5 = 2 m² effective.
    model:
      a: 0.9975                # 1 − 0.25 h · 0.025 kW/K / 2.5 kWh/K
      b_k_per_kw: 0.1          # 0.25 h / 2.5 kWh/K: K per kW of heat held for one step
      e_amb: 0.0025            # 1 − a: K per K of ambient temperature
      e_irr_k_per_w_m2: 0.0002 # b · 2 m² effective glazing = 0.1 K/kW · 0.002 kW per W/m²
      c_k: 0.0                 # constant gain per step [K] (internal gains); default 0
    phi_max_kw: 2.0            # optional: max heat into this room [kW] (≈ 80 W/m² of panel)
    comfort: &umar_comfort
      default: [22.0, 23.0]
      weekly:
        - {days: [mon, tue, wed, thu, fri, sat, sun], from: "08:00", to: "20:00", band: [21.0, 25.0]}
      exceptions: []           # e.g. - {from: "2021-12-24T00:00", to: "2021-12-27T00:00", band: [20, 24]}
      plan_margin_k: 0.2       # the MPC plans 0.2 K above the lower bound (back-off)
      plan_margin_hi_k: 0.5    # … and 0.5 K below the upper one (not below the band's middle):
                               #   the slab keeps warming the room for ≈ 1 h after the heating
                               #   stops, which the first-order room model does not see

  - name: "273"                # corner room, ≈25 m²: two façades, more loss and more glazing
    # UA = 30 W/K, C = 2.5 kWh/K, glazing 5 m² × g 0.5 = 2.5 m² effective.
    model:
      a: 0.997                 # 1 − 0.25 · 0.030 / 2.5
      b_k_per_kw: 0.1          # 0.25 / 2.5
      e_amb: 0.003             # 1 − a
      e_irr_k_per_w_m2: 0.00025  # 0.1 · 0.0025
      c_k: 0.0
    phi_max_kw: 2.0
    comfort: *umar_comfort

  - name: "274"                # smaller room, ≈20 m²
    # UA = 22 W/K, C = 2.2 kWh/K, glazing 3.6 m² × g 0.5 = 1.8 m² effective.
    model:
      a: 0.9975                # 1 − 0.25 · 0.022 / 2.2
      b_k_per_kw: 0.1136       # 0.25 / 2.2
      e_amb: 0.0025            # 1 − a
      e_irr_k_per_w_m2: 0.0002045  # 0.1136 · 0.0018
    # phi_max_kw omitted: only the heat pump's limit applies
    comfort: *umar_comfort

space_heating:                 # one heat pump for all rooms (eqn:sh_cop)
  cop: 4.0                     # low supply temperature (≈ 30 °C) for ceiling panels
  p_max_kw: 1.5                # electrical [kW]; 6 kW thermal at COP 4

dhw:                           # domestic hot water: 300 L tank, on/off heat pump
  # Tank: C = 300 L · 4.186 kJ/(kg·K) = 0.3488 kWh/K; standing loss UA = 2 W/K to a plant room
  # at 20 °C (folded into c_k, so e_amb = 0).
  model:
    a: 0.998567                # 1 − 0.25 h · 0.002 kW/K / 0.3488 kWh/K
    b_k_per_kw: 0.7167         # 0.25 / 0.3488: K per kW (thermal) for one step
    # A litre drawn at 40 °C mixes (40−10)/(T−10) L of tank water with 10 °C mains water; the
    # tank is refilled at 10 °C, which lowers its average by (T−10)/300 K per litre replaced:
    # (40−10)/300 = 0.1 K per litre drawn, whatever the tank temperature.
    e_k_per_l: -0.1            # K per litre drawn in the step (m_draw in litres per step)
    e_amb: 0.0                 # K per K of ambient (outdoor) temperature; default 0
    c_k: 0.02867               # (1 − a) · 20 °C plant room [K per step]; default 0
  cop: 2.5                     # COP_h at ≈ 60 °C supply
  p_max_kw: 1.2                # electrical when on [kW]: 3 kW thermal / COP 2.5
  band:                        # average tank temperature [°C], same schedule format as rooms
    default: [45.0, 60.0]
    # Limits (check-config): every band of the tank within 20–75 °C and ≥ 1 K wide; rooms'
    # bands within 10–30 °C and ≥ 0.5 K wide. A weekly Legionella rule holding ≥ 55 °C for
    # ≥ 60 min is required; a tank disinfected otherwise switches it off with a reason:
    #   dhw: {legionella: {disabled: true, reason: "the heater's timer disinfects at 65 °C"}}
    weekly:                    # Legionella: 59–60 °C on Sunday morning 4–6 am (paper)
      - {days: [sun], from: "04:00", to: "06:00", band: [59.0, 60.0]}
    plan_margin_k: 6.0         # plan ≥ 51 °C: with the day-type draw profile the forecast
                               # expects the usual draws; an unforecast big one (90 L ≈ −9 K)
                               # may touch 45 °C briefly (9 K with week-ago draws; 4 K ran the
                               # tank cold: benchmarks/forecast_ablation.py)
    plan_margin_hi_k: 1.5      # plan ≤ 58.5 °C: one on-step adds ≈ 2 K, the model is not exact

battery:                       # stationary Li-ion battery (paper: 17.5 kWh, ±5 kW)
  capacity_kwh: 17.5
  p_ch_max_kw: 5.0             # charging limit [kW], > 0
  p_ds_max_kw: 5.0             # discharging limit [kW], > 0 (written positive)
  eta_ch: 0.95                 # in (0, 1]
  eta_ds: 0.95
  self_loss_pct_per_h: 0.004   # relative loss of stored energy [% per hour] (≈ 3 %/month)
  soc_min_pct: 10.0            # soft lower SOC bound [%]
  taper_band_pct: 5.0          # BMS derating (CC-CV) within 5 % of full / empty: datasheet
  self_consumption_mode: true  # the hybrid inverter's own mode runs the steps the MPC plans to
                               # balance with the battery (no import): it follows the meter
                               # within seconds (point map: battery_self_consumption)

ev:                            # bidirectional EV (paper: 50 kWh, ±7 kW, simulated)
  capacity_kwh: 50.0
  p_ch_max_kw: 7.0
  p_ds_max_kw: 7.0
  eta_ch: 0.92
  eta_ds: 0.92
  self_loss_pct_per_h: 0.0
  soc_min_pct: 20.0
  taper_band_pct: 8.0          # the car's charge derating near full (onboard charger / BMS)
  departure_soc_pct: 80.0      # target at each departure (soft); must exceed soc_min_pct
  departure_margin_pct: 2.0    # the MPC aims 2 % above the target (charger and model mismatch)

pv:                            # P̂_pv = β0 + β1·G + β2·T_amb [kW] (≤ 0), G = GHI [W/m²]
  array:                       # geometry for plane-of-array forecasts (G = POA irradiance);
    latitude_deg: 50.775       # where the irradiance is measured: the reference weather is the
    longitude_deg: 6.083       # DWD station Aachen
    tilt_deg: 30.0
    azimuth_deg: 180.0         # clockwise from north (180: south)
  beta0_kw: 0.0
  beta1_kw_per_w_m2: -0.0085   # ≈ 10 kWp · performance ratio 0.85 / 1000 W/m²; must be ≤ 0
  # β2 = 0: the cell-temperature loss (≈ −0.4 %/K) multiplies G; an additive temperature term
  # would predict output at night. The daily re-identification absorbs the seasonal effect.
  beta2_kw_per_c: 0.0
  curtailment: false           # let the base MPC curtail PV (DESIGN §4); default false

grid:
  # big-M of the import/export split: must be ≥ 1.5 × the sum of the device maxima
  # (SH 1.5 + DHW 1.2 + battery 5 + EV 7 + PV 8.5 at 1000 W/m² = 23.2 kW → ≥ 34.8 kW);
  # the margin covers the uncontrolled loads. Far larger values hurt the MILP numerics.
  big_m_kw: 50.0

weights:
  # Objective weights in g CO₂-eq, comparable with the carbon of imports (≈ 140 g/kWh here):
  # a penalty must cost more than the energy that avoids it, or the MPC buys the violation.
  # Raising a room by 1 K takes ≈ 2.5 kWh heat ≈ 0.6 kWh electricity ≈ 90 g.
  w1: 100                      # above band (rooms, tank), Huber, per K·h: overheating in winter
                               #   also costs energy, so a mild penalty suffices
  w2: 1000                     # below band, per K·h: ≈ 7 kWh of grid electricity
  w3: 10                       # SOC below soc_min, per %²·h (quadratic: small dips are cheap,
                               #   5 % for an hour costs 250 g ≈ 1.8 kWh)
  w4: 1000                     # tracking a DSO request, per kW²·h: 1 kW off for an hour costs
                               #   more than 7 kWh of carbon, 0.1 kW only 10 g
  w_ev_departure: 2000         # per % of departure SOC missed (1 % = 0.5 kWh ≈ 70 g)
  terminal_share: 1.0          # energy stored at the horizon's end (battery, EV, tank) is worth
                               #   this share of the horizon's mean carbon intensity (0: none,
                               #   as the paper; without it the plan empties the stores before
                               #   an end it cannot see past)
  huber_delta_k: 0.5           # Huber δ [K]: quadratic below, linear above

horizon:
  # Step lengths: list of {count, minutes} blocks, each a multiple of model_dt_min.
  # Default (if the block is left out): 4×15 + 12×30 + 17×60 min = 24 h in 33 steps.
  # Uniform alternative for comparison:  horizon: {uniform: {count: 96, minutes: 15}}
  steps:
    - {count: 4, minutes: 15}
    - {count: 12, minutes: 30}
    - {count: 17, minutes: 60}

solver:                        # optional block; these are the defaults
  mode: milp                   # milp (HiGHS) or relaxed (Clarabel, continuous relaxation)
  time_limit_s: 10             # per MPC solve; HiGHS returns its best incumbent
  mip_rel_gap: 0.01            # in [0, 1)
  threads: 1
  huber_segments: 4            # piecewise-linear segments of each Huber penalty (MILP), ≥ 1
  soc_slack_segments: 4        # segments of each squared SOC slack (MILP), ≥ 1
  binaries:                    # leading steps with on/off (DHW) and exclusivity binaries:
    dhw: 4                     #   an integer ≥ 0, or "all" as in the paper
    battery: 4
    ev: 4
    grid: 4

flex:                          # flexibility envelope and DSO requests (optional block)
  rho_h: 6.0                   # e^(−t/ρ) weight of the bound objectives J↑/J↓ [h]
  reward_g_per_kwh: 1.0        # size of that reward: small next to w1/w2 (no comfort bought)
  min_lead_time_min: 15        # a request must start at least this long after it arrives
  tolerance_kw: 0.5            # default tracking tolerance of a request [kW]
  rebound_horizon_h: 3.0       # delivery is watched this long after a window for rebound
  envelope_validity_min: 30    # an envelope expires this long after its cycle
  grid_target_mode: true       # the battery inverter holds an accepted window's power locally
                               # (needs p_flex_target_kw + flex_target_enable in its point map);
                               # false: 15-min setpoints only (see README)
  power_margin_kw: 0.5         # the envelope keeps this back from the power limits …
  energy_margin_kwh: 0.5       # … and from the energy bounds (headroom for what the models
  energy_margin_rel: 0.1       # and forecasts do not see), plus this share of the energy
                               # room at first; raised from measured delivery shortfalls
  plan_tolerance_share: 0.5    # plans hold a window within this share of its tolerance
  battery_reserve_kw: 1.5      # grid-target mode: battery power kept free both ways in windows
  comfort_margin_k: 0.3        # rooms planned this far above their band in windows and rebound
  soc_headroom_pct: 3.0        # battery/EV charge kept free in windows (and in the bounds)
