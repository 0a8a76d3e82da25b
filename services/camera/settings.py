"""Camera settings."""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from schemas import CameraIntrinsics
from services.runtime.settings import ServiceSettings


class CameraSettings(ServiceSettings):
    """Where frames come from and how they are described (env ``PADLAND_CAMERA_*``)."""

    model_config = SettingsConfigDict(env_prefix="PADLAND_CAMERA_", extra="forbid")
    section: ClassVar[str] = "camera"

    source: str = "0"
    rate_hz: float | None = Field(default=None, gt=0.0, le=1000.0)
    loop: bool = False
    encoding: Literal["bgr8", "mono8"] = "bgr8"
    # Published as JPEG of this quality (1-100; 0: raw): for a detector on another machine.
    jpeg_quality: int = Field(default=0, ge=0, le=100)
    hfov_rad: float = Field(default=2.0, gt=0.0, lt=3.1)
    fx_px: float | None = Field(default=None, gt=0.0)
    fy_px: float | None = Field(default=None, gt=0.0)
    cx_px: float | None = None
    cy_px: float | None = None
    # The lens's OpenCV coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]) from its calibration,
    # carried in every frame: the detector then works on the undistorted image. () = none.
    distortion: tuple[float, ...] = Field(default=(), max_length=8)
    max_read_failures: int = Field(default=10, ge=1)

    @model_validator(mode="after")
    def _intrinsics_all_or_none(self) -> CameraSettings:
        given = [v is not None for v in (self.fx_px, self.fy_px, self.cx_px, self.cy_px)]
        if any(given) and not all(given):
            raise ValueError("give all of fx_px, fy_px, cx_px, cy_px or none (then hfov_rad "
                             f"is used); got fx={self.fx_px} fy={self.fy_px} cx={self.cx_px} "
                             f"cy={self.cy_px}")
        if len(self.distortion) not in CameraIntrinsics.DISTORTION_COUNTS:
            raise ValueError(f"distortion needs 0, 4, 5 or 8 coefficients (OpenCV's order: k1, "
                             f"k2, p1, p2[, k3[, k4, k5, k6]]), got {len(self.distortion)}")
        return self
