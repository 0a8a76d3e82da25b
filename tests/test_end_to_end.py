"""A complete lockstep landing through every service process, Zenoh and the MAVLink path.

This is what the README's ``padland up --summary out.json`` does; the thresholds are the
issue's acceptance criteria (the paper reached < 3 cm and about 1 degree in simulation).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.attacks import attacked_landing, wrong_role_secure_landing
from tests.conftest import REPO

POSITION_TOL_M = 0.10
HEADING_TOL_DEG = 5.0
WALL_LIMIT_S = 420  # [s] far above the measured time; only to end a hung run


def _up(tmp_path: Path, *args: str, env: dict[str, str] | None = None) -> dict:
    summary = tmp_path / "summary.json"
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", "up", "--summary", str(summary),
         "--log-dir", str(tmp_path / "logs"), *args],
        cwd=REPO, capture_output=True, text=True, timeout=WALL_LIMIT_S,
        env=None if env is None else {**os.environ, **env})
    assert summary.is_file(), f"no summary; output:\n{proc.stdout}\n{proc.stderr}"
    data = json.loads(summary.read_text())
    assert proc.returncode == (0 if data["landed"] else 1), proc.stdout
    return data | {"_stdout": proc.stdout}


def _assert_precise_landing(data: dict) -> None:
    assert data["landed"] is True, data["_stdout"]
    assert data["position_error_m"] < POSITION_TOL_M, data
    assert data["heading_error_deg"] < HEADING_TOL_DEG, data
    assert data["time_to_land_s"] > 0 and data["frames"] > 0
    assert data["latency_ms"]["count"] > 0 and data["latency_ms"]["p50"] > 0
    for name, status in data["services"].items():
        assert status["exit_code"] == 0, (name, status)


@pytest.fixture(scope="module")
def default_landing(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return _up(tmp_path_factory.mktemp("default"), "--seed", "1")


def test_default_landing(default_landing: dict) -> None:
    _assert_precise_landing(default_landing)
    assert default_landing["seed"] == 1 and default_landing["lockstep"] is True
    sim = default_landing["services"]["sim"]
    # Every frame was answered by a setpoint derived from it, none by the timeout.
    assert sim["lockstep_engaged"] == 1 and sim["lockstep_timeouts"] == 0
    # (The first few frames may come before lockstep engages; a dropped frame, 1 % in the
    # default scenario, has no setpoint.)
    assert sim["frames_dropped"] > 0  # the default scenario: realistic, with drops
    assert default_landing["services"]["gateway"]["setpoints_forwarded"] >= (
        sim["frames"] - sim["frames_dropped"] - 5)


# The same landing: where, how and when it touched down. Not `frames`: it counts the ground
# truth until padland up stopped the run after the landed phase, and a loaded run once saw 542
# against 541 (2026-12-21).
SAME_LANDING_KEYS = ("position_error_m", "heading_error_deg", "time_to_land_s",
                     "touchdown_sim_time_s")


def test_same_seed_same_landing(default_landing: dict, tmp_path: Path) -> None:
    """Lockstep makes the landing independent of how fast the machine happens to be."""
    again = _up(tmp_path, "--seed", "1")
    for key in SAME_LANDING_KEYS:
        assert again[key] == default_landing[key], (key, again[key], default_landing[key])


def test_split_deployment_jpeg_frames_through_the_router(tmp_path: Path) -> None:
    """Every service a Zenoh client in its own session (all traffic through the router, as
    across drone and laptop), frames JPEG-compressed: the lockstep landing still succeeds."""
    data = _up(tmp_path, "--seed", "1", env={"PADLAND_SIM_JPEG_QUALITY": "80",
                                             "PADLAND_ZENOH_MODE": "client"})
    _assert_precise_landing(data)
    logs = tmp_path / "logs"
    assert '"jpeg_quality": 80' in (logs / "sim.log").read_text()
    for name in ("detector", "tracker", "controller", "gateway", "sim"):
        assert '"zenoh_mode": "client"' in (logs / f"{name}.log").read_text(), name
    assert data["services"]["detector"]["valid"] > 300 and data["rejects"] == {}


def test_two_vehicles_land_at_once_on_one_zenoh_network(tmp_path: Path) -> None:
    """uav1 and uav2, each with its own sim, pipeline and MAVLink ports, on one router (the
    second run joins the first's): both land on their pads; no service of either refused a
    message, so none got the other vehicle's (the guard refuses a foreign ``header.vehicle``)."""
    from tests.conftest import free_port

    connect = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "services.cli", "up", "--seed", "1"]
    first = subprocess.Popen(
        [*cmd, "--summary", str(tmp_path / "uav1.json"), "--log-dir", str(tmp_path / "uav1")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PADLAND_ZENOH_CONNECT": connect})
    second = None
    try:
        assert first.stdout is not None
        for line in first.stdout:  # the first run's own progress: its router is up
            if "router ready" in line:
                break
        assert first.poll() is None  # both fly at once
        second = subprocess.run(
            [*cmd, "--join", "--summary", str(tmp_path / "uav2.json"), "--log-dir",
             str(tmp_path / "uav2")], cwd=REPO, capture_output=True, text=True,
            timeout=WALL_LIMIT_S,
            env={**os.environ, "PADLAND_ZENOH_CONNECT": connect, "PADLAND_VEHICLE": "uav2"})
        first.communicate(timeout=WALL_LIMIT_S)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 0, second.stdout + second.stderr
    assert first.returncode == 0
    for vehicle in ("uav1", "uav2"):
        data = json.loads((tmp_path / f"{vehicle}.json").read_text()) | {"_stdout": ""}
        _assert_precise_landing(data)
        assert data["rejects"] == {}, (vehicle, data["rejects"])
        assert f'"vehicle": "{vehicle}"' in (tmp_path / vehicle / "detector.log").read_text()
    assert not (tmp_path / "uav2" / "router.log").exists()  # it joined, it ran none


def test_realtime_landing(tmp_path: Path) -> None:
    data = _up(tmp_path, "--seed", "3", "--realtime")
    _assert_precise_landing(data)
    assert data["lockstep"] is False
    # Real time: the sim never waits for the pipeline (a detector slower than the camera drops
    # frames through newest-only delivery rather than falling behind).
    assert data["services"]["sim"]["lockstep_engaged"] == 0


def test_unreadable_pad_is_a_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.png"
    proc = subprocess.run([sys.executable, "-m", "services.cli", "up", "--pad", str(missing)],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert str(missing) in proc.stderr


@pytest.mark.timeout(WALL_LIMIT_S + 120)  # a whole landing under attack; slow when loaded
def test_attacks_leave_the_landing_identical(default_landing: dict, tmp_path: Path) -> None:
    """The issue's attacks by a stranger on the unsecured bus (tests/attacks.py), all at once."""
    data, sent = attacked_landing(tmp_path, seed=1)
    _assert_precise_landing(data)
    for key in SAME_LANDING_KEYS:
        assert data[key] == default_landing[key], (key, data[key], default_landing[key])
    assert sent["setpoint"] >= 100 and sent["replay"] > 0, sent
    rejects = data["rejects"]

    def counted(service: str, key: str, reason: str) -> int:
        return rejects.get(f"{service} {key}:{reason}", 0)

    # Each attack was seen and refused by the service it targeted, and counted.
    assert counted("gateway", "controller/setpoint", "foreign_session") >= 100, rejects
    assert counted("gateway", "controller/setpoint", "replay") > 0, rejects
    assert counted("gateway", "controller/setpoint", "time_jump") > 0, rejects
    assert counted("gateway", "controller/setpoint", "seq_jump") > 0, rejects
    assert counted("controller", "gateway/telemetry", "foreign_session") > 0, rejects
    assert counted("detector", "camera/frame", "malformed") > 0, rejects
    assert counted("detector", "camera/frame", "invalid") > 0, rejects
    assert counted("detector", "camera/frame", "replay") > 0, rejects
    assert counted("tracker", "detector/observation", "replay") > 0, rejects
    # padland up's own statistics refused the spoofed truth and landed phase and the replays.
    assert counted("padland-up", "sim/ground_truth", "foreign_session") > 0, rejects
    assert counted("padland-up", "gateway/telemetry", "foreign_session") > 0, rejects
    assert counted("padland-up", "gateway/sent", "replay") > 0, rejects
    for service in ("detector", "tracker", "controller", "gateway"):
        assert counted(service, "sim/clock", "foreign_session") > 0, (service, rejects)
        assert counted(service, "sim/clock", "malformed") + counted(
            service, "sim/clock", "invalid") > 0, (service, rejects)


@pytest.mark.timeout(WALL_LIMIT_S + 120)
def test_secure_landing_ignores_an_authenticated_client_of_the_wrong_role(
        default_landing: dict, tmp_path: Path) -> None:
    """--secure: the tracker's own certificate publishing setpoints, clocks, telemetry and
    ground truth changes nothing; the router drops it, so no service even receives it."""
    data, sent = wrong_role_secure_landing(tmp_path, seed=1)
    _assert_precise_landing(data)
    # Over TLS the services start later, so the arming moment before lockstep engages (real
    # time) can move by a frame: measured 0.001 deg apart, the same position and time to land.
    for key, tol in (("position_error_m", 0.002), ("heading_error_deg", 0.01),
                     ("time_to_land_s", 0.1)):
        assert abs(data[key] - default_landing[key]) <= tol, (key, data[key],
                                                               default_landing[key])
    # `frames` counts the ground truth padland up saw between its session joining and its
    # stopping the run after the landed phase; over TLS both moved by a frame (measured 420
    # frames to 21.0 s against 422 to 21.05 s). The landing itself is the same.
    assert abs(data["frames"] - default_landing["frames"]) <= 5, data["frames"]
    assert sent["setpoint"] >= 50 and sent["land"] == 1, sent
    assert "secure: mutual TLS" in data["_stdout"]
    # Never delivered: not even counted as a reject by the services that read those keys.
    assert not any(k.split(" ", 1)[1].split(":")[0] in (
        "controller/setpoint", "sim/clock", "gateway/telemetry") for k in data["rejects"]), \
        data["rejects"]
    assert not (tmp_path / "logs" / "secure").exists()  # throw-away keys are gone
