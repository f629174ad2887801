# Point map of a LAB PLC over OPC UA WITHOUT SECURITY (policy None): no encryption, no
# signature, anonymous session. Only for a PLC on a bench or an isolated lab network; a
# building PLC uses Basic256Sha256 SignAndEncrypt (plc-opcua.example.yaml).
#
# With policy None the map takes no certificate, private_key, server_certificate,
# application_uri or mode: they would be ignored, so they are refused. A user name and password
# are optional (some lab PLCs still ask for them): username/username_env and
# password_env/password_file as in the secure example; leave them out for an anonymous session.

device:
  name: plc-lab
  protocol: opcua
  endpoint: opc.tcp://192.168.56.20:4840
  namespace_uri: urn:BeckhoffAutomation:Ua:PLC1
  timeout_s: 2.0
  connect_timeout_s: 3.0
  security:
    policy: "None"             # quoted: the YAML word None is a string here

points:
  phi_sh_272_kw: {node: s=MAIN.stSupervisor.fPhiSh272, type: REAL, unit: kW, min: 0.0,
                  max: 2.0, writable: true}
  p_sh_kw: {node: s=MAIN.stSupervisor.fPSh, type: REAL, unit: kW, min: 0.0, max: 1.5,
            writable: true}
  dhw_on: {node: s=MAIN.stSupervisor.bDhwOn, type: BOOL, writable: true}
  p_dhw_kw: {node: s=MAIN.stSupervisor.fPDhw, type: REAL, unit: kW, min: 0.0, max: 1.2,
             writable: true}
  heartbeat: {node: s=MAIN.stSupervisor.nHeartbeat, type: UDINT, min: 0, max: 4294967295,
              writable: true}
  valid_until_epoch_s: {node: s=MAIN.stSupervisor.nValidUntil, type: UDINT, unit: s, min: 0,
                        max: 4294967295, writable: true}
  t_room_272_c: {node: s=MAIN.stStatus.fTRoom272, type: REAL, unit: degC}
