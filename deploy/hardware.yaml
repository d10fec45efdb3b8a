# Station settings for a line with real devices (copy to /etc/lfinspect/station.yaml).
# Every key can be overridden from the environment: STATION_<KEY>, nested with "__".
mode: hardware
host: 0.0.0.0              # behind the line's firewall; tokens are still required
port: 8000
var_dir: /var/lib/lfinspect
recipes_dir: /etc/lfinspect/recipes   # start from config/recipes/ and teach on your parts
max_body_bytes: 1000000
warm_kernels: true

devices:
  connect_timeout_s: 5
  scanner:
    url: /dev/lfinspect-scanner       # or usb://1209:4c44, or socket://10.0.0.21:4001
    line_timeout_s: 2.0
  psd:
    host: 10.0.0.22                   # Modbus TCP; for RTU: serial_port: /dev/lfinspect-psd
    port: 502
    unit: 1
  # camera:                           # GenICam camera through a GenTL producer
  #   cti: /opt/vendor/lib/producer.cti
  #   serial: "U500123"
  # lfg:                              # light-field generator
  #   host: 10.0.0.23
  #   port: 5025

jobs:
  queue_size: 8
  retry_after_s: 2
  acquisition_timeout_s: 120

store:
  keep_results_days: 365
  keep_artifacts_days: 30
  save_images: true
  save_raw: false

auth:
  enabled: true
  tokens: {}                          # prefer POST /api/v1/tokens; static tokens live here

# Webhooks to the MES: none until you name yours (a shipped example endpoint would be
# retried for ever and fill the dead letters). Uncomment and fill in, with a secret of
# your own (`python -c "import secrets,base64;print('whsec_'+base64.b64encode(secrets.token_bytes(24)).decode())"`):
webhooks: []
#  - url: https://<your-mes>/hooks/inspection
#    secret: whsec_<base64 of 24 random bytes>
#    events: [ResultReady, StateChanged, ConditionRaised]
#    max_attempts: 5
#    backoff_s: 1.0

# Line interfaces (README "Line interfaces"; both drive the same station as REST).
opcua:
  enabled: true
  endpoint: opc.tcp://0.0.0.0:4840    # OPC 40100 VisionSystem under Objects
  allow_anonymous: false              # users: any name + a bearer token as password
  trust_any_client: false             # trust clients: move their cert from
                                      # /var/lib/lfinspect/opcua/pki/rejected/ to trusted/
  certificate_roles: {}               # X509 user certs: "<sha256 hex>": line

plc:
  modbus:                             # station/line/plc/REGISTERS.md
    enabled: true
    host: 0.0.0.0                     # bind to the line network's interface
    port: 502
    unit: 1
    heartbeat_s: 1.0
    recipe_numbers:                   # PLC RECIPE_NO → recipe id (fix them on a line)
      1: lens-cmd
      2: lens-psd
      3: vial-inverse-lf
