"""``padland eval landing``: in-process landings through the services' own cores.

Truth for the landing comes from the world (sim ground truth at touchdown); truth for the
in-process path comes from the real processes: the same seed flown by ``padland up`` must give
the same landing within what was measured. The landing is the ``ideal`` scenario from 2.5 m
(short), with the controller's tilt compensation off in both paths: the ideal camera does not
tilt with the body.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from schemas import FlightMode
from services.eval.landing import TrialSpec, run_trial
from services.eval.metrics import descents_while_not_tracking
from tests.conftest import REPO

# Measured (seed 1, ideal from 2.5 m, pd, auto backend): in-process touchdown 0.08 mm, heading
# 0.0024 deg, 11.5 s from OFFBOARD to touchdown; through the services 0.1 mm, 0.002 deg, 11.5 s
# (the summary rounds to 0.1 mm and 0.001 deg).
TOUCHDOWN_TOL_M = 0.002
AGREE_POSITION_M = 0.0005  # [m] in-process vs services, same seed
AGREE_HEADING_DEG = 0.01
AGREE_TIME_S = 0.06  # [s] one frame
WALL_LIMIT_S = 1200  # [s] only to end a hung run (a shared machine ran it in ~10 min)

LANDING_JSON_KEYS = {"scenario", "controller", "trials", "seed", "success_rate",
                     "touchdown_error_m", "heading_error_deg", "image_error_rmse",
                     "time_to_land_s", "retries", "descents_while_not_tracking",
                     "speed_x_realtime", "per_trial"}


@pytest.fixture(scope="module")
def eval_with_services(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("eval")
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", "eval", "landing", "--trials", "1", "--seed", "1",
         "--controller", "pd", "--scenario", "ideal", "--set", "start.height_m=2.5",
         "--through-services", "1", "--out", str(out), "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=WALL_LIMIT_S,
        env={**os.environ, "PADLAND_CONTROLLER_TILT_COMPENSATION": "false"})
    path = out / "landing.json"
    assert path.is_file(), f"no landing.json; output:\n{proc.stdout}\n{proc.stderr}"
    data = json.loads(path.read_text())
    assert proc.returncode == (0 if data["success_rate"] == 1.0 else 1), proc.stdout
    return data | {"_out": out, "_stdout": proc.stdout}


def test_in_process_landing_is_precise(eval_with_services: dict) -> None:
    data = eval_with_services
    assert data["success_rate"] == 1.0, data["_stdout"]
    assert data["touchdown_error_m"]["max"] < TOUCHDOWN_TOL_M
    assert data["descents_while_not_tracking"] == 0
    trial = data["per_trial"][0]
    assert trial["landed"] and trial["seed"] == 1 and trial["outcome"] == "landed"
    assert 5.0 < trial["time_to_land_s"] < 30.0 and trial["retries"] == 0


def test_in_process_agrees_with_the_services(eval_with_services: dict) -> None:
    (row,) = eval_with_services["through_services"]
    assert row["seed"] == 1 and row["services_landed"] and row["in_process_landed"]
    assert abs(row["services_touchdown_error_m"] - row["in_process_touchdown_error_m"]) \
        < AGREE_POSITION_M, row
    assert abs(row["services_heading_error_deg"] - row["in_process_heading_error_deg"]) \
        < AGREE_HEADING_DEG, row
    assert abs(row["services_time_to_land_s"] - row["in_process_time_to_land_s"]) \
        < AGREE_TIME_S, row


def test_landing_json_schema_and_plots(eval_with_services: dict) -> None:
    data = eval_with_services
    assert LANDING_JSON_KEYS <= set(data)
    assert data["scenario"] == "ideal" and data["controller"] == "pd" and data["trials"] == 1
    assert set(data["touchdown_error_m"]) >= {"mean", "std", "p95", "max"}
    assert set(data["heading_error_deg"]) >= {"mean", "std"}
    assert set(data["image_error_rmse"]) == {"x_px", "y_px", "theta_deg"}
    assert set(data["time_to_land_s"]) >= {"mean", "p95"}
    assert set(data["retries"]) >= {"mean", "max"}
    assert data["scenario"] == "ideal" and data["overrides"] == {"start.height_m": 2.5}
    assert isinstance(data["descents_while_not_tracking"], int)
    assert data["speed_x_realtime"] > 0
    assert len(data["per_trial"]) == 1
    # One trial: the batch statistics are that trial's numbers.
    trial = data["per_trial"][0]
    assert data["touchdown_error_m"]["mean"] == trial["touchdown_error_m"]
    assert data["image_error_rmse"]["x_px"] == pytest.approx(trial["image_error_rmse"]["x_px"])
    for name in data["plots"]:
        assert (data["_out"] / name).stat().st_size > 10_000  # a real PNG, not an empty one
    assert "| pd |" in data["_stdout"]  # the markdown tables were printed


def test_same_seed_same_trial() -> None:
    """The first seconds (takeoff, OFFBOARD, the start of the approach) repeat exactly, with
    the default scenario's wind, noise, estimator drift and dropped frames all drawn."""
    spec = TrialSpec(scenario="default", overrides=(("start.height_m", 2.5),), seed=4,
                     max_sim_time_s=9.0, keep_records=True)  # arming waits 3 s for the EKF
    a, b = run_trial(spec), run_trial(spec)
    assert a.records is not None and b.records is not None and len(a.records) == 181
    assert [r.truth for r in a.records] == [r.truth for r in b.records]
    assert [(r.mode, r.vx, r.vy, r.vz, r.yaw_rate) for r in a.records] == \
        [(r.mode, r.vx, r.vy, r.vz, r.yaw_rate) for r in b.records]
    assert any(r.truth.flight_mode is FlightMode.OFFBOARD for r in a.records)  # the approach


