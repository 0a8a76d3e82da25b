"""A complete lockstep landing through every service process, Zenoh and the MAVLink path.

This is what the README's ``padland up --summary out.json`` does; the thresholds are the
issue's acceptance criteria (the paper reached < 3 cm and about 1 degree in simulation).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from services.sim.padgen import make_pad
from tests.conftest import REPO

POSITION_TOL_M = 0.10
HEADING_TOL_DEG = 5.0
WALL_LIMIT_S = 420  # [s] far above the measured time; only to end a hung run


def _up(tmp_path: Path, *args: str) -> dict:
    summary = tmp_path / "summary.json"
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", "up", "--summary", str(summary),
         "--log-dir", str(tmp_path / "logs"), *args],
        cwd=REPO, capture_output=True, text=True, timeout=WALL_LIMIT_S)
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
    # (The first few frames may come before lockstep engages.)
    assert default_landing["services"]["gateway"]["setpoints_forwarded"] >= sim["frames"] - 5


def test_same_seed_same_landing(default_landing: dict, tmp_path: Path) -> None:
    """Lockstep makes the landing independent of how fast the machine happens to be."""
    again = _up(tmp_path, "--seed", "1")
    for key in ("position_error_m", "heading_error_deg", "time_to_land_s", "frames"):
        assert again[key] == default_landing[key], key


@pytest.mark.parametrize("seed", [7])
def test_landing_on_another_pad_and_seed(tmp_path: Path, seed: int) -> None:
    pad_path = tmp_path / "other_pad.png"
    assert cv2.imwrite(str(pad_path), make_pad(400, seed=42))
    data = _up(tmp_path, "--seed", str(seed), "--pad", str(pad_path))
    _assert_precise_landing(data)
    assert data["pad"] == str(pad_path)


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
