"""Tilt compensation and the principal point, against OpenCV's projection of a tilted camera.

Truth: the pad's points are projected with ``cv2.projectPoints`` through a pinhole camera whose
rotation is built here from elementary rotations (ZYX Euler, the body FRD frame, the default
mounting image x = right, image y = back); the controller's de-rotated measurement must equal
the projection through the same camera held level.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from schemas import TrackStatus
from schemas.angles import fold_angle
from services.controller.landing import (
    LandingConfig,
    LandingController,
    LandingInputs,
    TrackInput,
    VehicleInput,
)
from services.controller.presets import PRESETS
from services.controller.tilt import (
    AttitudeHistory,
    Intrinsics,
    level_measurement,
    mounting_matrix,
)

W_PX, H_PX = 640, 480
FX_PX = (W_PX / 2) / math.tan(1.0)
T0_NS = 10**12


def rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)


def ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)


# camera (x right, y down in the image, z optical axis) -> body FRD for image x = right,
# image y = back, optical axis = down
CAM_TO_BODY = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)


def project(points_ned: np.ndarray, roll: float, pitch: float, k: Intrinsics) -> np.ndarray:
    """Pixels of NED points (relative to the camera, yaw 0) seen by the tilted camera."""
    r_world_cam = ry(pitch) @ rx(roll) @ CAM_TO_BODY  # camera axes in the level (NED) frame
    rvec, _ = cv2.Rodrigues(r_world_cam.T)  # world -> camera
    kmat = np.array([[k.fx_px, 0, k.cx_px], [0, k.fy_px, k.cy_px], [0, 0, 1]], dtype=float)
    px, _ = cv2.projectPoints(points_ned.reshape(-1, 1, 3), rvec, np.zeros(3), kmat, None)
    return px.reshape(-1, 2)


def pad_points(north_m: float, east_m: float, height_m: float, yaw_rad: float) -> np.ndarray:
    """Pad centre and a point 0.5 m along the pad's x axis (bearing yaw), NED rel. camera."""
    c = np.array([north_m, east_m, height_m])
    return np.array([c, c + 0.5 * np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])])


def image_theta(px: np.ndarray) -> float:
    d = px[1] - px[0]
    return math.atan2(d[1], d[0])


K_OFFSET = Intrinsics(FX_PX, FX_PX * 1.02, 331.0, 229.5)  # principal point off the centre


@pytest.mark.parametrize(("roll_deg", "pitch_deg"), [(5, 0), (0, -10), (7, 8), (-10, 4)])
@pytest.mark.parametrize("pad", [(0.0, 0.0, 0.0), (0.6, -0.4, 0.35)])
def test_level_measurement_matches_a_level_camera(roll_deg: float, pitch_deg: float,
                                                  pad: tuple[float, float, float]) -> None:
    roll, pitch = math.radians(roll_deg), math.radians(pitch_deg)
    pts = pad_points(pad[0], pad[1], 3.0, pad[2])
    tilted = project(pts, roll, pitch, K_OFFSET)
    level = project(pts, 0.0, 0.0, K_OFFSET)
    m = mounting_matrix((0.0, 1.0), (-1.0, 0.0))
    got = level_measurement(tilted[0, 0], tilted[0, 1], image_theta(tilted), roll, pitch,
                            K_OFFSET, m)
    assert got is not None
    assert got[0] == pytest.approx(level[0, 0], abs=1e-6)
    assert got[1] == pytest.approx(level[0, 1], abs=1e-6)
    # theta along the pad's axis, sampled 20 px from the centroid: the projection is not
    # affine, so the level direction there differs from the 0.5 m chord by well under 0.1 deg
    assert got[2] == pytest.approx(fold_angle(image_theta(level)), abs=math.radians(0.1))


def controller(**kw: object) -> LandingController:
    return LandingController(LandingConfig(preset=PRESETS["pd"], **kw))  # type: ignore[arg-type]


