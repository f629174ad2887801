# prosumer-daemon service configuration (/etc/prosumer-daemon/daemon.yaml).
# Relative paths are resolved against this file's folder. No secrets here: the historian URL and
# password come from /etc/prosumer-daemon/env (PROSUMER_HISTORIAN_URL, ...) or credential files.
site: site.yaml
historian: historian.yaml
points:
  - points/plc-opcua.yaml
  - points/inverter-modbus.yaml
# weather and carbon-intensity forecast on 15 min, columns time_utc,t_amb_c,ghi_w_per_m2,
# ci_g_per_kwh, refreshed by your forecast fetch job
forecast_table: /var/lib/prosumer-daemon/forecasts.csv
dso_folder: /var/lib/prosumer-daemon/dso
ev_schedule: /var/lib/prosumer-daemon/ev.csv   # the driver's plan: arrival_utc,departure_utc[,trip_kwh]
status_file: /run/prosumer-daemon/status.json
# write-ahead note of each write batch: a batch a killed daemon left half applied is recorded as
# <cycle_id>-interrupted after the restart (persistent storage: /run is emptied on stop)
write_journal: /var/lib/prosumer-daemon/write-journal.json
# the DSO requests accepted and being settled, saved every cycle: a restart keeps them
flex_state: /var/lib/prosumer-daemon/flex-state.json
site_id: building-1
solve_deadline_s: 120
grace_s: 180
# the DSO HTTP API, served by `run` next to the cycle (README: "Connecting a DSO over HTTP").
# Tokens come from a systemd credential (LoadCredential=dso-tokens:... in the unit).
# dso_http:
#   listen: 127.0.0.1            # or the gateway's LAN/VPN address the DSO reaches
#   port: 8787
#   site_tokens_file: ${CREDENTIALS_DIRECTORY}/dso-tokens
#   max_pending: 1000            # requests queued between two cycles; 429 + Retry-After beyond
#   max_pending_bytes: 16000000
#   max_body_bytes: 256000
#   docs: false                  # /openapi.json and /docs (token required) when true
# the DSO over OpenADR 3.1.0, the building as a VEN (README: "Connecting a DSO over OpenADR 3").
# The client secret comes from a systemd credential (LoadCredential=openadr3-secret:... in the
# unit); the VTN's address must be in the unit's IPAddressAllow=.
# dso_openadr3:
#   vtn_url: https://vtn.dso.example/openadr3/3.1.0
#   client_id: building-1
#   client_secret_file: ${CREDENTIALS_DIRECTORY}/openadr3-secret
#   program: flex-zurich-north   # the DSO's program, by programName
#   ven_name: building-1         # registered by name (found first, created if missing)
#   resource_name: building-1-grid
#   poll_s: 60                   # GET /events every minute (webhooks, if any, come on top)
#   request_payload_types:       # added to IMPORT/EXPORT_CAPACITY_LIMIT → IMPORT/EXPORT_LIMIT
#     X_FLEX_POWER_TARGET: POWER
#   # state_dir: /var/lib/prosumer-daemon/openadr3   # default: beside flex_state
#   # callback:                  # webhooks: the VTN must reach url (IPAddressAllow= too)
#   #   listen: 192.168.10.5
#   #   port: 8790
#   #   url: http://192.168.10.5:8790/openadr3/notify
# the operator's status page and /metrics (README: "Status page and metrics"): loopback only by
# default; with a token, operator tokens come from a systemd credential (LoadCredential=
# operator-tokens:... in the unit)
status_page:
  access: loopback
  # access: token
  # operator_tokens_file: ${CREDENTIALS_DIRECTORY}/operator-tokens
  # listen: 127.0.0.1          # only without dso_http (with it, the page is on dso_http's port)
  # port: 8788
