"""A complete lockstep landing by the autopilot's own precision land, on LANDING_TARGET.

The gateway (``landing_mode=landing_target``) takes off, sends the tracked pad as LANDING_TARGET
(local NED position, as PX4 takes it) and starts PX4's NAV_PRECLAND; the stand-in's AUTO.PRECLAND
(modelled on PX4's precland) lands. The truth is the sim's ground truth in the launcher summary.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO

POSITION_TOL_M = 0.10
WALL_LIMIT_S = 420


def test_landing_target_precision_landing(tmp_path: Path) -> None:
    summary = tmp_path / "summary.json"
    env = {**os.environ, "PADLAND_GATEWAY_LANDING_MODE": "landing_target"}
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", "up", "--seed", "1", "--summary", str(summary),
         "--log-dir", str(tmp_path / "logs")],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=WALL_LIMIT_S)
    data = json.loads(summary.read_text())
    assert data["landed"] is True, proc.stdout
    assert data["position_error_m"] < POSITION_TOL_M, data
    gateway, sim = data["services"]["gateway"], data["services"]["sim"]
    assert sim["flight_mode"] == "AUTO.PRECLAND"  # landed by the autopilot, not OFFBOARD
    assert sim["landing_targets"] == gateway["landing_targets_sent"] > 20
    assert sim["lockstep_engaged"] == 1
