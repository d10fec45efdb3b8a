# Station settings. Every key can be overridden from the environment:
# STATION_<KEY>, nested with "__" (STATION_JOBS__QUEUE_SIZE=4). See README "Configuration".
mode: simulator            # simulator: devices simulated (see simulator.process); hardware: see deploy/hardware.yaml
host: 127.0.0.1
port: 8000
# var_dir: var             # results database and artifacts (default: $LFINSPECT_VAR_DIR or var/)
max_body_bytes: 1000000    # larger request bodies answer 413
warm_kernels: true         # compile numba kernels before /ready says ready

simulator:
  scene: lens-biconvex-ok  # part placed at start-up (config/scenes/<name>.yaml; "name#k" = part k)
  seed: 0
  scanner_transport: tcp   # tcp or pty (the scanner's serial protocol either way)
  devices: [scanner, psd, camera, lfg, light]
  process: true            # scanner + PSD simulators in a child process (sim/process.py)

jobs:
  queue_size: 8            # a full queue answers 503 with Retry-After
  retry_after_s: 2
  acquisition_timeout_s: 120

store:
  keep_results_days: 90
  keep_artifacts_days: 14
  save_images: true        # inspection image (.npy) and pseudo-colour PNG per result
  save_raw: false          # raw acquisition (.npz) per result
  render_png: on_demand    # pseudo-colour PNG on first request (eager: with the result)
  # A write that fails for space: condition "storage full: N MB free", state Error, 507;
  # cleared by itself once free_space_resume_mb are free again (docs/reliability.md).
  free_space_warn_mb: 512  # warn (log, StorageLow event) below this, before it is full
  free_space_resume_mb: 8
  free_space_check_s: 5

replays:                   # POST /api/v1/replays: a bounded queue
  max_running: 1           # at once
  max_queued: 2            # waiting; one more answers 429 with Retry-After
  worker_memory_mb: 512    # workers per replay <= jobs.memory_budget_mb / this

auth:
  enabled: true
  tokens: {}               # extra bearer tokens: {"<token>": operator|line|admin}

webhooks: []               # [{url: https://mes.example/hooks, secret: "whsec_...", events: [ResultReady]}]

# Line interfaces (README "Line interfaces: OPC UA and PLC handshake"); off by default.
opcua:
  enabled: false           # STATION_OPCUA__ENABLED=true
  endpoint: opc.tcp://127.0.0.1:4840
plc:
  modbus:                  # register map: station/line/plc/REGISTERS.md
    enabled: false         # STATION_PLC__MODBUS__ENABLED=true
    # Modbus has NO authentication: anyone who reaches the port can trigger, halt and
    # reset. Bind host to the line-network interface only (never 0.0.0.0 on a shared or
    # office network) and firewall the port to the PLC's address.
    host: 127.0.0.1
    max_connections: 8     # one more is closed at once (logged)
    idle_timeout_s: 60     # a connection silent this long (also right after connect) is closed
    port: 502
    unit: 1
