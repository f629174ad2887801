# An identification mapping (`prosumer-daemon identify --mapping`), for the measured home 2 of
# tests/identification/data (columns t, Ps, Ta, yTi, Thm). No example ships in config/, so the
# loader tests start from this one.
time_column: t
separator: ","
step_min: 15
k_steps: 96
huber_delta: 0.2
scale:
  Ps: 1000.0            # kW/m² → W/m²
rooms:
  blg2:
    t_room_c: yTi
    phi_sh_kw: Thm      # a heating signal: b is then per unit
    t_amb_c: Ta
    ghi_w_per_m2: Ps
