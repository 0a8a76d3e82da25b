"""Simulator settings (env ``PADLAND_SIM_*``, YAML section ``sim``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from services.runtime.settings import ServiceSettings

Axis = Literal["forward", "back", "left", "right"]
_AXIS_DIR = {"forward": (1, 0), "back": (-1, 0), "right": (0, 1), "left": (0, -1)}


class SimSettings(ServiceSettings):
    """Everything the sim service is configured by. Units are in the names.

    World: the vehicle starts disarmed on the ground at the NED origin (home, ground z = 0). The
    pad lies on the ground at a seeded offset within ``pad_offset_max_m`` of it, with a seeded yaw;
    the vehicle's start yaw is seeded too. ``pad_north_m``/``pad_east_m``, ``pad_yaw_rad`` and
    ``vehicle_yaw_rad`` fix those values instead (the seeded draws stay the same for the rest).
    """

    model_config = SettingsConfigDict(env_prefix="PADLAND_SIM_", extra="forbid")
    section: ClassVar[str] = "sim"

    seed: int = 1
    pad_path: Path | None = None  # None: the bundled services/assets/pad.png
    pad_size_m: float = Field(default=1.0, gt=0.0, le=50.0)
    pad_offset_max_m: float = Field(default=1.5, ge=0.0, le=1000.0)
    pad_north_m: float | None = None
    pad_east_m: float | None = None
    pad_yaw_rad: float | None = None
    vehicle_yaw_rad: float | None = None

    camera_width_px: int = Field(default=640, ge=16, le=8192)
    camera_height_px: int = Field(default=480, ge=16, le=8192)
    camera_hfov_rad: float = Field(default=2.0, gt=0.0, lt=math.pi)
    camera_rate_hz: float = Field(default=20.0, gt=0.0, le=1000.0)
    image_x_axis: Axis = "right"
    image_y_axis: Axis = "back"

    tau_xy_s: float = Field(default=0.35, gt=0.0, le=10.0)
    tau_z_s: float = Field(default=0.3, gt=0.0, le=10.0)
    tau_yaw_s: float = Field(default=0.25, gt=0.0, le=10.0)
    max_speed_xy_mps: float = Field(default=12.0, gt=0.0, le=50.0)
    max_speed_up_mps: float = Field(default=3.0, gt=0.0, le=20.0)
    max_speed_down_mps: float = Field(default=3.0, gt=0.0, le=20.0)

    home_lat_deg: float = Field(default=47.397742, ge=-90.0, le=90.0)
    home_lon_deg: float = Field(default=8.545594, ge=-180.0, le=180.0)
    home_alt_amsl_m: float = Field(default=488.0, ge=-500.0, le=9000.0)
    com_of_loss_t_s: float = Field(default=1.0, gt=0.0, le=60.0)
    com_disarm_land_s: float = Field(default=2.0, le=60.0)  # <= 0 disables
    com_disarm_prflt_s: float = Field(default=10.0, le=600.0)  # <= 0 disables
    takeoff_speed_mps: float = Field(default=1.5, gt=0.0, le=10.0)
    land_speed_mps: float = Field(default=0.7, gt=0.0, le=10.0)
    takeoff_alt_m: float = Field(default=2.5, gt=0.0, le=1000.0)
    position_rate_hz: float = Field(default=30.0, gt=0.0, le=1000.0)

    mavlink_connection: str = "udpout:127.0.0.1:14540"
    lockstep: bool = True
    lockstep_timeout_s: float = Field(default=1.0, gt=0.0, le=600.0)

    @field_validator("pad_path")
    @classmethod
    def _pad_path_is_file(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"pad image {str(value)!r} does not exist or is not a file")
        return value

    @field_validator("camera_rate_hz")
    @classmethod
    def _period_is_whole_ms(cls, value: float) -> float:
        period_ms = 1000.0 / value
        if abs(period_ms - round(period_ms)) > 1e-9 or round(period_ms) < 1:
            raise ValueError(f"camera_rate_hz={value!r} gives a period of {period_ms!r} ms; it "
                             f"must be a whole number of ms (lockstep matches time_boot_ms), e.g. "
                             f"20, 25, 50")
        return value

    @field_validator("mavlink_connection")
    @classmethod
    def _connection_has_kind(cls, value: str) -> str:
        if not value.startswith(("udpin:", "udpout:", "udp:", "tcp:", "tcpin:", "/dev/", "COM")):
            raise ValueError(f"mavlink_connection {value!r} must look like udpout:HOST:PORT, "
                             f"udpin:HOST:PORT, tcp:HOST:PORT or /dev/ttyUSB0,921600")
        return value

    @field_validator("pad_yaw_rad", "vehicle_yaw_rad", "pad_north_m", "pad_east_m")
    @classmethod
    def _finite(cls, value: float | None) -> float | None:
        if value is not None and not math.isfinite(value):
            raise ValueError(f"must be finite, got {value!r}")
        return value

    @model_validator(mode="after")
    def _mounting_is_perpendicular(self) -> SimSettings:
        ax, ay = _AXIS_DIR[self.image_x_axis], _AXIS_DIR[self.image_y_axis]
        if ax[0] * ay[0] + ax[1] * ay[1] != 0:
            raise ValueError(f"image_x_axis={self.image_x_axis!r} and image_y_axis="
                             f"{self.image_y_axis!r} must be perpendicular body axes")
        if (self.pad_north_m is None) != (self.pad_east_m is None):
            raise ValueError(f"give both pad_north_m and pad_east_m or neither (got "
                             f"{self.pad_north_m!r}, {self.pad_east_m!r})")
        return self

    @property
    def period_ms(self) -> int:
        """The camera (and sim step) period [ms]."""
        return round(1000.0 / self.camera_rate_hz)
