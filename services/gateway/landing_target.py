"""The tracked pad as MAVLink LANDING_TARGET, for the autopilot's own precision landing.

Pure: numbers in, LANDING_TARGET fields out. PX4 uses a LANDING_TARGET directly as the target
pose only with ``position_valid = 1`` and ``frame = MAV_FRAME_LOCAL_NED`` (``x, y, z`` the pad in
the vehicle's local NED frame; PX4's ``mavlink_receiver.cpp`` ``handle_message_landing_target``,
checked on PX4 SIH: other frames are refused); ArduPilot takes the same message (PLND_TYPE 1).
``time_usec`` is the frame's capture time in the autopilot's clock.

Geometry: a downward camera with the pinhole model (focal length from the horizontal field of
view), its image axes mounted along body axes (:func:`services.controller.landing.mounting`'s
convention), level (the sim's camera, or a gimbal); the pad lies ``height_m`` below the camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MAV_FRAME_LOCAL_NED = 1
LANDING_TARGET_TYPE_VISION_FIDUCIAL = 2
AXES: dict[str, tuple[float, float]] = {  # body (forward, right) unit vector of each name
    "forward": (1.0, 0.0), "back": (-1.0, 0.0), "right": (0.0, 1.0), "left": (0.0, -1.0)}


@dataclass(frozen=True)
class LandingTarget:
    """The fields of one LANDING_TARGET (position form)."""

    time_usec: int
    x: float
    y: float
    z: float
    angle_x: float
    angle_y: float
    distance: float
    frame: int = MAV_FRAME_LOCAL_NED
    position_valid: int = 1
    type: int = LANDING_TARGET_TYPE_VISION_FIDUCIAL


def pad_in_local_ned(centre_px: tuple[float, float], image_size_px: tuple[int, int],
                     hfov_rad: float, image_axes: tuple[str, str], height_m: float,
                     vehicle_ned_m: tuple[float, float, float], yaw_rad: float,
                     ) -> tuple[float, float, float, float, float]:
    """The pad centre in local NED, and its angles from the optical axis.

    Args:
        centre_px: the pad centre in the image (x right, y down from the top-left corner) [px].
        image_size_px: (width, height) [px].
        hfov_rad: horizontal field of view [rad].
        image_axes: body directions of image +x and +y, e.g. ("right", "back").
        height_m: the camera's height above the pad [m].
        vehicle_ned_m: the vehicle's local NED position [m].
        yaw_rad: the vehicle's yaw [rad].

    Returns:
        (north, east, down) of the pad [m] and (angle_x, angle_y) [rad] along image x and y.
    """
    w, h = image_size_px
    f_px = (w / 2.0) / math.tan(hfov_rad / 2.0)
    dx, dy = centre_px[0] - w / 2.0, centre_px[1] - h / 2.0
    a_x, a_y = AXES[image_axes[0]], AXES[image_axes[1]]
    fwd = (dx * a_x[0] + dy * a_y[0]) / f_px * height_m
    right = (dx * a_x[1] + dy * a_y[1]) / f_px * height_m
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    north = vehicle_ned_m[0] + c * fwd - s * right
    east = vehicle_ned_m[1] + s * fwd + c * right
    return north, east, vehicle_ned_m[2] + height_m, math.atan2(dx, f_px), math.atan2(dy, f_px)


def landing_target(time_usec: int, pad: tuple[float, float, float, float, float],
                   height_m: float) -> LandingTarget:
    """LANDING_TARGET for :func:`pad_in_local_ned`'s result, captured at ``time_usec``."""
    north, east, down, ax, ay = pad
    distance = height_m * math.sqrt(1.0 + math.tan(ax) ** 2 + math.tan(ay) ** 2)
    return LandingTarget(int(time_usec), north, east, down, ax, ay, distance)
