# Point map of a Beckhoff TwinCAT 3 PLC (TF6100 OPC UA server) whose supervisor variables are
# LREAL (64-bit float, OPC UA DataType Double) and whose PLC namespace sits at ns=4.
#
# TwinCAT's OPC UA server registers its own namespaces first, so the PLC1 namespace
# urn:BeckhoffAutomation:Ua:PLC1 is typically ns=4 (it may move with the server's
# configuration). Never write ns= here: the daemon looks the index of namespace_uri up after
# every connect, e.g. `ns=4;s=MAIN.stSupervisor.fPSh` below.
#
# `type` is the PLC variable's declared type (the PLC program's truth): LREAL ↔ Double,
# REAL ↔ Float, UDINT ↔ UInt32, BOOL ↔ Boolean, INT ↔ Int16, UINT ↔ UInt16, DINT ↔ Int32.
# At every connect the daemon reads each node's DataType and refuses the device if it differs,
# with one line per point, e.g.
#   p_sh_kw: PLC node MAIN.stSupervisor.fPSh is Double (LREAL), map says REAL
# Check a new map with `prosumer-daemon check --config daemon.yaml` (read-only).
#
# supervisor_enable (optional, writable BOOL): written true with every lease and false when the
# daemon releases the PLC (a refused setpoint, no valid plan), so the PLC program can drop to
# its local control at once instead of waiting for the lease to run out.
#
# Write protocol (DESIGN §6): the setpoints are written first and read back; only when every
# setpoint of every device is accepted and verified are heartbeat and valid_until_epoch_s (and
# supervisor_enable) written, in a separate final write.

device:
  name: plc1
  protocol: opcua
  endpoint: opc.tcp://192.168.10.20:4840
  namespace_uri: urn:BeckhoffAutomation:Ua:PLC1
  timeout_s: 2.0
  connect_timeout_s: 3.0
  security:
    policy: Basic256Sha256
    mode: SignAndEncrypt
    certificate: /etc/prosumer-daemon/pki/client_cert.der
    private_key: /etc/prosumer-daemon/pki/client_key.pem
    application_uri: urn:prosumer-daemon:gateway
    username_env: PROSUMER_PLC1_USER
    password_file: /run/credentials/prosumer-daemon.service/plc1-password

points:
  phi_sh_272_kw: {node: s=MAIN.stSupervisor.fPhiSh272, type: LREAL, unit: kW, min: 0.0,
                  max: 2.0, writable: true}
  phi_sh_273_kw: {node: s=MAIN.stSupervisor.fPhiSh273, type: LREAL, unit: kW, min: 0.0,
                  max: 2.0, writable: true}
  phi_sh_274_kw: {node: s=MAIN.stSupervisor.fPhiSh274, type: LREAL, unit: kW, min: 0.0,
                  max: 6.0, writable: true}
  p_sh_kw: {node: s=MAIN.stSupervisor.fPSh, type: LREAL, unit: kW, min: 0.0, max: 1.5,
            writable: true}
  dhw_on: {node: s=MAIN.stSupervisor.bDhwOn, type: BOOL, writable: true}
  p_dhw_kw: {node: s=MAIN.stSupervisor.fPDhw, type: LREAL, unit: kW, min: 0.0, max: 1.2,
             writable: true}
  heartbeat: {node: s=MAIN.stSupervisor.nHeartbeat, type: UDINT, min: 0, max: 4294967295,
              writable: true}
  valid_until_epoch_s: {node: s=MAIN.stSupervisor.nValidUntil, type: UDINT, unit: s, min: 0,
                        max: 4294967295, writable: true}
  supervisor_enable: {node: s=MAIN.stSupervisor.bEnable, type: BOOL, writable: true}
  supervisor_active: {node: s=MAIN.stStatus.bSupervisorActive, type: BOOL}
  t_room_272_c: {node: s=MAIN.stStatus.fTRoom272, type: LREAL, unit: degC}
  t_dhw_c: {node: s=MAIN.stStatus.fTDhw, type: LREAL, unit: degC}
