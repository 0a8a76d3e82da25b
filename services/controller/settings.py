"""Controller settings: gain preset and overrides, limits, eq. 15, the landing state machine.

Parameters modelled on PX4's precision landing (``PLD_*``) and ArduPilot's (``PLND_*``):

============================  ===============================  ====================================
setting                       modelled on                      meaning here
============================  ===============================  ====================================
``target_timeout_s`` 1.5      PLD_BTOUT, PLND_TIMEOUT          coast (no descent) this long after
                                                               the track stops ``tracking``
``search_height_m`` 10        PLD_SRCH_ALT                     highest climb while searching
``search_timeout_s`` 10       PLD_SRCH_TOUT                    one search may last this long
``max_retries`` 3             PLD_MAX_SRCH, PLND_RET_MAX       searches after losses, then
                                                               ``final_action``
``final_action`` land         PLND_STRICT (0 land, 2 hover)    land (autopilot's land in place),
                                                               hold, or rtl
``final_approach_height_m``   PLD_FAPPR_ALT                    lost in FINAL below it: land anyway
``land_when_overfilled`` False (ours)                          lost in FINAL after the pad
                                                               overfilled the view: land
``land_visible_fraction`` 0.75 (ours)                          FINAL lands (centred, aligned)
                                                               with less of the pad in view
``land_overfill_error_px``    40 px (ours)                     ... if centred within it
``climb_on_start`` True       (PX4 climbs to PLD_SRCH_ALT)     pad never seen: climb, not hold
``touchdown`` autopilot       (ours)                           after the landing condition: LAND
                                                               (autopilot) or descend in
                                                               OFFBOARD (offboard) to disarm
============================  ===============================  ====================================
"""

from __future__ import annotations

import json
import os
from dataclasses import fields, replace
from typing import Any, ClassVar, Literal

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from services.controller.landing import FinalAction, LandingConfig, Touchdown, mounting
from services.controller.pid import PidGains
from services.controller.presets import PRESETS, GainPreset
from services.runtime.settings import ServiceSettings

Axis = Literal["forward", "back", "left", "right"]
Gain = float | None


