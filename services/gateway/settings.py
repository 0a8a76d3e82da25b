"""Gateway settings: the MAVLink link, identities, the setpoint stream and the mission."""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from services.gateway.mission import MissionConfig
from services.runtime.settings import ServiceSettings

MIN_SETPOINT_RATE_HZ = 10.0  # [Hz] PX4 needs a live stream (> 2 Hz); we keep a wide margin


class GatewaySettings(ServiceSettings):
    """Env ``PADLAND_GATEWAY_*`` (e.g. ``PADLAND_GATEWAY_MAVLINK_CONNECTION``), YAML ``gateway``.

    ``mavlink_connection`` is a pymavlink connection string: ``udpin:0.0.0.0:14540`` (PX4 SITL's
    offboard link), ``udpout:host:port``, ``tcp:host:port``, or a serial device ``/dev/ttyUSB0``
    (at ``baud``; ``/dev/ttyUSB0,921600`` sets both). The arm/takeoff/offboard/landing
    timeouts count bus-clock seconds (sim time in simulation); the ACK timeout is wall time.
    """

    model_config = SettingsConfigDict(env_prefix="PADLAND_GATEWAY_", extra="forbid")
    section: ClassVar[str] = "gateway"

    mavlink_connection: str = Field(default="udpin:0.0.0.0:14540", min_length=1)
    baud: int = Field(default=921600, gt=0)
    source_system: int = Field(default=1, ge=1, le=255)
    source_component: int = Field(default=191, ge=1, le=255)  # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = Field(default=1, ge=1, le=255)  # the autopilot's
    target_component: int = Field(default=1, ge=1, le=255)  # MAV_COMP_ID_AUTOPILOT1
    start_altitude_m: float = Field(default=4.0, gt=0.0, le=100.0)
    setpoint_rate_hz: float = 20.0
    setpoint_timeout_s: float = Field(default=0.5, gt=0.0)
    command_ack_timeout_s: float = Field(default=1.0, gt=0.0)
    command_max_tries: int = Field(default=5, ge=1, le=255)
    arm_timeout_s: float = Field(default=60.0, gt=0.0)  # refused arms are retried this long
    takeoff_timeout_s: float = Field(default=30.0, gt=0.0)
    offboard_timeout_s: float = Field(default=10.0, gt=0.0)
    landing_timeout_s: float = Field(default=120.0, gt=0.0)
    takeoff_tolerance_m: float = Field(default=0.5, ge=0.0)
    auto_mission: bool = True
    # Never arm for a new flight; only resume a vehicle that is armed (in the air: back to
    # OFFBOARD; landing: follow it). True when padland up restarts the gateway (PADLAND_RESTARTS
    # > 0), so a gateway that crashed after the landing does not take off again.
    resume_only: bool = False
    # PX4 sends STATUSTEXT (why a command was refused) only to links that have seen a GCS
    # heartbeat; "onboard_controller" identifies as a companion and gets none.
    heartbeat_type: Literal["gcs", "onboard_controller"] = "gcs"
    # Ask padland's sim for lockstep (NAMED_VALUE_INT PADLAND_LS); a real PX4 ignores it.
    sim_lockstep: bool = True
    # "offboard": fly the controller's velocity setpoints. "landing_target": send the tracked pad
    # as LANDING_TARGET and let the autopilot land (PX4 AUTO.PRECLAND via COMMAND_LONG 23).
    landing_mode: Literal["offboard", "landing_target"] = "offboard"
    # LANDING_TARGET's camera: the field of view when the track carries no intrinsics; de-rotate
    # by the attitude (a body-fixed camera; False for a gimbal); its position on the body
    # (forward, right, down) [m]. padland up sets the last two from the scenario's camera, as
    # for the controller.
    camera_hfov_rad: float = Field(default=2.0, gt=0.0, lt=3.14)
    # LANDING_TARGET lead (services/gateway/landing_target.py, TargetLead): the target moved by
    # this many seconds of the autopilot's velocity-estimate error seen in the image, so that
    # its position loop (PX4: velocity = MPC_XY_P x distance) flies the true velocity it means.
    # 1 / MPC_XY_P cancels it (PX4's default 0.95: 1.05 s); 0 sends the tracked pad as it is.
    landing_target_lead_s: float = Field(default=0.0, ge=0.0, le=5.0)
    landing_target_lead_tau_s: float = Field(default=0.2, gt=0.0, le=10.0)  # its low-pass [s]
    landing_target_lead_max_mps: float = Field(default=0.3, gt=0.0, le=2.0)  # per axis [m/s]
    tilt_compensation: bool = True
    camera_position_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    image_x_axis: Literal["forward", "back", "left", "right"] = "right"
    image_y_axis: Literal["forward", "back", "left", "right"] = "back"
    # Companion lost (services/gateway/companion_lost.py): no fresh setpoint in OFFBOARD for
    # this long (bus clock) hands the vehicle to the autopilot: "land" (Hold, then NAV_LAND
    # after companion_lost_hold_s) or "rtl".
    companion_lost_timeout_s: float = Field(default=10.0, gt=0.0)
    companion_lost_action: Literal["land", "rtl"] = "land"
    companion_lost_hold_s: float = Field(default=2.0, ge=0.0)

    @field_validator("setpoint_rate_hz")
    @classmethod
    def _rate_keeps_offboard_alive(cls, value: float) -> float:
        if not value >= MIN_SETPOINT_RATE_HZ or value > 1000.0:
            raise ValueError(f"setpoint_rate_hz must be in [{MIN_SETPOINT_RATE_HZ:.0f}, 1000] "
                             f"so PX4 keeps OFFBOARD, got {value!r}")
        return value

    def serial_device(self) -> tuple[str, int] | None:
        """(device, baud) if the connection is a serial device, else None."""
        text = self.mavlink_connection
        if ":" in text.split(",")[0] and not text.startswith("/"):
            return None
        device, _, baud = text.partition(",")
        return device, int(baud) if baud else self.baud

    @field_validator("mavlink_connection")
    @classmethod
    def _serial_baud_is_number(cls, value: str) -> str:
        device, sep, baud = value.partition(",")
        if sep and not baud.isdigit():
            raise ValueError(f"serial connection {value!r}: baud after ',' must be a number")
        return value

    def mission_config(self) -> MissionConfig:
        """The mission core's configuration."""
        return MissionConfig(
            auto_mission=self.auto_mission, start_altitude_m=self.start_altitude_m,
            takeoff_tolerance_m=self.takeoff_tolerance_m, arm_timeout_s=self.arm_timeout_s,
            takeoff_timeout_s=self.takeoff_timeout_s, offboard_timeout_s=self.offboard_timeout_s,
            landing_timeout_s=self.landing_timeout_s,
            landing_target=self.landing_mode == "landing_target", resume_only=self.resume_only)
