# Point map of the battery inverter, EV charger and PV inverter behind one Modbus TCP gateway
# (holding registers, function codes 3 / 16; one unit id). Addresses are 0-based register
# numbers as on the wire (a data sheet's "40001" is address 0).
#
# type: REAL (float32) | LREAL | INT | UINT | DINT | UDINT | BOOL (0/1 in one register).
# word_order (32/64-bit): big = high word first (ABCD), little = low word first (CDAB).
# Scaled integers: engineering = raw · scale + offset; a negative scale flips the sign
# convention (the daemon: charging > 0; this battery: discharging > 0). min/max are engineering
# units; out-of-range values are refused per point, never clamped here.
# Contiguous writable points are written with one FC16 (≤ 123 registers) and read back (FC3).
# heartbeat / valid_until_epoch_s (UTC seconds since 1970-01-01): the gateway's watchdog drops
# to local control (battery idle, EV at its default current, PV limit 100 %) when they stall.

device:
  name: inverters
  protocol: modbus
  host: 192.168.10.30
  port: 502
  unit_id: 1
  timeout_s: 1.0               # per request; frozen server detected after timeout·(retries+1)
  connect_timeout_s: 2.0
  retries: 1

points:
  # --- setpoints: one contiguous block 100..106 → one FC16 --------------------------------
  p_bat_kw:
    address: 100
    type: DINT
    word_order: big
    scale: -0.001              # W, discharging positive on the device → kW, charging positive
    unit: kW
    min: -5.0
    max: 5.0
    writable: true
  p_ev_kw:
    address: 102
    type: INT
    scale: 0.01                # 10 W steps
    unit: kW
    min: -7.0
    max: 7.0
    writable: true
  p_pv_limit_kw:
    address: 103
    type: UINT
    scale: 0.01
    unit: kW
    min: 0.0
    max: 10.0                  # write the maximum for "no limit"
    writable: true
  heartbeat:
    address: 104
    type: UINT
    min: 0
    max: 65535
    writable: true
    description: incremented with every write (wraps at 2^16)
  valid_until_epoch_s:
    address: 105
    type: UDINT
    word_order: big
    unit: s
    min: 0
    max: 4294967295
    writable: true
  # --- the battery inverter's grid-target mode (DSO windows; flex.grid_target_mode) --------
  p_flex_target_kw:
    address: 107
    type: DINT
    word_order: big
    scale: 0.001               # W; the flexible circuits' sum the inverter holds (import > 0)
    unit: kW
    min: -30.0
    max: 30.0
    writable: true
    description: grid-setpoint of the flexible circuits' meter while flex_target_enable
  flex_target_enable:
    address: 109
    type: BOOL
    writable: true
    description: true inside an accepted DSO window (the inverter then ignores p_bat_kw)
  # --- the battery inverter's grid-limit mode (DSO limit windows; "peak shaving" / "grid
  #     import limit" on hybrid inverters with a grid meter) ------------------------------
  p_import_cap_kw:
    address: 110
    type: DINT
    word_order: big
    scale: 0.001               # W; the grid meter's import the inverter keeps at most
    unit: kW
    min: 0.0
    max: 50.0
    writable: true
    description: grid import cap while grid_limit_enable (the point's maximum otherwise)
  p_export_cap_kw:
    address: 112
    type: DINT
    word_order: big
    scale: 0.001
    unit: kW
    min: 0.0
    max: 50.0
    writable: true
    description: grid export cap while grid_limit_enable
  grid_limit_enable:
    address: 114
    type: BOOL
    writable: true
    description: true inside an accepted grid-limit window (p_bat_kw still followed below the cap)
  soc_bat_pct:
    address: 200
    type: REAL
    word_order: little         # this inverter sends float32 low word first
    unit: "%"
  soc_ev_pct:
    address: 202
    type: UINT
    scale: 0.1
    unit: "%"
  ev_plugged:
    address: 203
    type: BOOL
  p_pv_kw:
    address: 204
    type: DINT
    scale: -0.001              # W produced (positive) → kW, production negative (paper)
    unit: kW
