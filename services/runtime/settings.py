"""Typed configuration: defaults in code, then a YAML file, then ``PADLAND_*`` environment.

Every service has one settings class derived from :class:`ServiceSettings` with its own env
prefix (``PADLAND_TRACKER_`` ...). A YAML file named by ``PADLAND_CONFIG`` (or ``--config``) may
hold one section per service (``tracker:``) and a ``bus:`` section for :class:`BusSettings`.
Precedence: explicit arguments > environment > YAML > defaults.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import yaml
from pydantic import Field, ValidationError, field_validator
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

CONFIG_ENV = "PADLAND_CONFIG"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def split_endpoints(value: Any) -> Any:
    """Accept endpoints as a list, a JSON list or a comma-separated string (for env vars)."""
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return yaml.safe_load(text)  # a JSON list is valid YAML
        return [v.strip() for v in text.split(",") if v.strip()]
    return value


# Zenoh link protocols; those with a network address need <host>:<port> after the slash.
_ADDRESS_PROTOCOLS = {"tcp", "udp", "tls", "quic", "ws"}
_OTHER_PROTOCOLS = {"unixsock-stream", "unixpipe", "serial", "vsock"}
_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(\d{1,5})(#.*)?$")


def check_endpoint(endpoint: str) -> str:
    """Return a Zenoh endpoint (``tcp/127.0.0.1:7447``) unchanged if it is well formed.

    Raises:
        ValueError: unknown protocol, or a missing or out-of-range host:port.
    """
    protocol, _, address = endpoint.partition("/")
    if not address:
        raise ValueError(f"endpoint {endpoint!r} needs a protocol, e.g. tcp/127.0.0.1:7447")
    if protocol in _OTHER_PROTOCOLS:
        return endpoint
    if protocol not in _ADDRESS_PROTOCOLS:
        raise ValueError(f"endpoint {endpoint!r}: unknown protocol {protocol!r} (one of "
                         f"{', '.join(sorted(_ADDRESS_PROTOCOLS | _OTHER_PROTOCOLS))})")
    m = _HOST_PORT.match(address)
    if m is None or not 1 <= int(m.group(2)) <= 65535:
        raise ValueError(f"endpoint {endpoint!r}: expected {protocol}/<host>:<port> with a port "
                         "in 1-65535")
    return endpoint


class ConfigFileError(ValueError):
    """The YAML configuration file is missing or malformed."""


def describe_invalid(name: str, exc: ValidationError) -> str:
    """One line naming each bad setting, its problem and the value given."""
    parts = []
    for err in exc.errors(include_url=False):
        where = ".".join(str(p) for p in err["loc"]) or "<settings>"
        parts.append(f"{where}: {err['msg']} (got {err.get('input')!r})")
    return f"invalid {name}: " + "; ".join(parts)


def _yaml_section(section: str) -> dict[str, Any]:
    path = os.environ.get(CONFIG_ENV)
    if not path:
        return {}
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except OSError as exc:
        raise ConfigFileError(f"{CONFIG_ENV}={path}: cannot read ({exc})") from exc
    except yaml.YAMLError as exc:
        raise ConfigFileError(f"{CONFIG_ENV}={path}: not valid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigFileError(f"{CONFIG_ENV}={path}: expected a mapping of sections")
    value = data.get(section, {})
    if not isinstance(value, dict):
        raise ConfigFileError(f"{CONFIG_ENV}={path}: section '{section}' must be a mapping")
    return value


class _YamlSection(PydanticBaseSettingsSource):
    def __init__(self, settings_cls: type[BaseSettings], section: str) -> None:
        super().__init__(settings_cls)
        self._data = _yaml_section(section)

    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:
        return self._data.get(field_name), field_name, False

    def __call__(self) -> dict[str, Any]:
        return dict(self._data)


class ServiceSettings(BaseSettings):
    """Base of every settings class; subclasses set ``section`` and an env prefix."""

    # "none" in the environment is None, so an optional setting (a pad size) can be unset there.
    model_config = SettingsConfigDict(extra="forbid", env_nested_delimiter="__",
                                      env_parse_none_str="none")
    section: ClassVar[str] = ""

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Precedence: explicit arguments, then environment, then the YAML section."""
        return init_settings, env_settings, _YamlSection(settings_cls, cls.section)


class BusSettings(ServiceSettings):
    """How a service joins the bus (env ``PADLAND_VEHICLE``, ``PADLAND_ZENOH_CONNECT`` ...).

    By default a service is a Zenoh peer that connects to ``tcp/127.0.0.1:7447`` (where the
    ``router`` service listens) with multicast scouting off, so nothing depends on the network.
    A Zenoh JSON5 config file (``zenoh_config_file``) replaces all of that for deployments
    (TLS, routers, access control).
    """

    model_config = SettingsConfigDict(env_prefix="PADLAND_", extra="ignore")
    section: ClassVar[str] = "bus"

    vehicle: str = Field(default="uav1", pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    zenoh_config_file: Path | None = None
    zenoh_mode: Literal["peer", "client", "router"] = "peer"
    zenoh_connect: Annotated[list[str], NoDecode] = [DEFAULT_ENDPOINT]
    zenoh_listen: Annotated[list[str], NoDecode] = []
    # What a publisher does when Zenoh's send queue is full: "drop" the message after Zenoh's
    # brief wait (flight: a late frame is worth less than a live camera) or "block" until it
    # fits. padland up sets "block" in lockstep: on a loaded machine a dropped frame stalls the
    # sim for its lockstep timeout and changes the run.
    zenoh_congestion_control: Literal["drop", "block"] = "drop"
    clock: Literal["wall", "sim"] = "wall"
    status_period_s: float = Field(default=1.0, gt=0.0)
    # Defence in depth (services/runtime/guard.py): a stamp or sim-clock step further than this
    # from the service's own time is rejected; a key's pinned publisher session may be replaced
    # by another only after this much silence (a restarted publisher).
    max_time_jump_s: float = Field(default=5.0, gt=0.0)
    session_takeover_s: float = Field(default=2.0, ge=0.0)
    # A service that reaches none of its connect endpoints in this time exits with status 2.
    connect_timeout_s: float = Field(default=10.0, gt=0.0)
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    # How often the launcher has restarted this service (PADLAND_RESTARTS; 0: first start).
    restarts: int = Field(default=0, ge=0)

    _split = field_validator("zenoh_connect", "zenoh_listen", mode="before")(split_endpoints)

    @field_validator("zenoh_connect", "zenoh_listen")
    @classmethod
    def _endpoints_are_well_formed(cls, value: list[str]) -> list[str]:
        for endpoint in value:
            check_endpoint(endpoint)
        return value

    @field_validator("zenoh_config_file")
    @classmethod
    def _config_file_exists(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"Zenoh config file {str(value)!r} not found")
        return value
