"""Simulator settings (env ``PADLAND_SIM_*``, YAML section ``sim``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from services.runtime.settings import ServiceSettings
from services.sim.scenario import Scenario, scenario


class SimSettings(ServiceSettings):
    """Everything the sim service is configured by. Units are in the names.

    The world (start, vehicle, camera, wind, latency, estimator, rangefinder, pad) is the
    scenario ``scenario`` (see :mod:`services.sim.scenario`) with ``scenario_overrides``
    applied, dotted keys such as ``{"wind.mean_mps": 5, "camera.width_px": 320}`` (env:
    ``PADLAND_SIM_SCENARIO_OVERRIDES`` as JSON). The vehicle starts disarmed on the ground at
    the NED origin (home, ground z = 0); ``seed`` draws the pad's offset and yaw, the start yaw,
    the ground texture and every noise.
    """

    model_config = SettingsConfigDict(env_prefix="PADLAND_SIM_", extra="forbid")
    section: ClassVar[str] = "sim"

    seed: int = Field(default=1, ge=0, lt=2**32)  # numpy's seed range
    pad_path: Path | None = None  # None: the bundled services/assets/pad.png
    scenario: str = "default"  # realistic (issue 6); "ideal" is the old level, noiseless sim
    scenario_overrides: dict[str, Any] = Field(default_factory=dict)

    home_lat_deg: float = Field(default=47.397742, ge=-90.0, le=90.0)
    home_lon_deg: float = Field(default=8.545594, ge=-180.0, le=180.0)
    home_alt_amsl_m: float = Field(default=488.0, ge=-500.0, le=9000.0)
    com_of_loss_t_s: float = Field(default=1.0, gt=0.0, le=60.0)
    com_disarm_land_s: float = Field(default=2.0, le=60.0)  # <= 0 disables
    com_disarm_prflt_s: float = Field(default=10.0, le=600.0)  # <= 0 disables
    takeoff_speed_mps: float = Field(default=1.5, gt=0.0, le=10.0)
    land_speed_mps: float = Field(default=0.7, gt=0.0, le=10.0)
    takeoff_alt_m: float = Field(default=2.5, gt=0.0, le=1000.0)
    rtl_return_alt_m: float = Field(default=30.0, gt=0.0, le=1000.0)  # PX4's RTL_RETURN_ALT
    rtl_descend_alt_m: float = Field(default=10.0, gt=0.0, le=1000.0)  # PX4's RTL_DESCEND_ALT
    position_rate_hz: float = Field(default=30.0, gt=0.0, le=1000.0)

    estimator_ready_s: float = Field(default=3.0, ge=0.0, le=600.0)  # arming refused before
    mavlink_connection: str = "udpout:127.0.0.1:14540"  # PX4 SITL's offboard-API link
    gcs_connection: str = "udpout:127.0.0.1:14550"  # PX4 SITL's GCS link; "" for none
    # "stand_in": the sim flies its own PX4 stand-in. "px4_sih": camera only, rendering the true
    # state a real PX4 SIH publishes as HIL_STATE_QUATERNION on hil_state_connection (19410+N).
    pose_source: Literal["stand_in", "px4_sih"] = "stand_in"
    hil_state_connection: str = "udpin:127.0.0.1:19410"
    lockstep: bool = True
    # [s] wall; a loaded 2-core machine held one answer past 1 s (seen twice on 2026-12-14), and a
    # timeout makes the run unrepeatable; a dead pipeline still only slows the sim down
    lockstep_timeout_s: float = Field(default=3.0, gt=0.0, le=600.0)
    # [s] wall; time stays at 0 up to this long waiting for padland's gateway to engage
    # lockstep (padland up sets 3 s: no frame in real time, the run repeats); 0: real time
    # until it engages, as any MAVLink client expects of a SITL
    lockstep_start_wait_s: float = Field(default=0.0, ge=0.0, le=600.0)
    # In lockstep, render frame k+1 while the pipeline works on frame k, when the scenario's
    # control latency is at least a frame period (no command of frame k can act before k+1's
    # instant, so k+1's pose does not depend on it); it is published after frame k's setpoint,
    # as without. False: render each frame only after the previous one's setpoint.
    lockstep_render_ahead: bool = True
    # Frames as JPEG of this quality (1-100; 0: raw, the default on one host): for a detector
    # on another machine (docs/deployment.md has the bandwidths measured).
    jpeg_quality: int = Field(default=0, ge=0, le=100)

    @field_validator("pad_path")
    @classmethod
    def _pad_path_is_file(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"pad image {str(value)!r} does not exist or is not a file")
        return value

    @model_validator(mode="after")
    def _scenario_exists(self) -> SimSettings:
        self.world_scenario()  # raises ValueError naming the bad name or key
        return self

    def world_scenario(self) -> Scenario:
        """The scenario these settings name, with their overrides.

        Raises:
            ValueError: for an unknown scenario name or key, or a bad value.
        """
        return scenario(self.scenario, self.scenario_overrides)

    @field_validator("mavlink_connection", "gcs_connection")
    @classmethod
    def _connection_has_kind(cls, value: str, info) -> str:  # noqa: ANN001
        if info.field_name == "gcs_connection" and value == "":
            return value
        if not value.startswith(("udpin:", "udpout:", "udp:", "tcp:", "tcpin:", "/dev/", "COM")):
            raise ValueError(f"{info.field_name} {value!r} must look like udpout:HOST:PORT, "
                             f"udpin:HOST:PORT, tcp:HOST:PORT or /dev/ttyUSB0,921600")
        return value

    @property
    def period_ms(self) -> int:
        """The camera (and sim step) period [ms]."""
        return self.world_scenario().camera.period_ms
