"""Reading docker-compose.yml: the one declaration of which services run, how and in what order.

Pure: parses text and mappings, no processes. Supports what padland's file uses: ``command``
(list or string), ``environment`` (mapping or list of ``K=V``), ``depends_on`` (list or mapping),
``profiles``, ``restart`` (``no``, ``always``, ``unless-stopped``, ``on-failure[:N]``), YAML
anchors/merge keys, and ``${VAR}``, ``${VAR:-default}``, ``${VAR-default}``
interpolation.
"""

from __future__ import annotations

import re
import shlex
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import yaml

_VAR = re.compile(r"\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?-)(?P<default>[^}]*))?\}"
                  r"|\$\$")


class ComposeError(ValueError):
    """docker-compose.yml does not say what padland needs; the message says what and where."""


@dataclass(frozen=True)
class ServiceSpec:
    """One service as declared: its command, environment, dependencies and profiles."""

    name: str
    command: list[str]
    environment: dict[str, str] = field(default_factory=dict)
    depends_on: list[str] = field(default_factory=list)
    profiles: list[str] = field(default_factory=list)
    restart: RestartPolicy = field(default_factory=lambda: RestartPolicy("no"))


@dataclass(frozen=True)
class RestartPolicy:
    """Compose's ``restart:``: when a stopped service is started again, and how often at most.

    ``max_restarts`` is compose's ``on-failure:N`` (None: the launcher's budget applies).
    """

    condition: str  # "no", "always", "unless-stopped" or "on-failure"
    max_restarts: int | None = None

    def restarts_after(self, exit_code: int | None) -> bool:
        """Whether a service that ended with ``exit_code`` (None: killed as hung) restarts."""
        if self.condition in ("always", "unless-stopped"):
            return True
        return self.condition == "on-failure" and exit_code != 0


def parse_restart(value: object, where: str) -> RestartPolicy:
    """Parse a ``restart:`` value.

    Raises:
        ComposeError: for anything but ``no``, ``always``, ``unless-stopped``,
            ``on-failure`` or ``on-failure:N`` with N >= 0.
    """
    text = "no" if value is False or value is None else str(value).strip().strip('"')
    condition, _, count = text.partition(":")
    if condition in ("no", "always", "unless-stopped") and not count:
        return RestartPolicy(condition)
    if condition == "on-failure" and (not count or count.isdigit()):
        return RestartPolicy(condition, int(count) if count else None)
    raise ComposeError(f"{where}: restart {text!r}: expected no, always, unless-stopped, "
                       "on-failure or on-failure:N")


def interpolate(text: str, variables: Mapping[str, str]) -> str:
    """Substitute ``${VAR}``, ``${VAR:-default}`` (unset or empty) and ``${VAR-default}`` (unset).

    Raises:
        ComposeError: for ``${VAR}`` with VAR unset and no default.
    """
    def sub(m: re.Match[str]) -> str:
        if m.group(0) == "$$":
            return "$"
        name, op, default = m.group("name"), m.group("op"), m.group("default") or ""
        value = variables.get(name)
        if op == ":-" and not value:
            return default
        if op == "-" and value is None:
            return default
        if value is None:
            raise ComposeError(f"variable {name} is not set and has no default")
        return value

    return _VAR.sub(sub, text)


def parse_compose(text: str, variables: Mapping[str, str], source: str = "docker-compose.yml"
                  ) -> dict[str, ServiceSpec]:
    """Parse compose text into service specs, interpolating with ``variables``.

    Raises:
        ComposeError: malformed YAML, no services, a service without a command, an unknown
            dependency or a dependency cycle.
    """
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ComposeError(f"{source}: not valid YAML: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("services"), dict):
        raise ComposeError(f"{source}: needs a 'services' mapping")
    specs: dict[str, ServiceSpec] = {}
    for name, body in doc["services"].items():
        if not isinstance(body, dict):
            raise ComposeError(f"{source}: service {name!r} must be a mapping")
        command = body.get("command")
        if isinstance(command, str):
            command = shlex.split(command)
        if not (isinstance(command, list) and command and all(isinstance(c, str) for c in command)):
            raise ComposeError(f"{source}: service {name!r} needs a command (list of strings)")
        env_raw = body.get("environment") or {}
        if isinstance(env_raw, list):
            env_raw = dict(item.split("=", 1) if "=" in item else (item, "") for item in env_raw)
        env = {str(k): interpolate(str(v), variables) for k, v in env_raw.items()}
        deps = body.get("depends_on") or []
        deps = list(deps) if isinstance(deps, (list, dict)) else [deps]
        restart = parse_restart(body.get("restart"), f"{source}: service {name!r}")
        specs[name] = ServiceSpec(name, [interpolate(c, variables) for c in command], env,
                                  [str(d) for d in deps], list(body.get("profiles") or []),
                                  restart)
    for spec in specs.values():
        for dep in spec.depends_on:
            if dep not in specs:
                raise ComposeError(f"{source}: {spec.name} depends on unknown service {dep!r}")
    start_order(specs)  # raises on a cycle
    return specs


def load_compose(path: Path, variables: Mapping[str, str]) -> dict[str, ServiceSpec]:
    """Read and parse a compose file (see :func:`parse_compose`)."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise ComposeError(f"cannot read {path}: {exc}") from exc
    return parse_compose(text, variables, str(path))


def active(specs: Mapping[str, ServiceSpec], profiles: set[str]) -> dict[str, ServiceSpec]:
    """The services compose would start: those without profiles or with an active one."""
    return {n: s for n, s in specs.items() if not s.profiles or profiles & set(s.profiles)}


def start_order(specs: Mapping[str, ServiceSpec]) -> list[str]:
    """Names in an order where each service comes after its (selected) dependencies.

    Raises:
        ComposeError: on a dependency cycle.
    """
    order: list[str] = []
    state: dict[str, str] = {}

    def visit(name: str, path: list[str]) -> None:
        if state.get(name) == "done":
            return
        if state.get(name) == "visiting":
            raise ComposeError(f"dependency cycle: {' -> '.join([*path, name])}")
        state[name] = "visiting"
        for dep in specs[name].depends_on:
            if dep in specs:
                visit(dep, [*path, name])
        state[name] = "done"
        order.append(name)

    for name in specs:
        visit(name, [])
    return order


def start_waves(specs: Mapping[str, ServiceSpec], order: list[str]) -> list[list[str]]:
    """``order`` grouped into waves: each service in the wave after its last dependency's."""
    level: dict[str, int] = {}
    for name in order:
        deps = [d for d in specs[name].depends_on if d in specs]
        level[name] = 1 + max((level[d] for d in deps), default=-1)
    waves: list[list[str]] = [[] for _ in range(max(level.values(), default=-1) + 1)]
    for name in order:
        waves[level[name]].append(name)
    return waves
