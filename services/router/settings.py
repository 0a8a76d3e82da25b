"""Router settings."""

from typing import Annotated, ClassVar

from pydantic import field_validator
from pydantic_settings import NoDecode, SettingsConfigDict

from services.runtime.settings import (
    DEFAULT_ENDPOINT,
    ServiceSettings,
    check_endpoint,
    split_endpoints,
)


class RouterSettings(ServiceSettings):
    """Where the router listens (env ``PADLAND_ROUTER_LISTEN``, comma-separated)."""

    model_config = SettingsConfigDict(env_prefix="PADLAND_ROUTER_", extra="forbid")
    section: ClassVar[str] = "router"

    listen: Annotated[list[str], NoDecode] = [DEFAULT_ENDPOINT]

    _split = field_validator("listen", mode="before")(split_endpoints)

    @field_validator("listen")
    @classmethod
    def _endpoints_are_well_formed(cls, value: list[str]) -> list[str]:
        return [check_endpoint(e) for e in value]
