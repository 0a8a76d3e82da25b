"""The tracked pad as MAVLink LANDING_TARGET, for the autopilot's own precision landing.

Pure: numbers in, LANDING_TARGET fields out. PX4 uses a LANDING_TARGET directly as the target
pose only with ``position_valid = 1`` and ``frame = MAV_FRAME_LOCAL_NED`` (``x, y, z`` the pad in
the vehicle's local NED frame; PX4's ``mavlink_receiver.cpp`` ``handle_message_landing_target``,
checked on PX4 SIH: other frames are refused); ArduPilot takes the same message (PLND_TYPE 1).
``time_usec`` is the frame's capture time in the autopilot's clock.

Geometry: the pinhole camera of the frame's intrinsics (principal point included), its image axes
mounted along body axes (:func:`services.controller.landing.mounting`'s convention), rigidly on
the body: the pixel's ray is de-rotated with the vehicle's roll and pitch at the frame's capture
(:mod:`services.controller.tilt`, the controller's own tilt compensation), then met with the pad
plane ``height_m`` below the vehicle, from the camera's place on the body (its lever arm).
Without the de-rotation a tilt of 5 deg at 3 m puts the target 26 cm off, moving with the
vehicle's own attitude while PX4 steers towards it.

:class:`TargetLead` (off unless ``landing_target_lead_s`` is set) moves the target by the
autopilot's velocity-estimate error, as the image sees it; see there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from services.controller.tilt import MIN_RAY_Z, Intrinsics, body_to_level, mounting_matrix
from services.controller.velocity_observer import VelocityObserver

MAV_FRAME_LOCAL_NED = 1
LANDING_TARGET_TYPE_VISION_FIDUCIAL = 2
AXES: dict[str, tuple[float, float]] = {  # body (forward, right) unit vector of each name
    "forward": (1.0, 0.0), "back": (-1.0, 0.0), "right": (0.0, 1.0), "left": (0.0, -1.0)}


class PadFix(NamedTuple):
    """Where the pad is.

    Local NED [m], angles from the optical axis along image x and y [rad], and the camera's
    distance to it [m].
    """

    north_m: float
    east_m: float
    down_m: float
    angle_x_rad: float
    angle_y_rad: float
    distance_m: float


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


def pad_in_local_ned(centre_px: tuple[float, float], k: Intrinsics, image_axes: tuple[str, str],
                     height_m: float, vehicle_ned_m: tuple[float, float, float], yaw_rad: float,
                     roll_rad: float = 0.0, pitch_rad: float = 0.0,
                     camera_position_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                     ) -> PadFix | None:
    """The pad centre in local NED, and its angles from the optical axis.

    Args:
        centre_px: the pad centre in the image (x right, y down from the top-left corner) [px].
        k: the frame's pinhole intrinsics [px].
        image_axes: body directions of image +x and +y, e.g. ("right", "back").
        height_m: the vehicle's height above the pad [m].
        vehicle_ned_m: the vehicle's local NED position [m].
        yaw_rad: the vehicle's yaw at the frame's capture [rad].
        roll_rad: its roll then [rad]; 0 for a camera kept level (a gimbal).
        pitch_rad: its pitch then [rad]; 0 for a camera kept level.
        camera_position_frd_m: the camera on the body (forward, right, down) [m], as PX4's
            LTEST_SENS_POS_X/Y/Z.

    Returns:
        The pad's fix, or None when the pixel's ray does not meet the ground (at or above the
        level horizon).
    """
    m = mounting_matrix(AXES[image_axes[0]], AXES[image_axes[1]])
    dx, dy = (centre_px[0] - k.cx_px) / k.fx_px, (centre_px[1] - k.cy_px) / k.fy_px
    ray_body = (m[0][0] * dx + m[0][1] * dy, m[1][0] * dx + m[1][1] * dy, 1.0)
    fwd_r, right_r, down_r = body_to_level(ray_body, roll_rad, pitch_rad)
    if down_r < MIN_RAY_Z:
        return None
    arm_fwd, arm_right, arm_down = body_to_level(camera_position_frd_m, roll_rad, pitch_rad)
    camera_height_m = height_m - arm_down
    fwd = arm_fwd + fwd_r / down_r * camera_height_m
    right = arm_right + right_r / down_r * camera_height_m
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    north = vehicle_ned_m[0] + c * fwd - s * right
    east = vehicle_ned_m[1] + s * fwd + c * right
    distance = camera_height_m * math.sqrt(fwd_r * fwd_r + right_r * right_r + down_r * down_r
                                           ) / down_r
    return PadFix(north, east, vehicle_ned_m[2] + height_m, math.atan(dx), math.atan(dy),
                  distance)


def landing_target(time_usec: int, fix: PadFix) -> LandingTarget:
    """LANDING_TARGET for :func:`pad_in_local_ned`'s fix, captured at ``time_usec``."""
    return LandingTarget(int(time_usec), fix.north_m, fix.east_m, fix.down_m, fix.angle_x_rad,
                         fix.angle_y_rad, fix.distance_m)


@dataclass
class TargetLead:
    """The target moved by ``lead_s`` times the autopilot's velocity-estimate error.

    An autopilot's position loop commands ``v_sp = K (target - p_est)`` and flies it with its
    *estimated* velocity. Off by ``c``, the vehicle truly flies ``v_sp - c`` and comes to rest
    ``c / K`` from the target: PX4 SIH's EKF is off by 0.1-0.3 m/s for seconds (docs/px4.md),
    ``K = MPC_XY_P = 0.95``, so 0.1-0.3 m. The image measures the true velocity over the pad,
    :class:`~services.controller.velocity_observer.VelocityObserver` the low-passed ``c`` (the
    OFFBOARD controller adds the same ``c`` to its velocity setpoints). A target ``lead_s * c``
    further on makes ``v_sp = K offset + c`` when ``lead_s = 1 / K``, which the vehicle truly flies
    as ``K offset``: it settles on the pad. A moving pad's velocity enters ``c`` too.
    """

    lead_s: float
    observer: VelocityObserver = field(default_factory=VelocityObserver)

    def lead(self, stamp_ns: int, fix: PadFix, vehicle_ne_m: tuple[float, float],
             velocity_ne_mps: tuple[float, float]) -> PadFix:
        """``fix`` moved by the lead, after one tracked frame at ``stamp_ns``.

        ``vehicle_ne_m`` and ``velocity_ne_mps`` are the autopilot's estimates at that frame.
        """
        self.observer.update(stamp_ns, (fix.north_m - vehicle_ne_m[0],
                                        fix.east_m - vehicle_ne_m[1]), velocity_ne_mps)
        return fix._replace(north_m=fix.north_m + self.lead_s * self.observer.north_mps,
                            east_m=fix.east_m + self.lead_s * self.observer.east_mps)

    def gap(self) -> None:
        """A frame without a tracked pad: the next is not differenced with the last."""
        self.observer.gap()
