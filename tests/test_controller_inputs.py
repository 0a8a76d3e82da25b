"""The controller's new inputs on their way in: the rangefinder (DISTANCE_SENSOR parsed by the
gateway into Telemetry.rangefinder_m) and the intrinsics carried on the track state."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mav  # noqa: E402

from schemas import CameraIntrinsics, Header, TrackState, TrackStatus  # noqa: E402
from services.controller.__main__ import track_input  # noqa: E402
from services.gateway.autopilot import AutopilotView  # noqa: E402


def from_autopilot(msg):
    msg._header = mav.MAVLink_header(msg.id, srcSystem=1, srcComponent=1)
    return msg


def distance(boot_ms: int, cm: int, orientation: int = mav.MAV_SENSOR_ROTATION_PITCH_270):
    return from_autopilot(mav.MAVLink_distance_sensor_message(
        boot_ms, 10, 1200, cm, mav.MAV_DISTANCE_SENSOR_LASER, 0, orientation, 0))


def position(boot_ms: int):
    return from_autopilot(mav.MAVLink_local_position_ned_message(boot_ms, 0, 0, -2, 0, 0, 0))


def test_downward_distance_sensor_in_range_and_fresh() -> None:
    v = AutopilotView()
    assert v.accept(position(1000)) == "LOCAL_POSITION_NED"
    assert v.fresh_rangefinder_m is None  # none yet
    assert v.accept(distance(1000, 237)) == "DISTANCE_SENSOR"
    assert v.fresh_rangefinder_m == 2.37  # [cm] -> [m]
    v.accept(position(1400))
    assert v.fresh_rangefinder_m == 2.37  # 400 ms old: still fresh
    v.accept(position(1600))
    assert v.fresh_rangefinder_m is None  # 600 ms old: stale
    v.accept(distance(1600, 5))  # below its own 10 cm minimum: out of range
    assert v.fresh_rangefinder_m is None
    assert v.accept(distance(1600, 300, orientation=mav.MAV_SENSOR_ROTATION_NONE)) is None
    assert v.fresh_rangefinder_m is None  # a forward-looking sensor is not a height


def test_track_state_intrinsics_reach_the_core() -> None:
    k = CameraIntrinsics(fx_px=200.0, fy_px=201.0, cx_px=318.5, cy_px=243.0)
    state = TrackState(header=Header(vehicle="uav1", stamp_ns=5), status=TrackStatus.TRACKING,
                       x=[1.0, 2.0, 3.0, 4.0, 0.1] + [0.0] * 5, covariance=[0.0] * 100,
                       image_width_px=640, image_height_px=480, intrinsics=k)
    t = track_input(state)
    assert t.intrinsics is not None
    assert (t.intrinsics.fx_px, t.intrinsics.fy_px, t.intrinsics.cx_px, t.intrinsics.cy_px) == (
        200.0, 201.0, 318.5, 243.0)
    assert track_input(state.model_copy(update={"intrinsics": None})).intrinsics is None
