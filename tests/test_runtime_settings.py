"""Configuration: defaults < YAML file < environment; bad values are clear errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import zenoh
from pydantic import ValidationError

from services.detector.settings import DetectorSettings
from services.runtime import BusSettings, zenoh_config
from services.runtime.settings import CONFIG_ENV, ConfigFileError
from services.tracker.settings import TrackerSettings
from tests.conftest import REPO, Router, wait_alive


def test_precedence_defaults_yaml_env(tmp_path, monkeypatch) -> None:
    cfg = tmp_path / "padland.yaml"
    cfg.write_text("bus:\n  vehicle: fromyaml\n  clock: sim\n"
                   "tracker:\n  lost_after_s: 2.5\n  tracking_max_age_s: 0.5\n")
    monkeypatch.setenv(CONFIG_ENV, str(cfg))
    monkeypatch.setenv("PADLAND_VEHICLE", "fromenv")
    bus = BusSettings()
    assert bus.vehicle == "fromenv"  # env beats YAML
    assert bus.clock == "sim"  # YAML beats the default
    assert bus.zenoh_connect == ["tcp/127.0.0.1:7447"]  # default
    tracker = TrackerSettings()
    assert (tracker.lost_after_s, tracker.tracking_max_age_s) == (2.5, 0.5)
    monkeypatch.setenv("PADLAND_TRACKER_R_STD", "[1, 2, 3, 4, 5]")
    assert TrackerSettings().r_std == [1, 2, 3, 4, 5]


def test_endpoint_lists_from_env(monkeypatch) -> None:
    monkeypatch.setenv("PADLAND_ZENOH_CONNECT", "tcp/127.0.0.1:1, tcp/127.0.0.1:2")
    assert BusSettings().zenoh_connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    monkeypatch.setenv("PADLAND_ZENOH_CONNECT", "127.0.0.1:7447")
    with pytest.raises(ValidationError, match="needs a protocol"):
        BusSettings()


def test_none_in_the_environment_unsets_an_optional_setting_only(monkeypatch) -> None:
    assert DetectorSettings().pad_size_m == 1.0
    monkeypatch.setenv("PADLAND_DETECTOR_PAD_SIZE_M", "none")
    assert DetectorSettings().pad_size_m is None  # the detector then bounds no pad size
    monkeypatch.setenv("PADLAND_DETECTOR_METHOD", "none")  # not optional: an error, not None
    with pytest.raises(ValidationError, match="method"):
        DetectorSettings()


def test_bad_yaml_and_unknown_keys_are_errors(tmp_path, monkeypatch) -> None:
    cfg = tmp_path / "bad.yaml"
    monkeypatch.setenv(CONFIG_ENV, str(cfg))
    cfg.write_text("tracker: [1, 2")
    with pytest.raises(ConfigFileError, match="not valid YAML"):
        TrackerSettings()
    cfg.write_text("tracker:\n  lost_after: 2.0\n")  # a typo must not pass silently
    with pytest.raises(ValidationError, match="lost_after"):
        TrackerSettings()
    monkeypatch.setenv(CONFIG_ENV, str(tmp_path / "missing.yaml"))
    with pytest.raises(ConfigFileError, match="missing.yaml"):
        TrackerSettings()


def test_service_exits_2_naming_the_bad_value(tmp_path, router: Router) -> None:
    proc = subprocess.run([sys.executable, "-m", "services.tracker"], cwd=REPO,
                          env=router.env(PADLAND_TRACKER_LOST_AFTER_S="soon"),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "lost_after_s" in proc.stderr and "'soon'" in proc.stderr
    cfg = tmp_path / "t.yaml"
    cfg.write_text("tracker:\n  q_accel: [1, 2]\n")
    proc = subprocess.run([sys.executable, "-m", "services.tracker", "--config", str(cfg)],
                          cwd=REPO, env=router.env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "q_accel" in proc.stderr


def test_zenoh_config_file_replaces_the_built_in_config(tmp_path, router: Router,
                                                       peer: zenoh.Session) -> None:
    conf_file = tmp_path / "zenoh.json5"
    conf_file.write_text(json.dumps({"mode": "client",
                                     "connect": {"endpoints": [router.endpoint]},
                                     "scouting": {"multicast": {"enabled": False}}}))
    settings = BusSettings(vehicle=router.vehicle, zenoh_config_file=conf_file,
                           zenoh_connect=["tcp/127.0.0.1:1"])  # ignored: the file wins
    with zenoh.open(zenoh_config(settings)) as session:
        token = session.liveliness().declare_token(f"padland/{router.vehicle}/probe/alive")
        try:
            wait_alive(peer, router.vehicle, "probe", timeout_s=10)
        finally:
            token.undeclare()


def test_the_px4_sih_controller_defaults_are_controller_settings(monkeypatch) -> None:
    """Every key ``padland up --autopilot px4-sih`` sets names a controller setting, and takes."""
    from services.controller.landing import Touchdown
    from services.controller.settings import ControllerSettings
    from services.launcher.up import PX4_SIH_CONTROLLER_DEFAULTS

    for key, value in PX4_SIH_CONTROLLER_DEFAULTS.items():
        monkeypatch.setenv(key, value)
    cfg = ControllerSettings().landing_config()
    assert cfg.velocity_observer is True and cfg.velocity_observer_tau_s == 0.1
    assert cfg.touchdown is Touchdown.OFFBOARD and cfg.touchdown_descent_mps == 1.0
    assert cfg.land_when_overfilled is False


def test_px4_sih_is_started_with_its_ekf_parameters_unless_the_user_set_them(
        tmp_path, monkeypatch) -> None:
    """The PX4 launcher gets PX4_SIH_PARAM_DEFAULTS; a PX4_PARAM_ of the user's own wins."""
    from services.launcher.up import PX4_SIH_PARAM_DEFAULTS, UpOptions, start_px4

    seen = tmp_path / "env.txt"
    launcher = tmp_path / "px4-launcher"  # answers start N like ../shared/px4-sitl/px4-sih
    launcher.write_text(f"#!/bin/sh\nenv > {seen}\necho started $1 $2\n")
    launcher.chmod(0o755)
    for key in PX4_SIH_PARAM_DEFAULTS:  # a value of the caller's own would win
        monkeypatch.delenv(key, raising=False)
    assert set(PX4_SIH_PARAM_DEFAULTS) == {
        "PX4_PARAM_EKF2_ACC_NOISE", "PX4_PARAM_EKF2_GYR_NOISE", "PX4_PARAM_IMU_GYRO_RATEMAX",
        "PX4_PARAM_IMU_INTEG_RATE"}
    opts = UpOptions(compose_file=tmp_path / "unused.yml", px4_launcher=launcher)
    start_px4(opts, 3, out=lambda s: None)
    env = dict(line.split("=", 1) for line in seen.read_text().splitlines() if "=" in line)
    assert (env["PX4_PARAM_EKF2_ACC_NOISE"], env["PX4_PARAM_EKF2_GYR_NOISE"]) == ("1.0", "0.1")
    assert (env["PX4_PARAM_IMU_GYRO_RATEMAX"], env["PX4_PARAM_IMU_INTEG_RATE"]) == ("1000", "1000")
    assert env["PX4_CLEAN"] == "1"
    monkeypatch.setenv("PX4_PARAM_EKF2_ACC_NOISE", "0.35")  # PX4's own default, by choice
    start_px4(opts, 3, out=lambda s: None)
    env = dict(line.split("=", 1) for line in seen.read_text().splitlines() if "=" in line)
    assert (env["PX4_PARAM_EKF2_ACC_NOISE"], env["PX4_PARAM_EKF2_GYR_NOISE"]) == ("0.35", "0.1")


