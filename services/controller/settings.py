"""Controller settings: gain preset and overrides, limits, eq. 15's constants, timeouts."""

from __future__ import annotations

from dataclasses import replace
from typing import ClassVar, Literal

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from services.controller.landing import LandingConfig, mounting
from services.controller.pid import PRESETS, GainPreset, PidGains
from services.runtime.settings import ServiceSettings

Axis = Literal["forward", "back", "left", "right"]
Gain = float | None


class ControllerSettings(ServiceSettings):
    """Env ``PADLAND_CONTROLLER_*`` (e.g. ``PADLAND_CONTROLLER_PRESET=pid``), YAML ``controller``.

    ``preset`` picks the paper's P, PD or PID gains (:data:`~services.controller.pid.PRESETS`);
    any ``xy_*``/``yaw_*`` gain set here replaces that preset's value.
    """

    model_config = SettingsConfigDict(env_prefix="PADLAND_CONTROLLER_", extra="forbid")
    section: ClassVar[str] = "controller"

    preset: Literal["p", "pd", "pid"] = "pd"
    xy_kp: Gain = Field(default=None, ge=0.0)  # [m/s per px]
    xy_ki: Gain = Field(default=None, ge=0.0)  # [m/s per px s]
    xy_kd: Gain = Field(default=None, ge=0.0)  # [m/s per px/s]
    xy_tau_d_s: Gain = Field(default=None, ge=0.0)
    yaw_kp: Gain = Field(default=None, ge=0.0)  # [rad/s per rad]
    yaw_ki: Gain = Field(default=None, ge=0.0)
    yaw_kd: Gain = Field(default=None, ge=0.0)
    yaw_tau_d_s: Gain = Field(default=None, ge=0.0)
    height_scaled_gains: bool = True
    reference_height_m: float = Field(default=4.0, gt=0.0)
    max_xy_speed_mps: float = Field(default=1.0, gt=0.0, le=10.0)
    max_yaw_rate_radps: float = Field(default=0.5, gt=0.0, le=5.0)
    max_descent_mps: float = Field(default=0.5, gt=0.0, le=5.0)
    descent_step_m: float = Field(default=0.3, gt=0.0)  # Z_f of eq. 15
    descent_gain_per_s: float = Field(default=1.0, gt=0.0)  # k_z
    square_tol_px: float = Field(default=5.0, gt=0.0)
    descend_max_error_px: float = Field(default=60.0, gt=0.0)
    land_height_m: float = Field(default=0.6, ge=0.0)
    land_max_error_px: float = Field(default=20.0, gt=0.0)
    land_max_heading_error_rad: float = Field(default=0.05, gt=0.0)
    state_timeout_s: float = Field(default=0.5, gt=0.0)
    telemetry_timeout_s: float = Field(default=0.5, gt=0.0)
    image_x_axis: Axis = "right"
    image_y_axis: Axis = "back"

    @model_validator(mode="after")
    def _axes_perpendicular(self) -> ControllerSettings:
        mounting(self.image_x_axis, self.image_y_axis)  # raises ValueError quoting both
        return self

    def gains(self) -> GainPreset:
        """The preset with the overrides applied."""
        base = PRESETS[self.preset]

        def merged(gains: PidGains, prefix: str) -> PidGains:
            over = {name: getattr(self, f"{prefix}_{name}") for name in
                    ("kp", "ki", "kd", "tau_d_s") if getattr(self, f"{prefix}_{name}") is not None}
            return replace(gains, **over)

        return GainPreset(base.name, xy=merged(base.xy, "xy"), yaw=merged(base.yaw, "yaw"))

    def landing_config(self) -> LandingConfig:
        """The core's configuration."""
        return LandingConfig(
            preset=self.gains(), max_xy_speed_mps=self.max_xy_speed_mps,
            max_yaw_rate_radps=self.max_yaw_rate_radps, max_descent_mps=self.max_descent_mps,
            descent_step_m=self.descent_step_m, descent_gain_per_s=self.descent_gain_per_s,
            square_tol_px=self.square_tol_px, descend_max_error_px=self.descend_max_error_px,
            land_height_m=self.land_height_m, land_max_error_px=self.land_max_error_px,
            land_max_heading_error_rad=self.land_max_heading_error_rad,
            state_timeout_s=self.state_timeout_s, telemetry_timeout_s=self.telemetry_timeout_s,
            height_scaled_gains=self.height_scaled_gains,
            reference_height_m=self.reference_height_m,
            image_x_axis=self.image_x_axis, image_y_axis=self.image_y_axis)
