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
    PrivateAttr,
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
        session_id: random id of the publishing bus session (one per service process), filled
            in by the publisher; 0 if the sender has none. Receivers pin one session per key.
        seq: per-publisher sequence number, filled in by the publisher; strictly increasing
            within a session, so receivers reject replays and regressions.
        stamp_ns: capture stamp of the source frame (service clock, sim or wall) [ns].
        source_wall_ns: wall time the source frame was published [ns]; 0 if no frame.
        publish_wall_ns: wall time this message was published, filled in by the publisher [ns].
    """

    vehicle: Annotated[StrictStr, Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")]
    session_id: Annotated[StrictInt, Field(ge=0, lt=2**63)] = 0
    seq: Count = 0
    stamp_ns: StampNs
    source_wall_ns: StampNs = 0
    publish_wall_ns: StampNs = 0


class Encoding(StrEnum):
    """Pixel layout of a frame's payload."""

    BGR8 = "bgr8"
    MONO8 = "mono8"
    JPEG = "jpeg"  # a JPEG stream of a bgr8 or mono8 image: frames over a remote link

    @property
    def channels(self) -> int:
        """Bytes per pixel of a raw encoding (0 for jpeg: compressed)."""
        return {Encoding.BGR8: 3, Encoding.MONO8: 1}.get(self, 0)


class CameraIntrinsics(Message):
    """Pinhole intrinsics [px] and lens distortion.

    ``distortion`` holds OpenCV's coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]) of the
    image the frame carries; () means an undistorted (ideal pinhole) image.
    """

    fx_px: Annotated[_StrictFloat, Field(gt=0.0)]
    fy_px: Annotated[_StrictFloat, Field(gt=0.0)]
    cx_px: Float
    cy_px: Float
    distortion: Annotated[tuple[Float, ...], Field(max_length=8)] = ()
    # OpenCV takes 4, 5 or 8 coefficients; another count made the detector's undistortion raise
    # on every frame (cv2.undistortPoints asserts the length).
    DISTORTION_COUNTS: ClassVar[tuple[int, ...]] = (0, 4, 5, 8)

    @model_validator(mode="after")
    def _distortion_is_opencvs(self) -> CameraIntrinsics:
        if len(self.distortion) not in self.DISTORTION_COUNTS:
            raise ValueError(f"distortion needs 0, 4, 5 or 8 coefficients (OpenCV's order), "
                             f"got {len(self.distortion)}")
        return self

    @classmethod
    def from_hfov(cls, width_px: int, height_px: int, hfov_rad: float) -> CameraIntrinsics:
        """Square-pixel intrinsics of an ideal camera with the given horizontal field of view."""
        f_px = (width_px / 2.0) / math.tan(hfov_rad / 2.0)
        return cls(fx_px=f_px, fy_px=f_px, cx_px=width_px / 2.0, cy_px=height_px / 2.0)


class _Decoded:
    """A jpeg frame's decoded image.

    Derived from the frame's data, so never a difference between two frames: frame equality
    stays a comparison of the fields.
    """

    __slots__ = ("image",)

    def __init__(self) -> None:
        self.image: np.ndarray | None = None

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Decoded)

    __hash__ = None  # type: ignore[assignment]


class Frame(Message):
    """One camera image.

    ``data`` holds ``height_px * width_px * channels`` bytes, row-major (bgr8, mono8), or a
    JPEG stream of an image of that size (jpeg). A received jpeg frame is decoded once, when it
    is validated: one that does not decode, or decodes to another size, is rejected like any
    malformed message.
    """

    MAX_BYTES: ClassVar[int] = MAX_IMAGE_SIDE_PX * MAX_IMAGE_SIDE_PX * 3 + 4096

    header: Header
    width_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    height_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    encoding: Encoding
    intrinsics: CameraIntrinsics
    data: StrictBytes
    _decoded: _Decoded = PrivateAttr(default_factory=lambda: _Decoded())  # jpeg: the image

    @model_validator(mode="after")
    def _data_matches_shape(self) -> Frame:
        if self.encoding is Encoding.JPEG:
            self._decoded.image = _decode_jpeg(self.data, self.width_px, self.height_px)
            return self
        expected = self.width_px * self.height_px * self.encoding.channels
        if len(self.data) != expected:
            raise ValueError(
                f"data has {len(self.data)} bytes, {self.width_px}x{self.height_px} "
                f"{self.encoding.value} needs {expected}"
            )
        return self

    def image(self) -> np.ndarray:
        """The pixels, read-only: HxWx3 (bgr8, colour jpeg) or HxW (mono8, gray jpeg).

        A view of ``data`` (no copy) for raw encodings; the decoded image for jpeg.
        """
        if self.encoding is Encoding.JPEG:
            if self._decoded.image is None:  # built here (from_image), not received
                self._decoded.image = _decode_jpeg(self.data, self.width_px, self.height_px)
            return self._decoded.image
        shape: tuple[int, ...] = (self.height_px, self.width_px)
        if self.encoding is Encoding.BGR8:
            shape = (*shape, 3)
        return np.frombuffer(self.data, dtype=np.uint8).reshape(shape)

    @classmethod
    def from_image(
        cls, header: Header, image: np.ndarray, intrinsics: CameraIntrinsics,
        jpeg_quality: int = 0,
    ) -> Frame:
        """Wrap a uint8 HxW (mono8) or HxWx3 (bgr8) array.

        ``jpeg_quality`` 1-100 compresses it as JPEG; 0 keeps it raw.
        """
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise ValueError(
                f"expected a uint8 HxW or HxWx3 image, got {image.dtype} {image.shape}")
        fields = {"header": header, "width_px": int(image.shape[1]),
                  "height_px": int(image.shape[0]), "intrinsics": intrinsics}
        if jpeg_quality:
            import cv2  # only where frames are compressed

            if not 1 <= jpeg_quality <= 100:
                raise ValueError(f"jpeg_quality must be 1-100 (0: raw), got {jpeg_quality}")
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
            if not ok:
                raise ValueError("the image cannot be encoded as JPEG")
            # Our own encoder's output: not decoded again here (image() decodes on demand).
            return cls.model_construct(encoding=Encoding.JPEG, data=buf.tobytes(), **fields)
        encoding = Encoding.MONO8 if image.ndim == 2 else Encoding.BGR8
        return cls(encoding=encoding, data=np.ascontiguousarray(image).tobytes(), **fields)


