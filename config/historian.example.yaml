# Historian mapping: where each logical signal the controller reads lives in the SQL historian,
# and how it is checked. Loaded by adapters.historian_sql.mapping.load_mapping (pydantic,
# unknown keys rejected; every problem is reported with its YAML path).
#
# Secrets never go here. The URL comes from $PROSUMER_HISTORIAN_URL (e.g.
# postgresql+psycopg://prosumer@historian.local:5432/building, sqlite:////var/lib/prosumer/hist.db,
# mssql+pyodbc://prosumer@dsn_name); the password from $PROSUMER_HISTORIAN_PASSWORD or the first
# line of the file named by $PROSUMER_HISTORIAN_CREDENTIALS. A URL with a password in this file is
# an error.
#
# Times: stored as UTC. time_type timestamp = naive UTC (SQLite: 'YYYY-MM-DD HH:MM:SS.ffffff'
# text), timestamptz = TIMESTAMPTZ / DATETIMEOFFSET, iso_text = 'YYYY-MM-DDTHH:MM:SS.ffffff+00:00'.
# Values: canonical = (raw * scale + offset) converted from `unit` to the unit the signal name
# ends in (_c °C, _kw kW, _pct %, _l litres, _w_per_m2 W/m²). min/max in canonical units.
# Durations: seconds or 90s / 15min / 2h / 1d.
version: 1

connection:
  # url: postgresql+psycopg://prosumer@historian.local:5432/building   # used when
  #   $PROSUMER_HISTORIAN_URL is unset (no password here). `run`, `once` and `check` refuse to
  #   start with neither, and a SQLite URL must name an existing file: the daemon never creates
  #   an empty historian (the embedded SQLite historian is `prosumer-daemon demo`'s).
  connect_timeout_s: 5

future_tolerance: 60s                  # samples time-stamped up to now + 60 s count as current

tables:
  meas:                                # long/narrow: one row per (ts, tag, value)
    name: measurements
    layout: long
    time_column: ts
    time_type: timestamp
    tag_column: tag
    value_column: value
  weather:                             # wide: one row per ts, a column per signal
    name: weather
    layout: wide
    time_column: ts
    time_type: timestamp

signals:
  t_room_c.272:
    table: meas
    tag: R272.T_air
    max_age: 30min
    min: 5
    max: 40
    flatline: {duration: 3h, tolerance: 0.0}   # a live room sensor moves within 3 h
  t_room_c.273:
    table: meas
    tag: R273.T_air
    max_age: 30min
    min: 5
    max: 40
    flatline: {duration: 3h}
  t_room_c.274:
    table: meas
    tag: R274.T_air
    max_age: 30min
    min: 5
    max: 40
    flatline: {duration: 3h}
  t_dhw_c:
    table: meas
    tag: DHW.T_tank_top
    max_age: 30min
    min: 5
    max: 95
    flatline: {samples: 24}
  soc_bat_pct:
    table: meas
    tag: BAT.SOC
    unit: "%"
    max_age: 30min
    min: 0
    max: 100
  soc_ev_pct:                          # constant while unplugged: no flat-line check
    table: meas
    tag: EV.SOC
    max_age: 2h
    min: 0
    max: 100
  ev_connected:
    table: meas
    tag: EV.plugged
    boolean: true
    max_age: 30min
  p_pv_kw:                             # PV output is negative (DESIGN §3); the inverter logs +W
    table: meas
    tag: PV.P_ac
    unit: W
    scale: -1
    max_age: 30min
    min: -20
    max: 0
  p_grid_kw:                           # grid meter, import positive (DESIGN §3): settles DSO
    table: meas                        # requests (the flexible power is p_grid − p_fix)
    tag: GRID.P
    unit: W
    max_age: 30min
    min: -60
    max: 60
  p_fix_kw:
    table: meas
    tag: LOAD.P_fix
    unit: W
    max_age: 30min
    min: 0
    max: 40
  dhw_draw_l:                          # litres drawn in the last 15 min
    table: meas
    tag: DHW.draw
    max_age: 30min
    min: 0
    max: 500
  t_amb_c:
    table: weather
    column: t_amb
    max_age: 1h
    min: -40
    max: 50
    flatline: {duration: 6h, tolerance: 0.01}
  ghi_w_per_m2:                        # zero all night: no flat-line check
    table: weather
    column: ghi
    max_age: 1h
    min: 0
    max: 1400

audit:
  url: sqlite:////var/lib/prosumer-daemon/audit.sqlite   # the unit's StateDirectory; $PROSUMER_AUDIT_URL wins
  table: prosumer_audit
  retention_days: 400
