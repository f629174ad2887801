# Point map of the building's TwinCAT PLC over OPC UA: space heating (per room) and hot water.
#
# Logical names on the left are what the daemon writes (DESIGN §3 units in the name); the PLC
# variable on the right. `node` is written WITHOUT `ns=`: the namespace index of `namespace_uri`
# is looked up after every connect (TwinCAT: urn:BeckhoffAutomation:Ua:PLC1, typically ns=4).
# type: REAL (float32) | LREAL (float64) | INT | UINT | DINT | UDINT | BOOL
#   (aliases float32, float64, int16, uint16, int32, uint32, bool).
# Engineering value = raw · scale + offset; min/max are engineering units. The daemon refuses
# (never clamps) a value outside [min, max]; the guard clamps before, the PLC clamps again after.
# Safety (DESIGN §6): the PLC uses the supervisor setpoints only while `heartbeat` keeps changing
# and `valid_until_epoch_s` (UTC seconds since 1970-01-01, UDINT) lies in the future; otherwise
# it falls back to its local control.
# Secrets: no password here. It comes from the environment variable named in password_env (or a
# root-only file in password_file); certificate paths are files on the gateway.
# Before the first run: `prosumer-daemon check --config daemon.yaml` connects read-only and
# verifies every node here against the PLC (exists, DataType matches `type`, writable).
# `type` must be the PLC variable's IEC type: a TwinCAT LREAL is `type: LREAL`, not REAL
# (see plc-twincat-lreal.example.yaml).

device:
  name: plc1
  protocol: opcua
  endpoint: opc.tcp://192.168.10.20:4840
  namespace_uri: urn:BeckhoffAutomation:Ua:PLC1
  timeout_s: 2.0               # per request; a frozen PLC is detected after this
  connect_timeout_s: 3.0       # connect + session + namespace lookup
  security:
    policy: Basic256Sha256     # "None" is for a lab PLC only: see plc-opcua-lab.example.yaml
                               # (policy None takes no mode/certificate keys; they are refused)
    mode: SignAndEncrypt       # or Sign
    certificate: /etc/prosumer-daemon/pki/client_cert.der
    private_key: /etc/prosumer-daemon/pki/client_key.pem
    # server_certificate: /etc/prosumer-daemon/pki/plc1.der   # pin it; else taken from endpoints
    application_uri: urn:prosumer-daemon:gateway   # must be the URI in the client certificate
    username_env: PROSUMER_PLC1_USER
    password_env: PROSUMER_PLC1_PASSWORD

points:
  # --- setpoints written every cycle --------------------------------------------------------
  phi_sh_272_kw:
    node: s=MAIN.stSupervisor.fPhiSh272
    type: REAL
    unit: kW
    min: 0.0
    max: 2.0
    writable: true
    description: thermal power setpoint room 272 (ceiling panels)
  phi_sh_273_kw:
    node: s=MAIN.stSupervisor.fPhiSh273
    type: REAL
    unit: kW
    min: 0.0
    max: 2.0
    writable: true
  phi_sh_274_kw:
    node: s=MAIN.stSupervisor.fPhiSh274
    type: REAL
    unit: kW
    min: 0.0
    max: 6.0
    writable: true
  p_sh_kw:
    node: s=MAIN.stSupervisor.fPSh
    type: REAL
    unit: kW
    min: 0.0
    max: 1.5
    writable: true
    description: SH heat pump electric power setpoint
  dhw_on:
    node: s=MAIN.stSupervisor.bDhwOn
    type: BOOL
    writable: true
  p_dhw_kw:
    node: s=MAIN.stSupervisor.fPDhw
    type: REAL
    unit: kW
    min: 0.0
    max: 1.2
    writable: true
  heartbeat:
    node: s=MAIN.stSupervisor.nHeartbeat
    type: UDINT
    min: 0
    max: 4294967295
    writable: true
    description: incremented by the daemon with every write (wraps at 2^32)
  valid_until_epoch_s:
    node: s=MAIN.stSupervisor.nValidUntil
    type: UDINT
    unit: s
    min: 0
    max: 4294967295
    writable: true
    description: setpoint lease end, UTC seconds since the Unix epoch
  # --- read-back and measurements -----------------------------------------------------------
  supervisor_active:
    node: s=MAIN.stStatus.bSupervisorActive
    type: BOOL
    description: PLC follows the supervisor (heartbeat moving, lease valid)
  t_room_272_c:
    node: s=MAIN.stStatus.fTRoom272
    type: REAL
    unit: degC
  t_dhw_c:
    node: s=MAIN.stStatus.fTDhw
    type: REAL
    unit: degC
  p_sh_meas_kw:
    node: s=MAIN.stStatus.nPShW
    type: INT
    scale: 0.001               # W on the PLC → kW
    unit: kW