def _decode_jpeg(data: bytes, width_px: int, height_px: int) -> np.ndarray:
    """A jpeg frame's image (read-only), checked against the frame's size."""
    import cv2  # only where compressed frames arrive

    if data[:2] != b"\xff\xd8":
        raise ValueError("jpeg data does not start with a JPEG SOI marker")
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError("jpeg data does not decode")
    if image.shape[:2] != (height_px, width_px):
        raise ValueError(f"jpeg data decodes to {image.shape[1]}x{image.shape[0]}, the frame "
                         f"says {width_px}x{height_px}")
    image.flags.writeable = False
    return image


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
    intrinsics: CameraIntrinsics | None = None  # the frame's, carried to the controller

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
    state and the last valid observation, None if there never was one. ``intrinsics`` are the
    camera's (from the observation's frame), None if the observation carried none.
    """

    header: Header
    status: TrackStatus
    x: Annotated[list[Float], Field(min_length=10, max_length=10)]
    covariance: Annotated[list[Float], Field(min_length=100, max_length=100)]
    last_valid_age_s: NonNeg | None = None
    image_width_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    image_height_px: Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    intrinsics: CameraIntrinsics | None = None


class SetpointMode(StrEnum):
    """What the controller asks of the vehicle."""

    TRACK = "track"  # velocities that never descend: centre/align, coast, or climb to search
    DESCEND = "descend"  # centred and square: descend while tracking (eq. 15 ON)
    HOLD = "hold"  # zero velocity, no descent (no fresh track, or stale input)
    LAND = "land"  # Algorithm 2's landing condition met: hand over to the autopilot's land
    RTL = "rtl"  # give up the visual landing: hand over to the autopilot's return to launch


class LandingPhase(StrEnum):
    """Where the controller's landing state machine stands (published on every setpoint)."""

    IDLE = "idle"  # vehicle not in offboard (or no fresh telemetry): hold, PIDs reset
    SEARCH = "search"  # pad not seen: hold, or climb towards a search height
    APPROACH = "approach"  # tracking: centre over the pad and align yaw, height held
    DESCEND = "descend"  # centred: eq. 15 with a bounded descent rate
    FINAL = "final"  # low: slower descent, visual correction down to the land height
    COAST = "coast"  # track not tracking: follow the prediction, never descend
    LANDED = "landed"  # landing condition met: handed over to the autopilot's land (latched)
    FALLBACK = "fallback"  # retries or search exhausted: the configured final action (latched)


class HeightSource(StrEnum):
    """Which measurement the controller's height came from."""

    RANGEFINDER = "rangefinder"  # downward DISTANCE_SENSOR, tilt-corrected
    PAD_SIZE = "pad_size"  # apparent pad size, the intrinsics and the known pad side
    LOCAL_FRAME = "local_frame"  # -z of the autopilot's local frame (height above home)


class Setpoint(Message):
    """A velocity command in the body frame rotated by yaw only (MAV_FRAME_BODY_NED).

    ``vx_body_mps`` forward, ``vy_body_mps`` right, ``vz_body_mps`` down. ``height_target_m`` is the
    ON/OFF law's output u_z (eq. 15) when the controller computed one. ``reason`` says why this
    mode was chosen. The optional landing fields (None/empty/0 from producers that do not fill
    them): ``phase`` of the landing state machine, ``phase_reason`` why the last transition into
    it happened, ``height_m`` the height the controller used and ``height_source`` where it came
    from, ``retries`` the re-acquisition attempts so far, ``track_status`` the status of the
    track state this setpoint answers.
    """

    header: Header
    mode: SetpointMode
    vx_body_mps: Speed = 0.0
    vy_body_mps: Speed = 0.0
    vz_body_mps: Speed = 0.0
    yaw_rate_radps: Annotated[_StrictFloat, Field(ge=-20.0, le=20.0)] = 0.0
    height_target_m: Annotated[_StrictFloat, Field(ge=-10.0, le=10000.0)] | None = None
    reason: Annotated[StrictStr, Field(max_length=200)] = ""
    phase: LandingPhase | None = None
    phase_reason: Annotated[StrictStr, Field(max_length=200)] = ""
    height_m: Annotated[_StrictFloat, Field(ge=-10.0, le=10000.0)] | None = None
    height_source: HeightSource | None = None
    retries: Count = 0
    track_status: TrackStatus | None = None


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
    ``rangefinder_m`` is the newest downward DISTANCE_SENSOR reading along the sensor's axis,
    None without a fresh in-range one.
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
    rangefinder_m: Annotated[_StrictFloat, Field(ge=0.0, le=1000.0)] | None = None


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
    ``height_agl_m`` is the height above what is below the vehicle (ground or the pad's
    platform); ``pad_visible_fraction`` the part of the pad not occluded (0: hidden).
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
    vehicle_roll_rad: Angle = 0.0
    vehicle_pitch_rad: Angle = 0.0
    pad_visible_fraction: Annotated[_StrictFloat, Field(ge=0.0, le=1.0)] = 1.0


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
