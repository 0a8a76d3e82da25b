"""Typed configuration: defaults in code, then a YAML file, then ``PADLAND_*`` environment.

Every service has one settings class derived from :class:`ServiceSettings` with its own env
prefix (``PADLAND_TRACKER_`` ...). A YAML file named by ``PADLAND_CONFIG`` (or ``--config``) may
hold one section per service (``tracker:``) and a ``bus:`` section for :class:`BusSettings`.
Precedence: explicit arguments > environment > YAML > defaults.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import yaml
from pydantic import Field, field_validator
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


class ConfigFileError(ValueError):
    """The YAML configuration file is missing or malformed."""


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

    model_config = SettingsConfigDict(extra="forbid", env_nested_delimiter="__")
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
    clock: Literal["wall", "sim"] = "wall"
    status_period_s: float = Field(default=1.0, gt=0.0)
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"

    _split = field_validator("zenoh_connect", "zenoh_listen", mode="before")(split_endpoints)

    @field_validator("zenoh_connect", "zenoh_listen")
    @classmethod
    def _endpoints_have_protocol(cls, value: list[str]) -> list[str]:
        for endpoint in value:
            if "/" not in endpoint:
                raise ValueError(f"endpoint {endpoint!r} needs a protocol, e.g. tcp/127.0.0.1:7447")
        return value
