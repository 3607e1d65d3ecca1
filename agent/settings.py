"""Process settings, from ``STEPAGENT_*`` environment variables and an optional ``.env``.

Secrets are :class:`pydantic.SecretStr`: they print as ``**********`` and are never
logged. Settings are read once at the edge (the CLI) and passed down; the pure
packages (``identify``, ``signals``, the numerics of ``checks``) never import this.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pydantic import Field, SecretStr, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from agent.errors import SettingsError

__all__ = ["Settings", "load_settings", "repo_config_dir"]


def repo_config_dir() -> Path:
    """Return the ``config/`` directory to use when none is configured.

    ``./config`` when it exists (a checkout or the container's working directory), else
    the one beside the ``agent`` package (an editable install run from elsewhere).
    """
    here = Path.cwd() / "config"
    if here.is_dir():
        return here
    return Path(__file__).resolve().parents[1] / "config"


class Settings(BaseSettings):
    """Settings of one stepagent process."""

    model_config = SettingsConfigDict(
        env_prefix="STEPAGENT_",
        env_file=".env",
        env_file_encoding="utf-8",
        extra="ignore",
        frozen=True,
    )

    data_dir: Path = Field(
        default=Path("var"),
        description="Run directories, certificates and generated credentials live here.",
    )
    config_dir: Path = Field(default_factory=repo_config_dir)
    log_format: Literal["console", "json"] = "console"
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    opcua_password: SecretStr | None = Field(
        default=None, description="Password of the plan's OPC UA user (the agent's login)."
    )
    database_url: SecretStr | None = Field(
        default=None,
        description=(
            "The service's database (SQLAlchemy URL, e.g. postgresql+psycopg://host/db); "
            "unset: an SQLite file in DATA_DIR/service."
        ),
    )
    instance: str = Field(
        default_factory=socket.gethostname,
        description="This service instance's name (a unit, a site): its runs and leases.",
    )
    dcs_endpoint: str | None = Field(
        default=None,
        description=(
            "The one DCS endpoint this service instance tests; unset: the simulated fired "
            "heater, served in-process on loopback."
        ),
    )
    service_host: str = Field(default="127.0.0.1", description="Where `stepagent serve` listens.")
    service_port: int = Field(default=8080, ge=0, le=65535)
    service_hosts: tuple[str, ...] = Field(
        default=(),
        description=(
            "Host names the API answers to besides the bound address and localhost, as a "
            'JSON list (["stepagent.unit-a.example"]); any other Host header is refused.'
        ),
    )
    service_max_body_bytes: int = Field(
        default=1024 * 1024,
        ge=1024,
        description="Largest request body the API reads, bytes (413 beyond it).",
    )
    service_max_connections: int = Field(
        default=100,
        ge=1,
        description="Requests in progress at once beyond which the API answers 503 (a STOP "
        "has 16 places of its own beyond it); four times as many connections stay open, the "
        "idlest closed for a new one.",
    )
    service_request_timeout_s: float = Field(
        default=10.0,
        gt=0.0,
        description=(
            "Longest a client may take to send a request's head, and again its body, s "
            "(a half-sent request is closed, or answered 408)."
        ),
    )
    tls_cert: Path | None = Field(
        default=None, description="The API's TLS certificate (PEM), with TLS_KEY: HTTPS."
    )
    tls_key: Path | None = Field(default=None, description="The API's TLS private key (PEM).")
    token_ttl_s: float = Field(default=8 * 3600.0, gt=0.0, description="Bearer token lifetime, s.")
    standing_max_days: float = Field(
        default=31.0,
        gt=0.0,
        le=3660.0,
        description="The longest a standing approval may last (and may begin ahead), days.",
    )
    standing_max_runs: int = Field(
        default=100, ge=1, le=10_000, description="The most runs a standing approval may cover."
    )
    monitor_every_s: float = Field(
        default=3600.0,
        ge=0.0,
        le=7 * 86_400.0,
        description="Model-quality monitoring: each approved model judged on the last window "
        "of routine history this often, s (the window as long); 0: not scheduled.",
    )
    monitor_windows: int = Field(
        default=3,
        ge=1,
        le=1000,
        description="Excited windows in a row that must differ from a model for `drifting` "
        "(and a re-test proposed).",
    )
    signin_max_failures: int = Field(
        default=5, ge=1, description="Failed sign-ins of one user name that lock it out."
    )
    signin_max_failures_per_address: int = Field(
        default=50, ge=1, description="Failed sign-ins from one client address that lock it out."
    )
    signin_window_s: float = Field(
        default=300.0, gt=0.0, le=86400.0, description="How far back failed sign-ins count, s."
    )
    signin_lockout_s: float = Field(
        default=900.0, gt=0.0, le=86400.0, description="How long a sign-in lockout lasts, s."
    )
    signin_workers: int = Field(
        default=2, ge=1, le=16, description="Threads checking passwords (argon2: 64 MiB each)."
    )
    signin_queue: int = Field(
        default=8, ge=0, le=1000, description="Password checks that may wait; more answer 503."
    )
    site_timezone: str = Field(
        default="UTC",
        description=(
            "The site's time zone (IANA, e.g. Europe/Amsterdam): the page shows every "
            "absolute time in it, with its zone."
        ),
    )
    sim_users: dict[str, SecretStr] = Field(
        default_factory=dict,
        description=(
            "Users of the simulated plant's OPC UA server, as a JSON object "
            '{"name": "password"}. When empty, one user is generated on first start.'
        ),
    )

    @field_validator("site_timezone")
    @classmethod
    def _known_zone(cls, value: str) -> str:
        try:
            ZoneInfo(value)
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(
                f"{value!r} is not an IANA time zone (e.g. Europe/Amsterdam)"
            ) from None
        return value


def load_settings() -> Settings:
    """Read the settings, turning a validation failure into one :class:`SettingsError`.

    Returns
    -------
    Settings
        The validated, frozen settings.

    Raises
    ------
    SettingsError
        Naming the first bad variable, its value and why.
    """
    try:
        return Settings()
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        value = first.get("input")
        if "password" in field or field.startswith("sim_users"):
            value = "**********"
        raise SettingsError(
            "environment", f"STEPAGENT_{field.upper()}", value, first["msg"]
        ) from None
