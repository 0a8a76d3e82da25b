"""Pydantic models of every message on the padland bus.

Units are in field names (``_px``, ``_m``, ``_mps``, ``_rad``, ``_radps``, ``_s``, ``_ns``).
Image frame: origin top-left, x right, y down. Vehicle: PX4 local NED, body FRD.

Every message has a :class:`Header` whose ``stamp_ns`` is the capture stamp of the frame the
message derives from (service clock: sim time in simulation, wall time in flight) and whose
``source_wall_ns`` is the wall time at which that frame was published, carried end to end so
latency is measurable at every hop.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, ClassVar

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictBytes,
    StrictInt,
    StrictStr,
    model_validator,
)
from pydantic import StrictFloat as _StrictFloat

# StrictFloat accepts int and float but never bool or str; NaN/inf are refused by the config.
Float = _StrictFloat
NonNeg = Annotated[_StrictFloat, Field(ge=0.0)]
Speed = Annotated[_StrictFloat, Field(ge=-100.0, le=100.0)]  # [m/s] far beyond any multirotor
Pixel = Annotated[_StrictFloat, Field(ge=-1e6, le=1e6)]  # [px] projections may leave the image
Point2 = tuple[Pixel, Pixel]
Vec3 = tuple[Float, Float, Float]
Count = Annotated[StrictInt, Field(ge=0)]
StampNs = Annotated[StrictInt, Field(ge=0, lt=2**63)]
Angle = Annotated[_StrictFloat, Field(ge=-4 * math.pi, le=4 * math.pi)]

MAX_IMAGE_SIDE_PX = 8192


class Message(BaseModel):
    """Base of all bus messages: closed field set, finite numbers only."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_default=False)

    # Largest accepted encoded size; a payload above it is rejected before unpacking.
    MAX_BYTES: ClassVar[int] = 64 * 1024


