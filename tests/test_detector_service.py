"""The detector shell: backend chosen by settings, the tracker state as its prior, errors."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from schemas import (
    CameraIntrinsics,
    FlightMode,
    Frame,
    GatewayPhase,
    Header,
    LandedState,
    Observation,
    ServiceStatus,
    Telemetry,
    TrackState,
    TrackStatus,
    keys,
)
from services.assets import DEFAULT_PAD_PATH, load_pad
from services.detector.__main__ import prior_for, sides_for
from services.detector.settings import DetectorSettings
from services.sim.camera_model import Renderer, pad_corners_px
from tests.conftest import REPO, put

PAPER_PAD = DEFAULT_PAD_PATH.with_name("pad_paper.png")
W, H = 640, 480


def state(stamp_ns: int, status: TrackStatus = TrackStatus.TRACKING, x=None) -> TrackState:
    x = x or [300.0, 200.0, 50.0, 50.0, 0.2, 100.0, -50.0, 10.0, 10.0, 0.5]
    return TrackState(header=Header(vehicle="test1", stamp_ns=stamp_ns), status=status, x=x,
                      covariance=[0.0] * 100, image_width_px=W, image_height_px=H)


def frame_at(stamp_ns: int, image: np.ndarray) -> Frame:
    return Frame.from_image(Header(vehicle="test1", stamp_ns=stamp_ns), image,
                            CameraIntrinsics.from_hfov(W, H, 2.0))


def test_prior_for_uses_only_fresh_tracking_states() -> None:
    frame = frame_at(1_100_000_000, np.zeros((H, W, 3), np.uint8))
    prior = prior_for(state(1_000_000_000), frame, max_age_s=0.5)
    # 0.1 s ahead at the rates: (300 + 10, 200 - 5), size 51, theta 0.25
    assert prior is not None
    assert prior.centroid_px == pytest.approx((310.0, 195.0))
    assert (prior.width_px, prior.height_px) == pytest.approx((51.0, 51.0))
    assert prior.theta_rad == pytest.approx(0.25)
    assert prior_for(None, frame, 0.5) is None
    assert prior_for(state(1_000_000_000, TrackStatus.COASTING), frame, 0.5) is None
    assert prior_for(state(1_000_000_000, TrackStatus.LOST), frame, 0.5) is None
    assert prior_for(state(100_000_000), frame, 0.5) is None  # 1 s old


def telemetry_at(stamp_ns: int, height_m: float, rangefinder_m: float | None) -> Telemetry:
    return Telemetry(header=Header(vehicle="test1", stamp_ns=stamp_ns), time_boot_ms=1,
                     position_ned_m=(0.0, 0.0, -height_m), velocity_ned_mps=(0.0, 0.0, 0.0),
                     roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, height_agl_m=height_m, armed=True,
                     flight_mode=FlightMode.OFFBOARD, landed_state=LandedState.IN_AIR,
                     phase=GatewayPhase.OFFBOARD, rangefinder_m=rangefinder_m)


def test_sides_for_takes_the_rangefinder_then_the_height_of_fresh_telemetry() -> None:
    """f = 320 / tan(1) = 205.4 px (hfov 2 rad): a 1 m pad at 4 m is 51.4 px; band 0.5-2."""
    settings = DetectorSettings(side_band=(0.5, 2.0))
    assert settings.pad_size_m == 1.0
    frame = frame_at(1_000_000_000, np.zeros((H, W, 3), np.uint8))
    f_px = 320.0 / math.tan(1.0)
    assert sides_for(telemetry_at(1_000_000_000, 8.0, 4.0), frame, settings) == pytest.approx(
        (0.5 * f_px / 4.0, 2.0 * f_px / 4.0))  # the rangefinder, not the 8 m
    assert sides_for(telemetry_at(900_000_000, 4.0, None), frame, settings) == pytest.approx(
        (0.5 * f_px / 4.0, 2.0 * f_px / 4.0))
    assert sides_for(telemetry_at(400_000_000, 4.0, None), frame, settings) is None  # 0.6 s old
    assert sides_for(telemetry_at(1_000_000_000, 0.05, None), frame, settings) is None  # ground
    assert sides_for(None, frame, settings) is None
    assert sides_for(telemetry_at(1_000_000_000, 4.0, None), frame,
                     DetectorSettings(pad_size_m=None)) is None


def test_the_detector_sees_only_pads_of_the_size_the_height_allows(services, peer, router,
                                                                   recorders) -> None:
    """Telemetry from the gateway bounds the pad's size: at a rangefinder reading of 12 m the
    3.5 m pad (3.4x too large) is no pad; at 3.5 m it is, within the renderer's truth.

    The detector waits for the telemetry of each frame's instant (``telemetry_wait_s``, as in
    lockstep), so which reading bounds which frame does not depend on the bus's order.
    """
    observations = recorders.record(keys.OBSERVATION, Observation)
    detector = services("detector", PADLAND_DETECTOR_TEMPLATE_PATH=str(PAPER_PAD),
                        PADLAND_DETECTOR_BACKGROUND_ACQUISITION="false",
                        PADLAND_DETECTOR_TELEMETRY_WAIT_S="10")
    renderer = Renderer(load_pad(PAPER_PAD), 1.0, ground_seed=3)
    vehicle, pad = np.array([0.0, 0.0, -3.5]), np.array([0.3, -0.2, 0.0])
    image = renderer.render(vehicle, 0.1, pad, 0.5)
    truth = pad_corners_px(vehicle, 0.1, pad, 0.5, 1.0, renderer.mounting, renderer.intrinsics)
    t0_ns = time.time_ns()
    for k, reading_m in enumerate((12.0, 3.5, 12.0), start=1):
        stamp_ns = t0_ns + k * 50_000_000
        put(peer, router.vehicle, keys.FRAME, frame_at(stamp_ns, image))
        put(peer, router.vehicle, keys.TELEMETRY, telemetry_at(stamp_ns, 3.5, reading_m))
        obs = observations.wait_for(lambda m, k=k: m[k - 1] if len(m) >= k else None)
        if reading_m == 12.0:  # no size searched or tracked reaches the pad's
            assert not obs.valid and obs.centroid_px is None, obs
        else:
            assert obs.valid, obs.reason
            corners = np.array(obs.corners_px)
            assert min(np.abs(np.roll(corners, r, axis=0) - truth).max() for r in (0, 2)) < 1.5
    code, out = detector.stop()
    assert code == 0, out


def test_auto_backend_service_finds_the_paper_pad_with_a_prior(services, peer, router,
                                                               recorders) -> None:
    observations = recorders.record(keys.OBSERVATION, Observation)
    # In line, as in lockstep: the frame that needs an acquisition is answered with its result.
    detector = services("detector", PADLAND_DETECTOR_BACKEND="auto",
                        PADLAND_DETECTOR_TEMPLATE_PATH=str(PAPER_PAD),
                        PADLAND_DETECTOR_BACKGROUND_ACQUISITION="false")
    renderer = Renderer(load_pad(PAPER_PAD), 1.0, ground_seed=3)
    vehicle, pad = np.array([0.0, 0.0, -3.5]), np.array([0.3, -0.2, 0.0])
    t0_ns = time.time_ns()  # the detector runs on the wall clock: stamps near now
    for k in range(1, 4):
        yaw = 0.5 + 0.02 * k
        image = renderer.render(vehicle, 0.1, pad, yaw)
        truth = pad_corners_px(vehicle, 0.1, pad, yaw, 1.0, renderer.mounting,
                               renderer.intrinsics)
        centre = truth.mean(axis=0)
        stamp_ns = t0_ns + k * 50_000_000
        # the tracker's state for the previous frame, then the frame
        put(peer, router.vehicle, keys.TRACK_STATE, state(
            stamp_ns - 50_000_000, x=[float(centre[0]), float(centre[1]), 58.0, 58.0, 0.0,
                                      0.0, 0.0, 0.0, 0.0, 0.0]))
        put(peer, router.vehicle, keys.FRAME, frame_at(stamp_ns, image))
        obs = observations.wait_for(lambda m, k=k: m[k - 1] if len(m) >= k else None)
        assert obs.valid, obs.reason
        assert obs.detector == "auto" and obs.header.stamp_ns == stamp_ns
        assert math.dist(obs.centroid_px, centre) < 1.5
        corners = np.array(obs.corners_px)
        err_px = min(np.abs(np.roll(corners, r, axis=0) - truth).max() for r in (0, 2))
        assert err_px < 1.5
    code, out = detector.stop()
    assert code == 0, out


def test_auto_backend_service_acquires_in_the_background_then_tracks(services, peer, router,
                                                                    recorders) -> None:
    """Real time (the default): frames are answered at once while the search runs.

    The frames come at the camera's 20 FPS. Every answer before the pad is found says that an
    acquisition runs; the first valid one is tracked (ECC) from the acquired pose, within the
    renderer's truth.
    """
    observations = recorders.record(keys.OBSERVATION, Observation)
    statuses = recorders.record(keys.status_key(router.vehicle, "detector"), ServiceStatus)
    detector = services("detector", PADLAND_DETECTOR_TEMPLATE_PATH=str(PAPER_PAD))
    renderer = Renderer(load_pad(PAPER_PAD), 1.0, ground_seed=3)
    vehicle, pad = np.array([0.0, 0.0, -3.5]), np.array([0.3, -0.2, 0.0])
    t0_ns = time.time_ns()
    for k in range(1, 200):
        yaw = 0.5 + 0.002 * k
        image = renderer.render(vehicle, 0.1, pad, yaw)
        put(peer, router.vehicle, keys.FRAME, frame_at(t0_ns + k * 50_000_000, image))
        obs = observations.wait_for(lambda m, k=k: m[k - 1] if len(m) >= k else None)
        if obs.valid:
            break
        assert obs.reason in ("acquiring in the background", "acquisition running"), obs.reason
        time.sleep(0.05)  # the camera's period, not a synchronisation
    assert obs.valid, "never found"
    assert k >= 2  # the frame that started the search was answered without the pad
    truth = pad_corners_px(vehicle, 0.1, pad, yaw, 1.0, renderer.mounting, renderer.intrinsics)
    corners = np.array(obs.corners_px)
    assert min(np.abs(np.roll(corners, r, axis=0) - truth).max() for r in (0, 2)) < 1.5
    status = statuses.wait_for(lambda m: next(
        (s for s in reversed(m) if s.detail.get("background_adopted")), None), 10.0)
    assert status.detail["background_searches"] == 1
    code, out = detector.stop()
    assert code == 0, out


def test_an_unknown_detector_setting_is_named_in_the_log(services) -> None:
    detector = services("detector", PADLAND_DETECTOR_BACKGROUND_ACQUISTION="false")  # misspelt
    code, out = detector.stop()
    assert code == 0, out
    assert "PADLAND_DETECTOR_BACKGROUND_ACQUISTION is not a DetectorSettings setting" in out


def test_fiducial_backend_on_a_pad_without_markers_exits_2(router) -> None:
    proc = subprocess.run([sys.executable, "-m", "services.detector"], cwd=REPO, text=True,
                          env=router.env(PADLAND_DETECTOR_BACKEND="fiducial"),
                          capture_output=True, timeout=60)
    assert proc.returncode == 2
    assert "no DICT_APRILTAG_36h11 marker" in proc.stderr + proc.stdout
    assert "Traceback" not in proc.stderr + proc.stdout


def test_unknown_backend_exits_2_quoting_the_value(router) -> None:
    proc = subprocess.run([sys.executable, "-m", "services.detector"], cwd=REPO, text=True,
                          env=router.env(PADLAND_DETECTOR_BACKEND="sonar"),
                          capture_output=True, timeout=60)
    assert proc.returncode == 2
    assert "backend" in proc.stderr and "sonar" in proc.stderr
