"""Check every service's settings before ``padland up`` starts anything.

A bad value (``PADLAND_CONTROLLER_PRESET=foo``, a missing ``PADLAND_CONFIG`` file) then ends
``padland up`` at once with one line and exit status 2, instead of a service dying at start-up.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import os
from collections.abc import Iterator, Mapping

from pydantic import ValidationError

from services.launcher.compose import ServiceSpec
from services.runtime.settings import (
    BusSettings,
    ConfigFileError,
    ServiceSettings,
    describe_invalid,
)


class PreflightError(ValueError):
    """A service's configuration is invalid; the message is one line naming the service."""


@contextlib.contextmanager
def _environment(env: Mapping[str, str]) -> Iterator[None]:
    saved = dict(os.environ)
    os.environ.clear()
    os.environ.update(env)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


def settings_class(service: str) -> type[ServiceSettings] | None:
    """The settings class defined in ``services/<service>/settings.py`` (None if none)."""
    try:
        module = importlib.import_module(f"services.{service}.settings")
    except ModuleNotFoundError:
        return None
    for _, obj in inspect.getmembers(module, inspect.isclass):
        if (issubclass(obj, ServiceSettings) and obj is not ServiceSettings
                and obj.__module__ == module.__name__):
            return obj
    return None


def check_settings(specs: Mapping[str, ServiceSpec], env_of: Mapping[str, Mapping[str, str]]
                   ) -> None:
    """Build each ``padland run X`` service's settings (and bus settings) in its environment.

    Args:
        specs: the services that will run.
        env_of: the complete environment each one will get, by name.

    Raises:
        PreflightError: for the first service whose settings do not validate.
    """
    for name, spec in specs.items():
        command = spec.command
        if command[:2] != ["padland", "run"] or len(command) < 3:
            continue
        cls = settings_class(command[2])
        for settings_cls in (cls, BusSettings):
            if settings_cls is None:
                continue
            with _environment(env_of[name]):
                try:
                    settings_cls()
                except ValidationError as exc:
                    raise PreflightError(
                        f"{name}: {describe_invalid(settings_cls.__name__, exc)}") from None
                except ConfigFileError as exc:
                    raise PreflightError(f"{name}: configuration error: {exc}") from None