class Header(Message):
    """Identity and stamps of a message.

    Attributes:
        vehicle: vehicle id, the second element of every key.
        seq: per-publisher sequence number, filled in by the publisher.
        stamp_ns: capture stamp of the source frame (service clock, sim or wall) [ns].
        source_wall_ns: wall time the source frame was published [ns]; 0 if no frame.
        publish_wall_ns: wall time this message was published, filled in by the publisher [ns].
    """

    vehicle: Annotated[StrictStr, Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")]
    seq: Count = 0
    stamp_ns: StampNs
    source_wall_ns: StampNs = 0
    publish_wall_ns: StampNs = 0


class Encoding(StrEnum):
    """Pixel layout of a frame's payload."""

    BGR8 = "bgr8"
    MONO8 = "mono8"

    @property
    def channels(self) -> int:
        """Bytes per pixel."""
        return 3 if self is Encoding.BGR8 else 1


class CameraIntrinsics(Message):
    """Pinhole intrinsics [px]."""

    fx_px: Annotated[_StrictFloat, Field(gt=0.0)]
    fy_px: Annotated[_StrictFloat, Field(gt=0.0)]
    cx_px: Float
    cy_px: Float

    @classmethod
    def from_hfov(cls, width_px: int, height_px: int, hfov_rad: float) -> CameraIntrinsics:
        """Square-pixel intrinsics of an ideal camera with the given horizontal field of view."""
        f_px = (width_px / 2.0) / math.tan(hfov_rad / 2.0)
        return cls(fx_px=f_px, fy_px=f_px, cx_px=width_px / 2.0, cy_px=height_px / 2.0)


class Frame(Message):
    """One camera image. ``data`` holds ``height_px * width_px * channels`` bytes, row-major."""

    MAX_BYTES: ClassVar[int] = MAX_IMAGE_SIDE_PX * MAX_IMAGE_SIDE_PX * 3 + 4096

    header: Header
    width_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    height_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    encoding: Encoding
    intrinsics: CameraIntrinsics
    data: StrictBytes

    @model_validator(mode="after")
    def _data_matches_shape(self) -> Frame:
        expected = self.width_px * self.height_px * self.encoding.channels
        if len(self.data) != expected:
            raise ValueError(
                f"data has {len(self.data)} bytes, {self.width_px}x{self.height_px} "
                f"{self.encoding.value} needs {expected}"
            )
        return self

    def image(self) -> np.ndarray:
        """A read-only view of the pixels (no copy): HxWx3 for bgr8, HxW for mono8."""
        shape: tuple[int, ...] = (self.height_px, self.width_px)
        if self.encoding is Encoding.BGR8:
            shape = (*shape, 3)
        return np.frombuffer(self.data, dtype=np.uint8).reshape(shape)

    @classmethod
    def from_image(
        cls, header: Header, image: np.ndarray, intrinsics: CameraIntrinsics
    ) -> Frame:
        """Wrap a uint8 HxW (mono8) or HxWx3 (bgr8) array."""
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise ValueError(
                f"expected a uint8 HxW or HxWx3 image, got {image.dtype} {image.shape}")
        encoding = Encoding.MONO8 if image.ndim == 2 else Encoding.BGR8
        return cls(
            header=header,
            width_px=int(image.shape[1]),
            height_px=int(image.shape[0]),
            encoding=encoding,
            intrinsics=intrinsics,
            data=np.ascontiguousarray(image).tobytes(),
        )


class Observation(Message):
    """The detector's result for one frame, published for every frame, valid or not.

    When ``valid`` the observation Z = [x_c, y_c, O_w, O_h, theta] of the paper is given by
    ``centroid_px``, ``width_px``, ``height_px`` and ``theta_rad``; ``theta_rad`` is folded for
    the square pad's four-fold symmetry into [-pi/4, pi/4). ``corners_px`` are the template's
    corners (top-left, top-right, bottom-right, bottom-left of the template) in the image.
    When not valid those fields are None and ``reason`` says why.
    """

    header: Header
    valid: StrictBool
    detector: Annotated[StrictStr, Field(max_length=32)]
    image_width_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    image_height_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    matches: Count = 0
    inliers: Count = 0
    centroid_px: Point2 | None = None
    width_px: Annotated[_StrictFloat, Field(ge=0.0, le=1e6)] | None = None
    height_px: Annotated[_StrictFloat, Field(ge=0.0, le=1e6)] | None = None
    theta_rad: Annotated[_StrictFloat, Field(ge=-math.pi / 4, le=math.pi / 4)] | None = None
    corners_px: tuple[Point2, Point2, Point2, Point2] | None = None
    reason: Annotated[StrictStr, Field(max_length=200)] = ""

    @model_validator(mode="after")
    def _valid_has_geometry(self) -> Observation:
        fields = (self.centroid_px, self.width_px, self.height_px, self.theta_rad, self.corners_px)
        if self.valid and any(f is None for f in fields):
            raise ValueError("a valid observation needs centroid, width, height, theta and corners")
        return self

    def z(self) -> np.ndarray:
        """The observation vector Z = [x_c, y_c, O_w, O_h, theta] (shape (5,)).

        Raises:
            ValueError: if the observation is not valid.
        """
        if not self.valid:
            raise ValueError("an invalid observation has no Z")
        assert self.centroid_px is not None
        return np.array(
            [self.centroid_px[0], self.centroid_px[1], self.width_px, self.height_px,
             self.theta_rad],
            dtype=float,
        )


class TrackStatus(StrEnum):
    """How current the tracker's estimate is."""

    TRACKING = "tracking"  # corrected by a recent valid observation
    COASTING = "coasting"  # predicted only, for a short while
    LOST = "lost"  # no valid observation for too long (or never): do not act on it


class TrackState(Message):
    """The Kalman estimate X = [x_c, y_c, O_w, O_h, theta, and their rates] (eq. 5).

    ``x`` has 10 entries [px, px, px, px, rad, px/s, px/s, px/s, px/s, rad/s]; ``covariance`` is
    P, 10x10 row-major (100 entries). ``last_valid_age_s`` is the stamp difference between this
    state and the last valid observation, None if there never was one.
    """

    header: Header
    status: TrackStatus
    x: Annotated[list[Float], Field(min_length=10, max_length=10)]
    covariance: Annotated[list[Float], Field(min_length=100, max_length=100)]
    last_valid_age_s: NonNeg | None = None
    image_width_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    image_height_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]


class SetpointMode(StrEnum):
    """What the controller asks of the vehicle."""

    TRACK = "track"  # centre and align on the pad, hold height
    DESCEND = "descend"  # centred and square: descend while tracking (eq. 15 ON)
    HOLD = "hold"  # zero velocity, no descent (no fresh track, or stale input)
    LAND = "land"  # Algorithm 2's landing condition met: hand over to the autopilot's land