def test_a_pad_smaller_than_the_services_default_is_found_and_landed_on() -> None:
    """The scenario's pad side reaches the detector and the controller: a 0.4 m pad, 0.4x
    the 1 m they assume unless told, is below the detector's side band (0.45-2.5x), and was
    never accepted: the landing ended 1.2 m off through the final action (measured). Truth:
    the sim's touchdown on the pad."""
    result = run_trial(TrialSpec(scenario="default", overrides=(("pad.size_m", 0.4),), seed=1,
                                 max_sim_time_s=40.0))
    assert result.outcome.success, result.outcome
    assert result.outcome.touchdown_error_m < 0.03  # measured 1.4 cm
    assert result.outcome.retries == 0


def test_descents_while_not_tracking_counts_only_unsafe_descents() -> None:
    statuses = ["tracking", "coasting", "coasting", "lost", "tracking", "coasting", "coasting"]
    modes = ["descend", "descend", "track", "hold", "track", "land", "land"]
    vz = [0.3, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0]
    # frame 1: DESCEND while coasting; frame 2: TRACK but vz > 0 while coasting; frame 5: a new
    # LAND while coasting (frame 6 repeats the latched LAND: not a new decision).
    assert descents_while_not_tracking(statuses, modes, vz) == 3
    assert descents_while_not_tracking(["tracking"] * 3, ["descend", "land", "land"],
                                       [0.3, 0.0, 0.0]) == 0
    # The configured final action after the last retry (land in place, blind) counts apart.
    assert descents_while_not_tracking(["lost", "lost"], ["hold", "land"], [0.0, 0.0],
                                       ["coast", "fallback"]) == 0
    # Touchdown flown in OFFBOARD: the landing condition, met while tracking, latched LANDED;
    # its descent after the pad left the view is that one decision, not a new blind descent.
    assert descents_while_not_tracking(
        ["tracking", "tracking", "coasting", "lost"], ["descend", "descend", "descend", "descend"],
        [0.2, 0.5, 0.5, 0.5], ["final", "landed", "landed", "landed"]) == 0
    # ... but a LANDED decision taken on a state that was not tracking counts.
    assert descents_while_not_tracking(["tracking", "coasting"], ["descend", "descend"],
                                       [0.2, 0.5], ["final", "landed"]) == 1