def test_unknown_env_names_settings_that_no_field_takes() -> None:
    """A retired or misspelt variable under a service's prefix is named, not silently dropped
    (the bench once set PADLAND_SIM_CAMERA_RATE_HZ after the rate had moved into the scenario)."""
    from services.runtime.service import unknown_env
    from services.sim.settings import SimSettings

    env = {"PADLAND_SIM_CAMERA_RATE_HZ": "30", "PADLAND_SIM_SEED": "3",
           "PADLAND_SIM_SCENARIO_OVERRIDES": "{}", "PADLAND_DETECTOR_BACKEND": "auto",
           "PADLAND_SIM_SEEED": "3", "HOME": "/root"}
    assert unknown_env(SimSettings, env) == ["PADLAND_SIM_CAMERA_RATE_HZ", "PADLAND_SIM_SEEED"]


def test_padland_up_sets_the_camera_of_the_scenario_the_sim_flies(tmp_path, monkeypatch) -> None:
    """The scenario may come as an option, or in ``extra_env`` (``padland eval landing
    --through-services`` passes it so): either way the controller de-rotates for a body-fixed
    camera, and a setting the caller gave in ``extra_env`` is kept."""
    from services.launcher.up import UpOptions, scenario_camera_env

    for name in ("PADLAND_SIM_SCENARIO", "PADLAND_CONTROLLER_TILT_COMPENSATION",
                 "PADLAND_GATEWAY_TILT_COMPENSATION"):
        monkeypatch.delenv(name, raising=False)
    compose = tmp_path / "unused.yml"
    # The scenarios' cameras, as scenario.py defines them: ideal's stays level, default's (the
    # sim's default) is fixed to the body.
    level = scenario_camera_env(UpOptions(compose_file=compose, scenario="ideal"))
    assert level["PADLAND_CONTROLLER_TILT_COMPENSATION"] == "false"
    for opts in (UpOptions(compose_file=compose),
                 UpOptions(compose_file=compose, scenario="default"),
                 UpOptions(compose_file=compose, extra_env={"PADLAND_SIM_SCENARIO": "default"})):
        env = scenario_camera_env(opts)
        assert env["PADLAND_CONTROLLER_TILT_COMPENSATION"] == "true"
        assert env["PADLAND_GATEWAY_TILT_COMPENSATION"] == "true"
    mine = UpOptions(compose_file=compose, extra_env={
        "PADLAND_SIM_SCENARIO": "default", "PADLAND_CONTROLLER_TILT_COMPENSATION": "false"})
    assert "PADLAND_CONTROLLER_TILT_COMPENSATION" not in scenario_camera_env(mine)


