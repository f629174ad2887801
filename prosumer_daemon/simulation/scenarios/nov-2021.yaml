# The paper's reference week in our virtual testbed: Monday 2021-11-15 (local time), 7 days,
# Swiss grid carbon intensity (perfect forecast, as the paper), Aachen weather with a forecast
# issued every 12 h whose error grows with lead time, the synPRO household, LPG hot-water draws and
# Norwegian EV sessions mapped onto the calendar (shipped reference data, see ATTRIBUTION.md).
# The controller's room and tank models are identified from twin history of 1–14 November.
name: nov-2021
description: Paper's reference week (Mon 2021-11-15, 7 days), NEST UMAR-like twin
timezone: Europe/Zurich
start: 2021-11-15
days: 7
history_start: 2021-11-01
site: config/site.example.yaml
twin: config/twin.example.yaml
seed: 2021
forecasts:
  weather_sigma_t_c_per_sqrt_h: 0.4      # ambient temperature error std grows as σ·√(lead h)
  weather_sigma_ghi_rel_per_sqrt_h: 0.08 # relative irradiance error, multiplicative
  weather_issue_every_h: 12              # a new weather forecast at 00 and 12 UTC
  carbon: perfect                        # as the paper; "noisy" adds a growing relative error
  load_tau_h: 1.5                        # 15-min → 24-h persistence blend time constant
identify: true
