"""Station settings: ``config/station.yaml`` plus ``STATION_*`` environment overrides.

Precedence (highest first): keyword arguments, environment variables
(``STATION_PORT=9000``, nested with ``__``: ``STATION_JOBS__QUEUE_SIZE=4``),
the YAML file, the defaults below. ``LFINSPECT_VAR_DIR`` sets the data folder
as everywhere else in the project. Validation errors name the field, the value
and the file, so a typo in the YAML fails at start-up, not mid-shift.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, HttpUrl, ValidationError, model_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

__all__ = ["REPO_ROOT", "Settings", "load_settings"]

REPO_ROOT = Path(__file__).resolve().parent.parent


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ScannerConfig(_Section):
    url: str = Field(description="pyserial URL, /dev/tty path, socket://host:port or usb://VID:PID")
    line_timeout_s: float = Field(2.0, gt=0)


class PsdConfig(_Section):
    host: str | None = None
    port: int = Field(502, ge=1, le=65535)
    serial_port: str | None = None
    baudrate: int = 115200
    unit: int = Field(1, ge=0, le=247)
    #: Modbus TCP data-page reads (drivers/psd/REGISTERS.md): parallel connections (0: one
    #: request at a time over pymodbus), outstanding transactions per connection (1 for a
    #: PSD that answers one at a time; as many as its firmware queues: 64 reads a headlamp
    #: map with about a third of the CPU of 8), float32 or 16-bit fixed-point means (map v2).
    connections: int = Field(1, ge=0, le=16)
    window: int = Field(8, ge=1, le=64)
    data_format: Literal["float32", "fixed16"] = "float32"

    @model_validator(mode="after")
    def _one_link(self) -> PsdConfig:
        if (self.host is None) == (self.serial_port is None):
            raise ValueError("give exactly one of 'host' (Modbus TCP) or 'serial_port' (RTU)")
        return self


class CameraConfig(_Section):
    cti: str | None = Field(None, description="GenTL producer (.cti) path")
    serial: str | None = None


class LfgConfig(_Section):
    host: str
    port: int = Field(ge=1, le=65535)


class LightConfig(_Section):
    host: str
    port: int = Field(ge=1, le=65535)


class DevicesConfig(_Section):
    """Hardware devices (ignored in simulator mode, where the bench provides them)."""

    scanner: ScannerConfig | None = None
    psd: PsdConfig | None = None
    camera: CameraConfig | None = None
    lfg: LfgConfig | None = None
    light: LightConfig | None = None
    connect_timeout_s: float = Field(5.0, gt=0)


class SimFaultsConfig(_Section):
    """Seeded random scanner faults (soak runs; ``sim.chaos``); off by default."""

    rate: float = Field(0.0, ge=0, le=1, description="probability that a scan gets a fault")
    kinds: tuple[Literal["corrupt", "garbage", "drop", "duplicate", "conflict", "disconnect",
                         "error"], ...] = Field(("error", "drop", "corrupt"), min_length=1)
    seed: int = 0


class SimulatorConfig(_Section):
    scene: str = Field("lens-biconvex-ok", description="part placed at start-up (config/scenes/)")
    seed: int = 0
    scanner_transport: Literal["tcp", "pty"] = "tcp"
    devices: tuple[Literal["scanner", "psd", "camera", "lfg", "light"], ...] = (
        "scanner", "psd", "camera", "lfg", "light")
    #: Host the scanner and PSD simulators in a child process of the daemon (same wires;
    #: the daemon's event loop then does only the daemon's work). config/station.yaml sets it.
    process: bool = False
    faults: SimFaultsConfig = SimFaultsConfig()


class JobsConfig(_Section):
    queue_size: int = Field(8, ge=1, le=10_000)
    retry_after_s: int = Field(2, ge=1)
    acquisition_timeout_s: float = Field(120.0, gt=0)
    memory_budget_mb: float = Field(
        2048.0, gt=0, le=1 << 20,
        description="per-job memory estimate above which a job (or a prepare) is refused "
        "with 422 before any work starts (station/inspection/budget.py)")
    idempotency_window_s: float = Field(
        86_400.0, gt=0, description="how long an Idempotency-Key maps to its job (then forgotten)")


class ReplaysConfig(_Section):
    """Replays (``POST /api/v1/replays``): a bounded queue, workers within the memory budget."""

    max_running: int = Field(1, ge=1, le=8, description="replays that run at once")
    max_queued: int = Field(2, ge=0, le=100, description="replays that wait for a slot; "
                            "beyond them a new one answers 429 with Retry-After")
    retry_after_s: int = Field(30, ge=1, le=3600)
    worker_memory_mb: float = Field(
        512.0, gt=0, description="memory estimate of one replay worker process; a replay gets "
        "at most jobs.memory_budget_mb / worker_memory_mb workers (at least 1)")


class StoreConfig(_Section):
    keep_results_days: float = Field(90.0, gt=0)
    keep_artifacts_days: float = Field(14.0, gt=0)
    save_raw: bool = False
    #: raw acquisitions as a zarr group per result (``raw.zarr``, station/store/archive.py) or
    #: the older ``raw.npz``
    raw_format: Literal["zarr", "npz"] = "zarr"
    #: the artifact root as Dask workers see it (an fsspec URL, e.g. a shared mount);
    #: default: this station's artifact folder
    archive_url: str | None = Field(None, max_length=1024)
    save_images: bool = True
    render_png: Literal["on_demand", "eager"] = "on_demand"
    keep_events_days: float = Field(
        7.0, gt=0, description="durable events and finished webhook deliveries kept this long")
    free_space_warn_mb: float = Field(
        512.0, ge=0, description="free space on the volume of var/ below which the station "
        "warns (log, StorageLow event, /system storage.state 'low') before it is full")
    free_space_resume_mb: float = Field(
        8.0, ge=0, description="after a full disk: free space at which the station tries a "
        "write again and, when it succeeds, clears the 'storage_full' condition itself")
    free_space_check_s: float = Field(5.0, gt=0, le=3600,
                                      description="how often the free space is looked at")


class WebhookConfig(_Section):
    url: HttpUrl
    secret: str = Field(min_length=8, description="shared secret; 'whsec_' + base64 or raw text")
    events: tuple[str, ...] = ("ResultReady",)
    max_attempts: int = Field(5, ge=1, le=20)
    backoff_s: float = Field(1.0, gt=0)
    backoff_max_s: float = Field(300.0, gt=0, description="cap of the exponential back-off")
    jitter: float = Field(0.5, ge=0, le=1, description="back-off shortened by up to this "
                          "random fraction")
    timeout_s: float = Field(5.0, gt=0)
    drain_s: float = Field(3.0, ge=0, le=60, description="a graceful stop waits this long "
                           "for pending deliveries (the rest go after the next start)")


class AuthConfig(_Section):
    enabled: bool = True
    tokens: dict[str, Literal["operator", "line", "admin"]] = Field(
        default_factory=dict, description="extra tokens → role"
    )
    token_ttl_days: float | None = Field(
        90.0, gt=0, description="default lifetime of tokens created through the API "
        "(null: no expiry)")
    max_failures: int = Field(
        20, ge=1, description="failed authentications per client address and window before "
        "429 + Retry-After")
    failure_window_s: float = Field(60.0, gt=0)
    session_recheck_s: float = Field(
        5.0, gt=0, le=300, description="how often an open session (SSE stream) checks that "
        "its token is still valid and its role still allows it; a revoke ends it at once")
    operator_can_stop: bool = Field(
        False, description="an operator token may Stop continuous running and Halt the "
        "station (REST, dashboard); otherwise these need the line role")


class OpcUaConfig(_Section):
    """OPC UA server after OPC 40100 (``station/line/opcua/``); see README "OPC UA"."""

    enabled: bool = False
    endpoint: str = Field("opc.tcp://127.0.0.1:4840", pattern=r"^opc\.tcp://[^/:\s]+:\d{1,5}/?$",
                          description="opc.tcp://host:port (port 0: any free port, tests)")
    allow_anonymous: bool = Field(False, description="anonymous sessions get role 'operator'")
    trust_any_client: bool = Field(
        False, description="accept any client application certificate; otherwise only those "
        "in var/opcua/pki/trusted/ (rejected ones are saved to var/opcua/pki/rejected/)")
    certificate_roles: dict[str, Literal["operator", "line", "admin"]] = Field(
        default_factory=dict, description="X509 user identity: certificate SHA-256 hex → role")
    max_connections: int = Field(
        256, ge=1, le=10_000, description="open TCP connections at most; at the limit a new "
        "one closes the oldest that has no activated session yet, or is refused (logged)")
    handshake_timeout_s: float = Field(
        10.0, gt=0, le=300, description="a connection without an activated session after "
        "this long is closed (hello, secure channel and session included)")
    session_check_s: float = Field(
        1.0, gt=0, le=60, description="open sessions' API tokens are checked again this "
        "often (revoked/expired: the session is closed); method calls check on every call")


class ModbusPlcConfig(_Section):
    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = Field(502, ge=0, le=65535, description="0: any free port (tests)")
    unit: int = Field(1, ge=0, le=247)
    heartbeat_s: float = Field(1.0, gt=0, le=60)
    max_connections: int = Field(
        8, ge=1, le=256, description="open Modbus connections; one more is closed (logged)")
    idle_timeout_s: float = Field(
        60.0, gt=0, le=3600,
        description="close a connection that sends no request this long (also after connect)")
    recipe_numbers: dict[int, str] = Field(
        default_factory=dict,
        description="RECIPE_NO → recipe id; empty: the recipe ids in sorted order from 1")

    @model_validator(mode="after")
    def _numbers_fit(self) -> ModbusPlcConfig:
        bad = sorted(n for n in self.recipe_numbers if not 1 <= n <= 0xFFFF)
        if bad:
            raise ValueError(f"recipe_numbers {bad}: RECIPE_NO is a register, 1…65535")
        return self


class PlcConfig(_Section):
    """PLC handshake (``station/line/plc/REGISTERS.md``)."""

    modbus: ModbusPlcConfig = ModbusPlcConfig()


def _yaml_path() -> Path:
    return Path(os.environ.get("STATION_CONFIG", REPO_ROOT / "config" / "station.yaml"))


class Settings(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix="STATION_", env_nested_delimiter="__", extra="forbid", validate_default=True
    )

    mode: Literal["simulator", "hardware"] = "simulator"
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    var_dir: Path = Field(default_factory=lambda: Path(os.environ.get("LFINSPECT_VAR_DIR", "var")))
    recipes_dir: Path = REPO_ROOT / "config" / "recipes"
    scenes_dir: Path = REPO_ROOT / "config" / "scenes"
    max_body_bytes: int = Field(1_000_000, ge=1024)
    warm_kernels: bool = True
    devices: DevicesConfig = DevicesConfig()
    simulator: SimulatorConfig = SimulatorConfig()
    jobs: JobsConfig = JobsConfig()
    replays: ReplaysConfig = ReplaysConfig()
    store: StoreConfig = StoreConfig()
    webhooks: tuple[WebhookConfig, ...] = ()
    auth: AuthConfig = AuthConfig()
    admin_token: str | None = Field(None, min_length=16)
    opcua: OpcUaConfig = OpcUaConfig()
    plc: PlcConfig = PlcConfig()
    long_poll_max_s: float = Field(
        60.0, ge=0, le=60, description="the longest ?wait= a long poll on the results "
        "holds (shorter asks are kept; 0 turns long polls off)")
    webhook_local_targets: bool = Field(
        False, description="webhooks registered through the API (POST "
        "/api/v1/webhooks/endpoints) may target loopback and link-local addresses "
        "(a receiver on this PC; off: refused, as the cloud metadata address would be)")

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return (init_settings, env_settings, _YamlSource(settings_cls))


class _YamlSource(PydanticBaseSettingsSource):
    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:
        return None, field_name, False

    def __call__(self) -> dict[str, Any]:
        path = _yaml_path()
        if not path.is_file():
            return {}
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not valid YAML: {exc}") from exc
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of settings, got {type(data).__name__}")
        return data


def load_settings(config: str | Path | None = None, **overrides: Any) -> Settings:
    """Validated settings from ``config`` (default ``config/station.yaml``), env and overrides.

    Raises
    ------
    ValueError
        One line per wrong field: where it came from, the field path and what is wrong.
    """
    old = os.environ.get("STATION_CONFIG")
    if config is not None:
        os.environ["STATION_CONFIG"] = str(config)
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        lines = [
            f"  {'.'.join(str(p) for p in e['loc'])}: {e['msg']} (got {e.get('input')!r})"
            for e in exc.errors()
        ]
        raise ValueError(
            f"invalid station settings (file {_yaml_path()}, env STATION_*):\n" + "\n".join(lines)
        ) from None
    finally:
        if config is not None:
            if old is None:
                os.environ.pop("STATION_CONFIG", None)
            else:
                os.environ["STATION_CONFIG"] = old
    if settings.admin_token is None and os.environ.get("STATION_ADMIN_TOKEN"):
        settings = settings.model_copy(update={"admin_token": os.environ["STATION_ADMIN_TOKEN"]})
    return settings