class ControllerSettings(ServiceSettings):
    """Env ``PADLAND_CONTROLLER_*`` (e.g. ``PADLAND_CONTROLLER_PRESET=pid``), YAML ``controller``.

    ``preset`` picks one of :data:`~services.controller.presets.PRESETS` (``original``: the
    original implementation's final gains; ``p``, ``pd``, ``pid``: this project's). Any
    ``xy_*``/``yaw_*`` gain, limit or descent value set here replaces that preset's (``xy_*``
    sets both the image-x and image-y loops); None means the preset's.
    """

    model_config = SettingsConfigDict(env_prefix="PADLAND_CONTROLLER_", extra="forbid")
    section: ClassVar[str] = "controller"

    # pid: best of the presets in every scenario measured (docs/controller.md, 10 trials each)
    preset: Literal["original", "p", "pd", "pid"] = "pid"
    xy_kp: Gain = Field(default=None, ge=0.0)  # [m/s per px]
    xy_ki: Gain = Field(default=None, ge=0.0)  # [m/s per px s]
    xy_kd: Gain = Field(default=None, ge=0.0)  # [m/s per px/s]
    xy_tau_d_s: Gain = Field(default=None, ge=0.0)
    yaw_kp: Gain = Field(default=None, ge=0.0)  # [rad/s per rad]
    yaw_ki: Gain = Field(default=None, ge=0.0)
    yaw_kd: Gain = Field(default=None, ge=0.0)
    yaw_tau_d_s: Gain = Field(default=None, ge=0.0)
    height_scaled_gains: bool | None = None
    max_xy_speed_mps: float | None = Field(default=None, gt=0.0, le=10.0)
    max_yaw_rate_radps: float | None = Field(default=None, gt=0.0, le=5.0)
    descent_step_m: float | None = Field(default=None, gt=0.0, le=5.0)  # Z_f of eq. 15
    descent_gain_per_s: float | None = Field(default=None, gt=0.0, le=100.0)  # k_z
    square_tol_px: float | None = Field(default=None, gt=0.0)
    land_height_m: float | None = Field(default=None, ge=0.0, le=10.0)  # Algorithm 2's 0.2 m
    reference_height_m: float = Field(default=4.0, gt=0.0)
    max_descent_mps: float = Field(default=0.5, gt=0.0, le=5.0)
    final_descent_mps: float = Field(default=0.2, gt=0.0, le=5.0)
    max_climb_mps: float = Field(default=0.5, gt=0.0, le=5.0)
    descend_max_error_px: float = Field(default=60.0, gt=0.0)
    descend_max_heading_error_rad: float = Field(default=0.15, gt=0.0)
    reapproach_after_s: float = Field(default=0.5, ge=0.0, le=10.0)
    square_timeout_s: float = Field(default=5.0, ge=0.0, le=600.0)  # 0: never waived
    final_height_m: float = Field(default=1.0, ge=0.0, le=100.0)
    land_max_error_px: float = Field(default=20.0, gt=0.0)
    land_max_heading_error_rad: float = Field(default=0.05, gt=0.0)
    state_timeout_s: float = Field(default=0.5, gt=0.0)
    telemetry_timeout_s: float = Field(default=0.5, gt=0.0)
    # [s] wall; longest wait for the telemetry of a track state's instant (the sim clock or the
    # state's stamp, the earlier) before using the state (then no more waiting until telemetry
    # is heard again). 0 in flight; padland up sets 0.5 in lockstep, where the sim sends the
    # pose at each frame's instant.
    telemetry_wait_s: float = Field(default=0.0, ge=0.0)
    image_x_axis: Axis = "right"
    image_y_axis: Axis = "back"
    tilt_compensation: bool = True
    # [m] camera position on the body (forward, right, down), as PX4's LTEST_SENS_POS_X/Y/Z;
    # env as JSON, e.g. PADLAND_CONTROLLER_CAMERA_POSITION_FRD_M='[0.05,0,0.05]'
    camera_position_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_history_s: float = Field(default=1.0, gt=0.0, le=10.0)
    use_rangefinder: bool = True
    use_pad_size: bool = True  # height from the pad's apparent size when no rangefinder
    pad_size_m: float | None = Field(default=1.0, gt=0.0, le=50.0)  # side of the pad [m]
    target_timeout_s: float = Field(default=1.5, ge=0.0, le=60.0)  # PLD_BTOUT
    search_height_m: float = Field(default=10.0, gt=0.0, le=100.0)  # PLD_SRCH_ALT
    search_min_climb_m: float = Field(default=0.5, ge=0.0, le=100.0)
    search_timeout_s: float = Field(default=10.0, gt=0.0, le=600.0)  # PLD_SRCH_TOUT
    # PX4's behaviour; far-start (pad outside the view): 4/10 landed holding, 10/10 climbing
    climb_on_start: bool = True
    max_retries: int = Field(default=3, ge=0, le=100)  # PLD_MAX_SRCH / PLND_RET_MAX
    final_action: FinalAction = FinalAction.LAND  # PLND_STRICT
    final_approach_height_m: float = Field(default=0.0, ge=0.0, le=10.0)  # PLD_FAPPR_ALT
    land_when_overfilled: bool = False  # lost in FINAL after the pad overfilled the view: land
    land_visible_fraction: float = Field(default=0.75, ge=0.0, le=1.0)  # FINAL lands below it
    land_overfill_error_px: float = Field(default=40.0, ge=0.0, le=1000.0)  # ... if centred
    touchdown: Touchdown = Touchdown.AUTOPILOT  # after the landing condition: LAND or OFFBOARD
    touchdown_descent_mps: float = Field(default=0.5, gt=0.0, le=3.0)
    velocity_observer: bool = False  # add the image-measured velocity error to the setpoints
    velocity_observer_tau_s: float = Field(default=1.0, gt=0.0, le=60.0)
    velocity_observer_max_mps: float = Field(default=0.5, ge=0.0, le=5.0)
    land_max_speed_mps: float = Field(default=0.05, ge=0.0, le=5.0)  # with the observer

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

        def given(**values: object) -> dict[str, object]:
            return {k: v for k, v in values.items() if v is not None}

        descent = replace(base.descent, **given(
            step_m=self.descent_step_m, gain_per_s=self.descent_gain_per_s,
            square_tol_px=self.square_tol_px, land_height_m=self.land_height_m))
        if self.descent_gain_per_s is not None:  # an explicit k_z means a rate law
            descent = replace(descent, per_frame=False)
        return replace(base, x=merged(base.x, "xy"), y=merged(base.y, "xy"),
                       yaw=merged(base.yaw, "yaw"), descent=descent, **given(
                           max_xy_speed_mps=self.max_xy_speed_mps,
                           max_yaw_rate_radps=self.max_yaw_rate_radps,
                           height_scaled_gains=self.height_scaled_gains))

    def landing_config(self) -> LandingConfig:
        """The core's configuration."""
        # every LandingConfig field that is also a setting (the rest keep the core's default)
        names = [f.name for f in fields(LandingConfig)
                 if f.name != "preset" and f.name in type(self).model_fields]
        return LandingConfig(preset=self.gains(), **{n: getattr(self, n) for n in names})


