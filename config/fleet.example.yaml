# Fleet study: four different buildings derived from the paper's (site.example.yaml and
# twin.example.yaml next to this file), each run through the virtual experiment of
# `simulate --compare` as a task on Dask distributed:
#
#   .venv/bin/prosumer-daemon fleet --spec config/fleet.example.yaml --days 1 --workers 2 --out DIR
#
# Check the file by running it: every problem is reported with its YAML path and line, e.g.
# "buildings[2].rooms (line 61): Input should be less than or equal to 30 (got 40)"; an unknown
# or misspelt key is an error too. Units are in the key names.
#
# The period is short so that the example runs in a few minutes on 2 cores (one building-day of
# four controllers takes ≈ 10–40 s of one core, with a week of twin history for the
# identification); a study would use `days: 7` (or `--days 7`).

name: example-fleet
description: Four buildings from the paper's NEST UMAR unit, one day in November 2021
seed: 2021                     # derives each building's twin/forecast seed and the generator's draws

period:
  start: 2021-11-17            # first day of the test period (local midnight), shipped data:
  days: 1                      #   history and test period within 2021-11-02 … 2021-12-29
  history_days: 7              # twin history under the rule-based controller before start
  timezone: Europe/Zurich

controllers: [mpc, baseline, selfconsumption, perfect]   # those of simulate --compare
envelope_at: ["18:00"]         # instants of the aggregate envelope: local "HH:MM" on the first
                               # test day, or "YYYY-MM-DDTHH:MM"; from the MPC run's own cycle
identify: true                 # fit each building's room/tank models on its twin history

base:                          # what every building is a variation of (paths next to this file)
  site: site.example.yaml
  twin: twin.example.yaml

# Each building: any of these keys (defaults: the base building, 3 rooms, 6 kW heat pump, 300 L,
# 17.5 kWh battery, EV, 10 kWp south):
#   rooms (1–30; room i copies base room i mod 3), size_scale, insulation_scale, glazing_scale,
#   heat_pump_kw_th (default 2 kW per room × size), tank_l, battery_kwh (0: none), battery_kw,
#   ev (true/false), ev_capacity_kwh, ev_kw, ev_shift_h, ev_trip_scale, pv_kwp, pv_azimuth_deg,
#   pv_tilt_deg, load_scale, load_shift_h, hot_water_scale, hot_water_shift_h (the shipped
#   profiles scaled and moved), window_events, seed, data: {weather, carbon, load, hot_water,
#   ev_sessions, timezone} (own tables instead of the shipped ones, scenario-data formats).
buildings:
  - id: umar                   # the paper's building as it is
  - id: flat-small             # one small, well-insulated room, no battery, no car, east PV
    rooms: 1
    size_scale: 0.8
    insulation_scale: 0.8
    tank_l: 150
    battery_kwh: 0
    ev: false
    pv_kwp: 3
    pv_azimuth_deg: 90
    load_scale: 0.6
    hot_water_scale: 0.5
  - id: house-family           # five rooms, older envelope, big tank, smaller battery, later car
    rooms: 5
    insulation_scale: 1.3
    tank_l: 400
    battery_kwh: 10
    ev_shift_h: 2
    ev_trip_scale: 1.2
    pv_kwp: 8
    pv_azimuth_deg: 200
    load_scale: 1.4
    load_shift_h: 1
    hot_water_scale: 1.6
  - id: house-efficient        # four rooms, good envelope and glazing, no battery, big EV
    rooms: 4
    insulation_scale: 0.6
    glazing_scale: 1.3
    battery_kwh: 0
    ev_capacity_kwh: 75
    ev_kw: 11
    pv_kwp: 12
    pv_tilt_deg: 20

# A seeded generator adds `count` buildings <id_prefix>-0001 … drawn from distributions: a plain
# value (every building the same), or one of {uniform: [lo, hi]}, {normal: [mean, std], clip:
# [lo, hi]}, {integers: [lo, hi]}, {choice: [...], weights: [...]}, {bernoulli: p}, each with an
# optional round_to. Building i depends only on the seed and i. For example:
# generator:
#   count: 32
#   id_prefix: gen
#   rooms: {integers: [1, 6]}
#   insulation_scale: {normal: [1.0, 0.25], clip: [0.5, 1.8]}
#   tank_l: {choice: [200, 300, 500], weights: [1, 2, 1]}
#   battery_kwh: {choice: [0, 5, 10, 17.5]}
#   ev: {bernoulli: 0.6}
#   ev_shift_h: {uniform: [-2, 3], round_to: 0.25}
#   pv_kwp: {uniform: [0, 15], round_to: 0.5}
#   pv_azimuth_deg: {uniform: [90, 270]}
#   load_scale: {uniform: [0.5, 1.8]}
#   hot_water_scale: {uniform: [0.4, 2.0]}