class Setpoint(Message):
    """A velocity command in the body frame rotated by yaw only (MAV_FRAME_BODY_NED).

    ``vx_body_mps`` forward, ``vy_body_mps`` right, ``vz_body_mps`` down. ``height_target_m`` is the
    ON/OFF law's output u_z (eq. 15) when the controller computed one. ``reason`` says why this
    mode was chosen.
    """

    header: Header
    mode: SetpointMode
    vx_body_mps: Speed = 0.0
    vy_body_mps: Speed = 0.0
    vz_body_mps: Speed = 0.0
    yaw_rate_radps: Annotated[_StrictFloat, Field(ge=-20.0, le=20.0)] = 0.0
    height_target_m: Annotated[_StrictFloat, Field(ge=-10.0, le=10000.0)] | None = None
    reason: Annotated[StrictStr, Field(max_length=200)] = ""


class FlightMode(StrEnum):
    """PX4 flight modes as decoded from HEARTBEAT.custom_mode."""

    MANUAL = "MANUAL"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    AUTO_TAKEOFF = "AUTO.TAKEOFF"
    AUTO_LOITER = "AUTO.LOITER"
    AUTO_MISSION = "AUTO.MISSION"
    AUTO_RTL = "AUTO.RTL"
    AUTO_LAND = "AUTO.LAND"
    AUTO_PRECLAND = "AUTO.PRECLAND"
    ACRO = "ACRO"
    OFFBOARD = "OFFBOARD"
    STABILIZED = "STABILIZED"
    UNKNOWN = "UNKNOWN"


class LandedState(StrEnum):
    """MAVLink MAV_LANDED_STATE."""

    UNDEFINED = "undefined"
    ON_GROUND = "on_ground"
    IN_AIR = "in_air"
    TAKEOFF = "takeoff"
    LANDING = "landing"


class GatewayPhase(StrEnum):
    """Where the gateway's mission sequence stands."""

    CONNECTING = "connecting"  # no autopilot heartbeat yet
    READY = "ready"  # heartbeat seen, streaming hold setpoints
    ARMING = "arming"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"  # forwarding the controller's setpoints
    LANDING = "landing"  # NAV_LAND sent, autopilot lands
    LANDED = "landed"  # on the ground and disarmed after a landing
    FAILED = "failed"  # the sequence could not continue; see the gateway's log


class Telemetry(Message):
    """Vehicle state as reported by the autopilot, published by the gateway.

    ``stamp_ns`` is the gateway's clock at reception; ``time_boot_ms`` is the autopilot's.
    """

    header: Header
    time_boot_ms: Annotated[StrictInt, Field(ge=0, lt=2**32)]
    position_ned_m: Vec3
    velocity_ned_mps: Vec3
    roll_rad: Angle
    pitch_rad: Angle
    yaw_rad: Angle
    height_agl_m: Float
    armed: StrictBool
    flight_mode: FlightMode
    landed_state: LandedState
    phase: GatewayPhase


class SetpointSent(Message):
    """The gateway's record of one setpoint sent over MAVLink, for latency accounting.

    The header is the setpoint's (same stamps); ``send_wall_ns`` is when the MAVLink message left.
    """

    header: Header
    mode: SetpointMode
    setpoint_seq: Count
    send_wall_ns: StampNs


class GroundTruth(Message):
    """The simulator's truth for one frame (same ``stamp_ns`` as the frame).

    ``pad_corners_px`` etc. are None when the pad is not wholly in front of the camera.
    """

    header: Header
    vehicle_position_ned_m: Vec3
    vehicle_velocity_ned_mps: Vec3
    vehicle_yaw_rad: Angle
    height_agl_m: Float
    on_ground: StrictBool
    armed: StrictBool
    flight_mode: FlightMode
    pad_position_ned_m: Vec3
    pad_yaw_rad: Angle
    pad_size_m: Annotated[_StrictFloat, Field(gt=0.0)]
    pad_in_view: StrictBool
    pad_centroid_px: Point2 | None = None
    pad_theta_rad: Annotated[_StrictFloat, Field(ge=-math.pi / 4, le=math.pi / 4)] | None = None
    pad_corners_px: tuple[Point2, Point2, Point2, Point2] | None = None


class Clock(Message):
    """The simulation clock: ``header.stamp_ns`` is the current sim time."""

    header: Header


class ServiceStatus(Message):
    """A service's counters, published periodically and on exit."""

    header: Header
    service: Annotated[StrictStr, Field(max_length=64)]
    received: Count
    published: Count
    rejected: Count
    dropped: Count
    last_stamp_ns: StampNs | None = None
    detail: Annotated[dict[StrictStr, Float | StrictInt | StrictStr], Field(max_length=64)] = {}