def camera_settings(camera: Any) -> dict[str, Any]:
    """The controller settings that must match the vehicle's camera (a scenario's ``camera``).

    De-rotating by the attitude is right for a body-fixed camera only (the ``ideal`` scenario's
    stays level while the vehicle tilts); the camera's position on the body is where the vehicle
    centre is seen from. ``padland up`` and ``padland eval landing`` both take them from the
    scenario, unless the environment sets them.
    """
    return {"tilt_compensation": bool(camera.body_fixed),
            "camera_position_frd_m": tuple(float(v) for v in camera.lever_arm_frd_m)}


def camera_env(camera: Any) -> dict[str, str]:
    """:func:`camera_settings` as environment variables (those not in os.environ).

    As ``PADLAND_CONTROLLER_*``, and as ``PADLAND_GATEWAY_*`` for its LANDING_TARGET.
    """
    out = {}
    for name, value in camera_settings(camera).items():
        for service in ("CONTROLLER", "GATEWAY"):
            var = f"PADLAND_{service}_{name.upper()}"
            if var not in os.environ:
                out[var] = json.dumps(list(value) if isinstance(value, tuple) else value)
    return out


def pad_env(pad: Any) -> dict[str, str]:
    """The pad's side (a scenario's ``pad``) as the detector's and controller's env variables.

    ``PADLAND_{DETECTOR,CONTROLLER}_PAD_SIZE_M``, those not in os.environ. Both assume a 1 m
    pad unless told: the detector accepts only sizes near what that side gives at the
    vehicle's height (a 0.4 m pad in the sim was never accepted, and the landing ended 1.2 m
    off through the final action), and the controller takes the height from it.
    """
    return {f"PADLAND_{service}_PAD_SIZE_M": json.dumps(float(pad.size_m))
            for service in ("DETECTOR", "CONTROLLER")
            if f"PADLAND_{service}_PAD_SIZE_M" not in os.environ}


def pad_kwargs(pad: Any, service: str) -> dict[str, Any]:
    """:func:`pad_env` as ``service``'s keyword (``DETECTOR``, ``CONTROLLER``; in-process use)."""
    var = f"PADLAND_{service}_PAD_SIZE_M"
    return {"pad_size_m": float(pad.size_m)} if var in pad_env(pad) else {}


def camera_kwargs(camera: Any) -> dict[str, Any]:
    """:func:`camera_settings` without those the environment sets (for in-process use)."""
    return {name: value for name, value in camera_settings(camera).items()
            if f"PADLAND_CONTROLLER_{name.upper()}" not in os.environ}

