"""docker-compose.yml is the one declaration of what runs; the local launcher must agree with it."""

from __future__ import annotations

import importlib
import re
import tomllib

import pytest
import yaml

from services.cli import SERVICES, build_parser
from services.launcher.compose import (
    ComposeError,
    active,
    interpolate,
    load_compose,
    parse_compose,
    start_order,
    start_waves,
)
from services.launcher.up import local_command
from tests.conftest import REPO

COMPOSE = REPO / "docker-compose.yml"


def _raw() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_compose_parses_and_declares_one_image_from_the_dockerfile() -> None:
    doc = _raw()
    assert set(doc["services"]) >= {"router", "detector", "tracker", "controller", "gateway",
                                    "sim", "camera"}
    images = {svc["image"] for svc in doc["services"].values()}
    assert images == {"padland:latest"}
    assert {svc["build"] for svc in doc["services"].values()} == {"."}
    dockerfile = (REPO / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11", dockerfile, re.M)
    assert "pip install" in dockerfile and "COPY services" in dockerfile


def test_every_command_is_a_real_entry_point() -> None:
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["padland"] == "services.cli:main"
    run_choices = None
    for action in build_parser()._subparsers._group_actions[0].choices["run"]._actions:
        if action.dest == "service":
            run_choices = set(action.choices)
    assert run_choices == set(SERVICES)
    for name, spec in load_compose(COMPOSE, {}).items():
        assert spec.command[:2] == ["padland", "run"], name
        service = spec.command[2]
        assert service in SERVICES, f"{name}: unknown service {service}"
        module = importlib.import_module(f"services.{service}.__main__")
        assert callable(module.main), f"services.{service}.__main__ has no main()"


def test_simulation_replaces_camera_and_px4() -> None:
    specs = load_compose(COMPOSE, {})
    sim_set = active(specs, set())
    assert "camera" not in sim_set and "sim" in sim_set
    assert "camera" in active(specs, {"flight"})
    order = start_order(sim_set)
    assert order[0] == "router" and order[-1] == "sim"
    waves = start_waves(sim_set, order)
    assert waves[0] == ["router"] and waves[-1] == ["sim"]
    assert sorted(waves[1]) == ["controller", "detector", "gateway", "tracker"]
    for name in order:
        for dep in sim_set[name].depends_on:
            assert order.index(dep) < order.index(name)


def test_launcher_runs_the_declared_commands_with_the_declared_environment() -> None:
    variables = {"PADLAND_ZENOH_CONNECT": "tcp/127.0.0.1:1234",
                 "PADLAND_GATEWAY_MAVLINK_CONNECTION": "udpin:127.0.0.1:9"}
    specs = load_compose(COMPOSE, variables)
    raw = _raw()["services"]
    for name, spec in specs.items():
        assert set(spec.environment) == set(raw[name].get("environment", {})), name
        assert spec.environment["PADLAND_ZENOH_CONNECT"] == "tcp/127.0.0.1:1234"
        cmd = local_command(spec.command)
        assert cmd[1:] == ["-m", "services.cli", *spec.command[1:]]
    assert specs["gateway"].environment["PADLAND_GATEWAY_MAVLINK_CONNECTION"] == "udpin:127.0.0.1:9"
    # Defaults apply when the variable is not set: the file's own values.
    defaults = load_compose(COMPOSE, {})
    assert defaults["router"].environment["PADLAND_ROUTER_LISTEN"] == "tcp/127.0.0.1:7447"
    assert defaults["detector"].environment["PADLAND_CLOCK"] == "sim"
    assert defaults["camera"].environment["PADLAND_CLOCK"] == "wall"


def test_service_environment_names_real_settings() -> None:
    """Every variable the file sets is read by some settings class (or, named, by glibc)."""
    from services.camera.settings import CameraSettings
    from services.controller.settings import ControllerSettings
    from services.detector.settings import DetectorSettings
    from services.gateway.settings import GatewaySettings
    from services.router.settings import RouterSettings
    from services.runtime.settings import BusSettings
    from services.sim.settings import SimSettings
    from services.tracker.settings import TrackerSettings

    known = set()
    for cls in (CameraSettings, ControllerSettings, DetectorSettings, GatewaySettings,
                RouterSettings, BusSettings, SimSettings, TrackerSettings):
        prefix = cls.model_config["env_prefix"]
        known |= {(prefix + f).upper() for f in cls.model_fields}
    runtime = {"MALLOC_ARENA_MAX"}  # read by glibc, not by a settings class
    for name, spec in load_compose(COMPOSE, {}).items():
        for var in spec.environment:
            assert var in known | runtime, f"{name}: {var} is read by no settings class"


def test_interpolation_rules() -> None:
    assert interpolate("${A:-x}", {}) == "x"
    assert interpolate("${A:-x}", {"A": ""}) == "x"
    assert interpolate("${A-x}", {"A": ""}) == ""
    assert interpolate("${A}/$${B}", {"A": "1"}) == "1/${B}"
    with pytest.raises(ComposeError, match="A is not set"):
        interpolate("${A}", {})


def test_bad_compose_files_are_clear_errors() -> None:
    with pytest.raises(ComposeError, match="needs a command"):
        parse_compose("services: {a: {image: x}}", {})
    with pytest.raises(ComposeError, match="unknown service"):
        parse_compose("services: {a: {command: [x], depends_on: [b]}}", {})
    with pytest.raises(ComposeError, match="cycle"):
        parse_compose("services: {a: {command: [x], depends_on: [b]}, "
                      "b: {command: [y], depends_on: [a]}}", {})
    with pytest.raises(ComposeError, match="not valid YAML"):
        parse_compose("services: [", {})