def step(ctrl: LandingController, x: float, y: float, k: Intrinsics | None, roll: float,
         pitch: float, theta: float = 0.0):
    t = TrackInput(T0_NS, TrackStatus.TRACKING, x, y, 80.0, 80.0, theta, W_PX, H_PX, k)
    v = VehicleInput(T0_NS, 3.0, True, roll_rad=roll, pitch_rad=pitch)
    return ctrl.update(0.05, LandingInputs(T0_NS, t, v))


@pytest.mark.parametrize(("roll_deg", "pitch_deg"), [(5, 0), (0, 10), (-6, -8)])
def test_tilt_compensation_centres_a_tilted_view(roll_deg: float, pitch_deg: float) -> None:
    """The pad straight below, seen 18-46 px off-centre by a camera tilted 5-10 deg."""
    roll, pitch = math.radians(roll_deg), math.radians(pitch_deg)
    k = Intrinsics(FX_PX, FX_PX, W_PX / 2, H_PX / 2)
    px = project(pad_points(0.0, 0.0, 3.0, 0.0), roll, pitch, k)[0]
    raw_px = math.hypot(px[0] - k.cx_px, px[1] - k.cy_px)
    assert 17.0 < raw_px < 50.0  # the 18-46 px for 5-10 deg
    cmd = step(controller(), px[0], px[1], k, roll, pitch)
    assert abs(cmd.e_x_px) < 1e-6 and abs(cmd.e_y_px) < 1e-6
    off = step(controller(tilt_compensation=False), px[0], px[1], k, roll, pitch)
    assert math.hypot(off.e_x_px, off.e_y_px) == pytest.approx(raw_px)


def test_attitude_at_the_frame_stamp_not_the_newest() -> None:
    """Telemetry moves on while the frame is processed: the frame's own attitude is used."""
    k = Intrinsics(FX_PX, FX_PX, W_PX / 2, H_PX / 2)
    roll_then = math.radians(8.0)
    ctrl = controller()
    ctrl.add_attitude(T0_NS - 100_000_000, math.radians(4.0), 0.0)
    ctrl.add_attitude(T0_NS + 100_000_000, math.radians(12.0), 0.0)  # 8 deg at T0 (linear)
    px = project(pad_points(0.0, 0.0, 3.0, 0.0), roll_then, 0.0, k)[0]
    t = TrackInput(T0_NS, TrackStatus.TRACKING, px[0], px[1], 80.0, 80.0, 0.0, W_PX, H_PX, k)
    now = T0_NS + 150_000_000
    v = VehicleInput(now, 3.0, True, roll_rad=math.radians(12.0))  # newest: 12 deg
    cmd = ctrl.update(0.05, LandingInputs(now, t, v))
    assert abs(cmd.e_x_px) < 1e-6 and abs(cmd.e_y_px) < 1e-6


def test_attitude_history_interpolates_and_keeps_its_span() -> None:
    h = AttitudeHistory(span_s=1.0)
    assert h.at(0) is None
    h.add(1_000_000_000, 0.0, 0.2)
    h.add(1_100_000_000, 0.1, 0.0)
    h.add(1_050_000_000, 9.0, 9.0)  # out of order: ignored
    assert h.at(1_025_000_000) == pytest.approx((0.025, 0.15))  # a quarter of the way
    assert h.at(0) == (0.0, 0.2) and h.at(5_000_000_000) == (0.1, 0.0)  # ends held
    h.add(2_500_000_000, 0.3, 0.3)  # the first two fall out of the 1 s span
    assert h.at(1_000_000_000) == (0.3, 0.3)


def test_principal_point_not_the_image_centre() -> None:
    k = Intrinsics(FX_PX, FX_PX, 300.0, 260.0)
    assert step(controller(), 300.0, 260.0, k, 0.0, 0.0).e_x_px == 0.0
    cmd = step(controller(), 300.0, 260.0, k, 0.0, 0.0)
    assert (cmd.e_x_px, cmd.e_y_px) == (0.0, 0.0)
    cmd = step(controller(), 300.0, 260.0, None, 0.0, 0.0)  # no intrinsics: I_w/2, I_h/2
    assert (cmd.e_x_px, cmd.e_y_px) == (20.0, -20.0)