def test_padland_up_tells_the_detector_and_controller_the_pad_size_the_sim_flies(
        tmp_path, monkeypatch) -> None:
    """The pad's side from the scenario with its overrides, as padland up gives the sim them;
    a setting the caller gave is kept."""
    from services.launcher.up import UpOptions, scenario_camera_env

    for name in ("PADLAND_SIM_SCENARIO", "PADLAND_SIM_SCENARIO_OVERRIDES",
                 "PADLAND_DETECTOR_PAD_SIZE_M", "PADLAND_CONTROLLER_PAD_SIZE_M"):
        monkeypatch.delenv(name, raising=False)
    compose = tmp_path / "unused.yml"
    env = scenario_camera_env(UpOptions(compose_file=compose, scenario="default"))
    assert (env["PADLAND_DETECTOR_PAD_SIZE_M"], env["PADLAND_CONTROLLER_PAD_SIZE_M"]) == \
        ("1.0", "1.0")  # scenario.py's pad
    small = UpOptions(compose_file=compose, scenario="default",
                      extra_env={"PADLAND_SIM_SCENARIO_OVERRIDES": '{"pad.size_m": 0.4}'})
    env = scenario_camera_env(small)
    assert (env["PADLAND_DETECTOR_PAD_SIZE_M"], env["PADLAND_CONTROLLER_PAD_SIZE_M"]) == \
        ("0.4", "0.4")
    monkeypatch.setenv("PADLAND_SIM_SCENARIO_OVERRIDES", '{"pad.size_m": 2.5}')
    assert scenario_camera_env(UpOptions(compose_file=compose))[
        "PADLAND_DETECTOR_PAD_SIZE_M"] == "2.5"
    monkeypatch.setenv("PADLAND_DETECTOR_PAD_SIZE_M", "3")
    assert "PADLAND_DETECTOR_PAD_SIZE_M" not in scenario_camera_env(UpOptions(
        compose_file=compose))
