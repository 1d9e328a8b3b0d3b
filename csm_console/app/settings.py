"""Console settings: a TOML file plus ``CSM_*`` environment variables (pydantic-settings).

Precedence, highest first: arguments passed in code (the CLI's ``--host``/``--port``),
environment variables (``CSM_PORT=8001``), the TOML file (``--config FILE`` or
``CSM_CONFIG``), the defaults below. Unknown keys are errors.
"""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from csm_console.controller.control.catalog import CONTROLLERS

__all__ = ["GAIN_MIN_PER_S", "ControllerName", "Settings", "load_settings"]

# the registered controllers (csm_console.controller.control.registry): the settings,
# the rig file and the API take their names
if TYPE_CHECKING:
    ControllerName = str
else:
    ControllerName = Literal[CONTROLLERS.names()]
# the lowest gain k of eq (26) the console takes, 1/s (a 20 s time constant; lower is no
# servoing: 5e-324 was accepted)
GAIN_MIN_PER_S = 0.05


class Settings(BaseSettings):
    """Everything the console process is configured with."""

    model_config = SettingsConfigDict(
        env_prefix="CSM_", extra="forbid", frozen=True, validate_default=True
    )

    host: str = Field("127.0.0.1", description="address the web app binds to")
    port: int = Field(8000, ge=0, le=65535, description="web app port (0 = any free port)")
    viser: bool = Field(True, description="serve the viser 3D view")
    viser_port: int = Field(8080, ge=0, le=65535, description="viser's port (moves if taken)")
    data_dir: Path = Field(Path("data"), description="trial database and saved pre-plans")
    # the data directory's free space (csm_console/app/storage.py, docs/console.md §5)
    storage_warn_free_mb: float = Field(
        1000.0,
        ge=0,
        allow_inf_nan=False,
        description="free space on the data directory's disk below which the console warns, MB",
    )
    storage_refuse_free_mb: float = Field(
        200.0,
        ge=0,
        allow_inf_nan=False,
        description="free space below which no trial starts, a running one ends (failed) "
        "and recordings stop, MB (at most storage_warn_free_mb)",
    )
    profile: Literal["paper", "fast"] = Field(
        "paper", description="simulated rig profile (a rig file's [sim] profile wins)"
    )
    rig_file: Path | None = Field(
        None, description="rig file (docs/rig-files.md); none: the simulated rig"
    )
    robot_seed: int = Field(0, ge=0, description="draws the simulated robot's errors")
    preplan_spacing_xy_mm: float = Field(
        50.0,
        gt=0,
        le=250,
        allow_inf_nan=False,
        description="the pre-plan grid's spacing in x and y, mm",
    )
    preplan_spacing_z_mm: float = Field(
        25.0, gt=0, le=225, allow_inf_nan=False, description="the pre-plan grid's spacing in z, mm"
    )
    autoload_preplan: bool = Field(True, description="load the newest saved pre-plan at start")
    preplan_speedup_sim: float = Field(
        4.0,
        ge=1,
        le=50,
        allow_inf_nan=False,
        description="the simulated rig's pre-plan runs up to this many times faster than "
        "real time, its cycles on time as in the bench (never on hardware or an emulator); "
        "1: real time",
    )
    jpeg_quality: int = Field(80, ge=10, le=100, description="the camera streams' JPEG quality")
    controller: ControllerName = Field(
        "improved", description="the controller at start (a rig file's [control] wins)"
    )
    gain: float = Field(
        4.0,
        ge=GAIN_MIN_PER_S,
        le=20,
        allow_inf_nan=False,
        description="k of eq (26), 1/s: the paper's method's; improved takes its own from the "
        "loop model unless auto_gain is off (a rig file's [control] wins)",
    )
    kalman: bool = Field(True, description="Kalman feed-forward of the target's velocity")
    stop_decel_rad_s2: float = Field(
        30.0,
        gt=0,
        le=100,
        allow_inf_nan=False,
        description="category-1 stop deceleration (capped at the rig's acceleration limit)",
    )
    gil_switch_interval_s: float = Field(
        0.0005,
        ge=1e-5,
        le=0.1,
        allow_inf_nan=False,
        description="sys.setswitchinterval while the console runs (see csm_console/app/main.py)",
    )
    operator_token: SecretStr | None = Field(
        None, description="required to operate from a non-loopback client (kept out of logs)"
    )
    allowed_hosts: tuple[str, ...] = Field(
        ("127.0.0.1", "localhost", "[::1]"),
        description="names the Host header may carry (DNS rebinding); the bind host is "
        'added; "*" allows any',
    )
    allowed_origins: tuple[str, ...] = Field(
        (),
        description="extra WebSocket Origins allowed besides http(s)://<allowed host>:<port>",
    )
    lease_timeout_s: float = Field(
        3.0,
        ge=0.2,
        le=3600,
        allow_inf_nan=False,
        description="the control lease ends (and the robot halts) without a heartbeat this long",
    )
    rate_limit_per_s: float = Field(
        20.0, ge=0, le=10_000, allow_inf_nan=False, description="control requests/s per client"
    )
    record_trials: bool = Field(True, description="write every trial as an MCAP file")
    recordings_max_mb: float = Field(
        2000.0,
        gt=0,
        allow_inf_nan=False,
        description="the recordings' total size cap, MB (the oldest are deleted first)",
    )
    recording_queue: int = Field(
        256, ge=8, le=10_000, description="cycles waiting for the MCAP writer (more are dropped)"
    )
    rate_limit_burst: int = Field(40, ge=1, le=100_000, description="token bucket size")
    # the edge's limits (docs/security.md): csm_console/app/edge.py, csm_console/app/server.py
    max_body_bytes: int = Field(
        1_000_000, ge=1024, le=1_000_000_000, description="a request body's size cap (413)"
    )
    body_timeout_s: float = Field(
        5.0,
        gt=0,
        le=600,
        allow_inf_nan=False,
        description="a request body arrives within this after its head, s (408)",
    )
    header_timeout_s: float = Field(
        5.0,
        gt=0,
        le=600,
        allow_inf_nan=False,
        description="a request's head arrives within this of the connection or of the "
        "previous response, s (else the connection is closed)",
    )
    keep_alive_s: int = Field(5, ge=1, le=600, description="an idle connection is closed, s")
    max_connections: int = Field(
        1000, ge=16, le=100_000, description="connections open at once (more are closed)"
    )
    max_streams: int = Field(
        64, ge=4, le=10_000, description="WebSockets and MJPEG streams open at once"
    )
    max_ws_message_bytes: int = Field(
        65_536, ge=1024, le=16_777_216, description="a WebSocket message's size cap"
    )

    @model_validator(mode="after")
    def _storage_thresholds(self) -> Settings:
        if self.storage_refuse_free_mb > self.storage_warn_free_mb:
            raise ValueError(
                "storage_refuse_free_mb must not exceed storage_warn_free_mb "
                f"({self.storage_refuse_free_mb} > {self.storage_warn_free_mb})"
            )
        return self

    @field_validator("host")
    @classmethod
    def _valid_host(cls, host: str) -> str:
        if host != "localhost":
            try:
                ipaddress.ip_address(host)
            except ValueError as exc:
                raise ValueError(
                    f"host must be an IP address or 'localhost'; got {host!r}"
                ) from exc
        return host

    @field_validator("allowed_hosts")
    @classmethod
    def _valid_hosts(cls, hosts: tuple[str, ...]) -> tuple[str, ...]:
        out = []
        for host in hosts:
            name = host.strip().lower()
            if name == "*":
                out.append(name)
                continue
            ipv6 = name.startswith("[") and name.endswith("]")
            if not name or (":" in name and not ipv6) or any(c in name for c in "/@ "):
                raise ValueError(f"allowed_hosts: {host!r} is not a host name (no port)")
            out.append(name)
        return tuple(out)

    @property
    def trusted_hosts(self) -> frozenset[str]:
        """``allowed_hosts`` plus the bind address (unless it is a wildcard)."""
        hosts = set(self.allowed_hosts)
        if self.host not in ("0.0.0.0", "::"):
            hosts.add(f"[{self.host}]" if ":" in self.host else self.host)
        return frozenset(hosts)

    @property
    def is_loopback(self) -> bool:
        return self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # the TOML file named by model_config["toml_file"] (see load_settings), lowest
        return init_settings, env_settings, TomlConfigSettingsSource(settings_cls)


def load_settings(config_file: Path | None = None, **overrides: object) -> Settings:
    """Settings from ``config_file`` (or ``$CSM_CONFIG``), the environment and ``overrides``.

    Raises:
        FileNotFoundError: the configuration file does not exist.
        pydantic.ValidationError: a value is invalid or a key is unknown.
    """
    path = config_file or (Path(os.environ["CSM_CONFIG"]) if os.environ.get("CSM_CONFIG") else None)
    if path is None:
        return Settings(**overrides)  # type: ignore[arg-type]
    if not path.is_file():
        raise FileNotFoundError(f"configuration file not found: {path}")
    with_file = type(
        "Settings", (Settings,), {"model_config": {**Settings.model_config, "toml_file": path}}
    )
    settings: Settings = with_file(**overrides)
    return settings
