"""Scenarios: one typed description of the simulated world, named or overridden by dotted keys.

Pure core (no Zenoh, no settings, no I/O). ``padland up --scenario NAME`` (through the sim's
settings ``PADLAND_SIM_SCENARIO``), ``padland eval landing`` (in-process) and the tests all build
the world from a :class:`Scenario` with :func:`build_world`, so a number measured in one is
reproducible in the others.

A scenario has sections; every field has a unit in its name and a realistic default (the
``default`` scenario is all defaults). ``ideal`` is the sim as it was before scenarios: nadir
camera that ignores tilt, no control latency, perfect telemetry, no wind, no camera effects.

- ``start``: the vehicle starts disarmed on the ground at home (the NED origin); the gateway takes
  off to ``height_m``. The pad lies at a seeded horizontal offset from home with
  ``offset_min_m <= |offset| <= offset_max_m`` (uniform in area) unless ``offset_ne_m`` fixes it;
  pad and vehicle yaw are seeded unless fixed.
- ``vehicle``: :class:`services.sim.dynamics.DynamicsParams` (attitude, drag, velocity loop).
- ``camera``: geometry and mounting (:mod:`.camera_model`), image effects
  (:mod:`.camera_effects`).
- ``wind``: mean wind and Dryden turbulence (:mod:`.wind`).
- ``latency``: ``control_s``, the pipeline latency: the command derived from the frame stamped t
  acts no earlier than t + ``control_s`` (:mod:`.px4`, lockstep and real time alike).
- ``estimator``: what LOCAL_POSITION_NED reports and the autopilot holds (:mod:`.sensors`).
- ``rangefinder``: the downward DISTANCE_SENSOR (:mod:`.sensors`).
- ``pad``: size, platform elevation, motion, occlusion (:mod:`.world`).

:func:`scenario` returns a named scenario with ``{"section.field": value}`` overrides applied;
unknown names, sections or fields, and values of the wrong type, raise one-line ValueErrors.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from schemas import CameraIntrinsics
from services.sim.camera_effects import CameraEffects
from services.sim.camera_model import Mounting, Renderer, make_intrinsics
from services.sim.dynamics import DynamicsParams
from services.sim.px4 import Px4Params
from services.sim.sensors import Estimator, Rangefinder
from services.sim.wind import Wind
from services.sim.world import World, place

Axis = Literal["forward", "back", "left", "right"]
PadMotion = Literal["static", "linear", "circle"]


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def _finite(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        _check(value is None or math.isfinite(value), f"{name} must be finite, got {value!r}")


@dataclass(frozen=True)
class StartConfig:
    """Start conditions.

    Attributes:
        height_m: height above home the vehicle takes off to before the landing starts [m].
        offset_min_m, offset_max_m: the pad's seeded horizontal distance from home [m] (uniform
            in area on the annulus). At 3.5 m the default camera sees about +-5.4 m x +-4.1 m.
        offset_ne_m: fixed (north, east) offset of the pad [m] instead of the draw.
        vehicle_yaw_rad, pad_yaw_rad: fixed yaws [rad] instead of uniform draws in [0, 2 pi).
    """

    height_m: float = 3.5
    offset_min_m: float = 0.0
    offset_max_m: float = 1.5
    offset_ne_m: tuple[float, float] | None = None
    vehicle_yaw_rad: float | None = None
    pad_yaw_rad: float | None = None

    def __post_init__(self) -> None:
        _finite(self, "height_m", "offset_min_m", "offset_max_m", "vehicle_yaw_rad",
                "pad_yaw_rad")
        _check(0.5 <= self.height_m <= 1000.0, f"start.height_m must be in [0.5, 1000], got "
               f"{self.height_m!r}")
        _check(0.0 <= self.offset_min_m <= self.offset_max_m <= 1000.0,
               f"need 0 <= start.offset_min_m <= start.offset_max_m <= 1000, got "
               f"{self.offset_min_m!r}, {self.offset_max_m!r}")
        _check(self.offset_ne_m is None or (len(self.offset_ne_m) == 2 and all(
            math.isfinite(v) for v in self.offset_ne_m)),
            f"start.offset_ne_m must be two finite numbers or None, got {self.offset_ne_m!r}")


@dataclass(frozen=True)
class VehicleConfig:
    """Vehicle response (see :class:`services.sim.dynamics.DynamicsParams` for the model).

    Attributes:
        tau_xy_s, tau_z_s, tau_yaw_s: velocity loop time constants (1 / P gain) [s].
        vel_i_gain_1ps2: velocity loop integral gain (PX4 MPC_XY_VEL_I_ACC) [1/s^2].
        attitude_tau_s: roll/pitch first-order response time constant [s]; 0 = instantaneous.
        max_tilt_deg: tilt limit (PX4 MPC_TILTMAX_AIR) [deg].
        drag_linear_1ps: rotor drag per unit airspeed and mass [1/s].
        drag_quadratic_1pm: body drag per airspeed squared and mass [1/m].
        max_speed_xy_mps, max_speed_up_mps, max_speed_down_mps: velocity limits [m/s].
    """

    tau_xy_s: float = 0.35
    tau_z_s: float = 0.3
    tau_yaw_s: float = 0.25
    vel_i_gain_1ps2: float = 0.4
    attitude_tau_s: float = 0.12
    max_tilt_deg: float = 35.0
    drag_linear_1ps: float = 0.3
    drag_quadratic_1pm: float = 0.02
    max_speed_xy_mps: float = 12.0
    max_speed_up_mps: float = 3.0
    max_speed_down_mps: float = 3.0

    def __post_init__(self) -> None:
        for name in ("tau_xy_s", "tau_z_s", "tau_yaw_s", "max_speed_xy_mps", "max_speed_up_mps",
                     "max_speed_down_mps"):
            value = getattr(self, name)
            _check(math.isfinite(value) and value > 0, f"vehicle.{name} must be > 0, got "
                   f"{value!r}")
        for name in ("vel_i_gain_1ps2", "attitude_tau_s", "drag_linear_1ps", "drag_quadratic_1pm"):
            value = getattr(self, name)
            _check(math.isfinite(value) and value >= 0, f"vehicle.{name} must be >= 0, got "
                   f"{value!r}")
        _check(0 < self.max_tilt_deg < 90, f"vehicle.max_tilt_deg must be in (0, 90), got "
               f"{self.max_tilt_deg!r}")


@dataclass(frozen=True)
class CameraConfig:
    """Camera geometry, mounting and image effects.

    Attributes:
        width_px, height_px, hfov_rad, rate_hz: the pinhole camera and its frame rate.
        image_x_axis, image_y_axis: body axes the image x / y axes point along when level.
        body_fixed: True: rigidly on the body, the view tilts with the vehicle; False: an ideal
            gimbal that always looks straight down (yaw follows the vehicle).
        mount_roll_deg, mount_pitch_deg, mount_yaw_deg: extra rotation of the camera from its
            nadir mounting (about body x, y, z in that order, FRD) [deg].
        lever_arm_frd_m: camera position in the body frame (forward, right, down) [m].
        distortion: OpenCV radial-tangential (k1, k2, p1, p2, k3); () = none. Carried in
            the frames' intrinsics.
        exposure_s: exposure time: motion blur from the image motion over it [s]; 0 = none.
        illumination: scene light relative to a nominal day (1.0); low light is e.g. 0.1.
        illumination_variation: relative amplitude of a slow sinusoidal light change (clouds).
        illumination_period_s: period of that change [s].
        gain: camera gain applied to the signal (and its noise) [x].
        gamma: output gamma: value = signal ** (1 / gamma) (1.0 = linear, as the pad texture).
        read_noise: read noise, standard deviation in grey levels at gain 1 (of 255).
        full_well: signal electrons at full scale (shot noise: sqrt(electrons)); 0 = no shot
            noise.
        drop_probability: probability that a frame is not delivered.
        stamp_jitter_s: standard deviation of the frame stamp's error [s] (bounded to +-3 sigma).
    """

    width_px: int = 640
    height_px: int = 480
    hfov_rad: float = 2.0
    rate_hz: float = 20.0
    image_x_axis: Axis = "right"
    image_y_axis: Axis = "back"
    body_fixed: bool = True
    mount_roll_deg: float = 0.0
    mount_pitch_deg: float = 0.0
    mount_yaw_deg: float = 0.0
    lever_arm_frd_m: tuple[float, float, float] = (0.05, 0.0, 0.05)
    distortion: tuple[float, ...] = (-0.03, 0.0, 0.0, 0.0, 0.0)
    exposure_s: float = 0.008
    illumination: float = 1.0
    illumination_variation: float = 0.1
    illumination_period_s: float = 20.0
    gain: float = 1.0
    gamma: float = 1.0
    read_noise: float = 2.0
    full_well: float = 6000.0
    drop_probability: float = 0.01
    stamp_jitter_s: float = 0.001

    def __post_init__(self) -> None:
        _check(16 <= self.width_px <= 8192 and 16 <= self.height_px <= 8192,
               f"camera size must be 16..8192 px, got {self.width_px!r}x{self.height_px!r}")
        _check(0 < self.hfov_rad < math.pi, f"camera.hfov_rad must be in (0, pi), got "
               f"{self.hfov_rad!r}")
        period_ms = 1000.0 / self.rate_hz if self.rate_hz > 0 else math.nan
        _check(math.isfinite(period_ms) and abs(period_ms - round(period_ms)) < 1e-9
               and round(period_ms) >= 1,
               f"camera.rate_hz={self.rate_hz!r} must give a whole number of ms per frame "
               f"(lockstep matches time_boot_ms), e.g. 20, 25, 50")
        _finite(self, "mount_roll_deg", "mount_pitch_deg", "mount_yaw_deg", "exposure_s",
                "illumination", "gain", "gamma", "read_noise", "full_well")
        _check(len(self.lever_arm_frd_m) == 3, "camera.lever_arm_frd_m needs 3 numbers")
        _check(len(self.distortion) in CameraIntrinsics.DISTORTION_COUNTS,
               f"camera.distortion needs 0, 4, 5 or 8 coefficients (OpenCV order), got "
               f"{len(self.distortion)}")
        for name in ("exposure_s", "illumination", "read_noise", "full_well",
                     "stamp_jitter_s"):
            _check(getattr(self, name) >= 0, f"camera.{name} must be >= 0")
        _check(self.gain > 0 and self.gamma > 0, "camera.gain and camera.gamma must be > 0")
        _check(0 <= self.illumination_variation < 1, "camera.illumination_variation must be "
               "in [0, 1)")
        _check(self.illumination_period_s > 0, "camera.illumination_period_s must be > 0")
        _check(0 <= self.drop_probability < 1, "camera.drop_probability must be in [0, 1)")

    @property
    def period_ms(self) -> int:
        """Frame (and sim step) period [ms]."""
        return round(1000.0 / self.rate_hz)


@dataclass(frozen=True)
class WindConfig:
    """Wind: a mean wind plus Dryden turbulence (MIL-F-8785C low altitude), see :mod:`.wind`.

    Attributes:
        mean_mps: mean wind speed [m/s].
        from_deg: direction the wind blows from, clockwise from north [deg].
        turbulence_w20_mps: MIL-F-8785C W20, wind speed at 20 ft that sets the turbulence
            intensity (sigma_w = 0.1 W20); 0 = no gusts.
        reference_height_m: height the turbulence scales are evaluated at (>= 3 m, 10 ft) [m].
    """

    mean_mps: float = 1.0
    from_deg: float = 270.0
    turbulence_w20_mps: float = 1.0
    reference_height_m: float = 5.0

    def __post_init__(self) -> None:
        _finite(self, "mean_mps", "from_deg", "turbulence_w20_mps", "reference_height_m")
        _check(0 <= self.mean_mps <= 30, f"wind.mean_mps must be in [0, 30], got "
               f"{self.mean_mps!r}")
        _check(0 <= self.turbulence_w20_mps <= 30, "wind.turbulence_w20_mps must be in [0, 30]")
        _check(self.reference_height_m > 0, "wind.reference_height_m must be > 0")


@dataclass(frozen=True)
class LatencyConfig:
    """Control latency: ``control_s`` from a frame's stamp until its command can act [s]."""

    control_s: float = 0.1

    def __post_init__(self) -> None:
        _check(math.isfinite(self.control_s) and 0 <= self.control_s <= 5,
               f"latency.control_s must be in [0, 5], got {self.control_s!r}")


@dataclass(frozen=True)
class EstimatorConfig:
    """The autopilot's position estimate (an EKF is not ground truth).

    Attributes:
        latency_s: age of the state LOCAL_POSITION_NED reports [s].
        position_noise_m: white noise on reported positions (per axis, 1 sigma) [m].
        velocity_noise_mps: white noise on reported velocities [m/s].
        drift_xy_m_per_sqrt_s: horizontal random-walk drift of the estimate [m/sqrt(s)]; the
            autopilot holds (LOITER, AUTO.LAND) the drifting estimate.
        drift_z_m_per_sqrt_s: vertical random-walk drift [m/sqrt(s)].
        velocity_bias_mps: standard deviation of a horizontal velocity error of the estimate, a
            first-order Gauss-Markov process per axis [m/s]. The autopilot flies its estimated
            velocity, so the true velocity is the setpoint minus this error, in every mode, and
            the estimated position runs away from the truth with it.
        velocity_bias_tau_s: its correlation time [s].
    """

    latency_s: float = 0.05
    position_noise_m: float = 0.02
    velocity_noise_mps: float = 0.03
    drift_xy_m_per_sqrt_s: float = 0.02
    drift_z_m_per_sqrt_s: float = 0.01
    velocity_bias_mps: float = 0.0
    velocity_bias_tau_s: float = 3.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            _check(math.isfinite(value) and value >= 0, f"estimator.{f.name} must be >= 0, "
                   f"got {value!r}")
        _check(self.latency_s <= 2.0, "estimator.latency_s must be <= 2")
        _check(self.velocity_bias_tau_s > 0, "estimator.velocity_bias_tau_s must be > 0")


@dataclass(frozen=True)
class RangefinderConfig:
    """A downward rangefinder (DISTANCE_SENSOR), e.g. a small lidar.

    Attributes:
        enabled: whether the vehicle has one.
        noise_m: white noise on the distance (1 sigma) [m].
        min_m, max_m: range limits; readings outside are reported invalid [m].
        rate_hz: DISTANCE_SENSOR rate [Hz].
    """

    enabled: bool = True
    noise_m: float = 0.02
    min_m: float = 0.1
    max_m: float = 12.0
    rate_hz: float = 20.0

    def __post_init__(self) -> None:
        _finite(self, "noise_m", "min_m", "max_m", "rate_hz")
        _check(self.noise_m >= 0 and 0 <= self.min_m < self.max_m <= 600,
               f"need rangefinder.noise_m >= 0 and 0 <= min_m < max_m <= 600, got "
               f"{self.noise_m!r}, {self.min_m!r}, {self.max_m!r}")
        _check(self.rate_hz > 0, "rangefinder.rate_hz must be > 0")


@dataclass(frozen=True)
class PadConfig:
    """The landing pad.

    Attributes:
        size_m: side of the square pad [m].
        elevation_m: height of the platform the pad lies on above home ground [m]; the platform
            is exactly the pad's square (its sides are not drawn).
        motion: "static", "linear" (``velocity_ne_mps``) or "circle" (``circle_radius_m`` at
            ``circle_speed_mps``, counter-clockwise seen from above, centred on the start).
        motion_start_s: sim time the motion starts at [s].
        occlusion_start_s: sim time an occlusion starts at [s]; None = use the height trigger.
        occlusion_below_height_m: the occlusion starts when the vehicle, having climbed above
            it, first descends below this height above the pad [m]; None = no trigger.
        occlusion_duration_s: how long the pad is occluded [s]; 0 = never.
        occlusion_fraction: fraction of the pad's area hidden (a band across the texture's x
            axis); 1.0 hides it all.
    """

    size_m: float = 1.0
    elevation_m: float = 0.0
    motion: PadMotion = "static"
    velocity_ne_mps: tuple[float, float] = (0.0, 0.0)
    circle_radius_m: float = 1.0
    circle_speed_mps: float = 0.3
    motion_start_s: float = 0.0
    occlusion_start_s: float | None = None
    occlusion_below_height_m: float | None = None
    occlusion_duration_s: float = 0.0
    occlusion_fraction: float = 1.0

    def __post_init__(self) -> None:
        _finite(self, "size_m", "elevation_m", "circle_radius_m", "circle_speed_mps",
                "motion_start_s", "occlusion_start_s", "occlusion_below_height_m",
                "occlusion_duration_s", "occlusion_fraction")
        _check(0 < self.size_m <= 50, f"pad.size_m must be in (0, 50], got {self.size_m!r}")
        _check(0 <= self.elevation_m <= 100, f"pad.elevation_m must be in [0, 100], got "
               f"{self.elevation_m!r}")
        _check(len(self.velocity_ne_mps) == 2, "pad.velocity_ne_mps needs 2 numbers")
        _check(self.circle_radius_m > 0, "pad.circle_radius_m must be > 0")
        _check(self.occlusion_duration_s >= 0 and 0 < self.occlusion_fraction <= 1,
               "need pad.occlusion_duration_s >= 0 and 0 < pad.occlusion_fraction <= 1")


@dataclass(frozen=True)
class Scenario:
    """Everything that makes one simulated world (see the module docstring)."""

    name: str = "default"
    start: StartConfig = field(default_factory=StartConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    latency: LatencyConfig = field(default_factory=LatencyConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    rangefinder: RangefinderConfig = field(default_factory=RangefinderConfig)
    pad: PadConfig = field(default_factory=PadConfig)


def _ideal() -> Scenario:
    return Scenario(
        name="ideal",
        start=StartConfig(height_m=4.0),
        vehicle=VehicleConfig(vel_i_gain_1ps2=0.0, attitude_tau_s=0.0, max_tilt_deg=89.0,
                              drag_linear_1ps=0.0, drag_quadratic_1pm=0.0),
        camera=CameraConfig(body_fixed=False, lever_arm_frd_m=(0.0, 0.0, 0.0), distortion=(),
                            exposure_s=0.0, illumination_variation=0.0, read_noise=0.0,
                            full_well=0.0, drop_probability=0.0, stamp_jitter_s=0.0),
        wind=WindConfig(mean_mps=0.0, turbulence_w20_mps=0.0),
        latency=LatencyConfig(control_s=0.0),
        estimator=EstimatorConfig(0.0, 0.0, 0.0, 0.0, 0.0),
        rangefinder=RangefinderConfig(enabled=False))


SCENARIOS: dict[str, Scenario] = {
    "ideal": _ideal(),
    "default": Scenario(),
    "windy": Scenario(name="windy", wind=WindConfig(mean_mps=3.0, turbulence_w20_mps=3.0)),
    "low-light": Scenario(name="low-light", camera=CameraConfig(
        illumination=0.08, gain=8.0, exposure_s=0.03, illumination_variation=0.2)),
    "occluded": Scenario(name="occluded", pad=PadConfig(
        occlusion_below_height_m=2.0, occlusion_duration_s=2.0, occlusion_fraction=1.0)),
    "moving": Scenario(name="moving", pad=PadConfig(motion="linear",
                                                    velocity_ne_mps=(0.3, 0.0))),
    "far-start": Scenario(name="far-start", start=StartConfig(offset_min_m=4.0,
                                                              offset_max_m=6.5)),
    "elevated-pad": Scenario(name="elevated-pad", pad=PadConfig(elevation_m=0.8)),
    # PX4 SIH's EKF as recorded here (two OFFBOARD landings, LOCAL_POSITION_NED against SIH's
    # true state): horizontal velocity error 0.12-0.30 m/s std per axis, autocorrelation 0.8 at
    # 1-2 s and 0.3-0.5 at 4 s; position error 0.08-0.18 m std.
    "sih-estimator": Scenario(name="sih-estimator", estimator=EstimatorConfig(
        velocity_bias_mps=0.25, velocity_bias_tau_s=3.0)),
}
"""The named scenarios: ``ideal`` (the old sim), ``default`` (realistic), and harder ones."""


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """``value`` as the field type ``annotation`` (from a dataclass's resolved hints)."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, arg, key)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError(errors[0] if errors else f"{key}: bad value {value!r}")
    if origin is Literal:
        if value not in args:
            raise ValueError(f"{key} must be one of {list(args)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ValueError(f"{key} must be a list of numbers, got {value!r}")
        item = args[0] if args else float
        if len(args) != 2 or args[1] is not Ellipsis:
            if len(value) != len(args):
                raise ValueError(f"{key} needs {len(args)} numbers, got {value!r}")
            return tuple(_coerce(v, a, key) for v, a in zip(value, args, strict=True))
        return tuple(_coerce(v, item, key) for v in value)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{key} must be true or false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key} must be an integer, got {value!r}")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{key} must be a number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ValueError(f"{key} must be a string, got {value!r}")
        return value
    raise ValueError(f"{key}: cannot set a field of type {annotation!r}")


def override(base: Scenario, overrides: dict[str, Any]) -> Scenario:
    """``base`` with ``{"section.field": value}`` replaced (values are type-checked).

    Raises:
        ValueError: for an unknown section or field, a bad value, or a value out of range.
    """
    sections = {f.name: f for f in dataclasses.fields(Scenario) if f.name != "name"}
    changes: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        section, _, name = key.partition(".")
        if section not in sections or not name:
            raise ValueError(f"unknown scenario key {key!r}: use section.field with section one "
                             f"of {sorted(sections)}")
        cls = type(getattr(base, section))
        hints = typing.get_type_hints(cls)
        if name not in hints:
            raise ValueError(f"unknown scenario key {key!r}: {section} has "
                             f"{', '.join(sorted(hints))}")
        changes.setdefault(section, {})[name] = _coerce(value, hints[name], key)
    replaced = {}
    for section, fields in changes.items():
        try:
            replaced[section] = dataclasses.replace(getattr(base, section), **fields)
        except ValueError as exc:
            raise ValueError(f"scenario {base.name!r}: {exc}") from None
    return dataclasses.replace(base, **replaced)


def scenario(name: str, overrides: dict[str, Any] | None = None) -> Scenario:
    """The named scenario with dotted-key overrides.

    For example ``scenario("windy", {"wind.mean_mps": 5})``.

    Raises:
        ValueError: for an unknown name or key, or a bad value.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    return override(SCENARIOS[name], overrides or {})


def build_world(scn: Scenario, pad_image: np.ndarray, seed: int,
                px4_params: Px4Params | None = None) -> World:
    """The world ``scn`` describes, with every random draw made from ``seed``.

    Pure (no MAVLink socket, no Zenoh): the shell and the in-process evaluation both call it.

    Args:
        scn: the scenario.
        pad_image: the pad texture, BGR uint8 (H, W, 3).
        seed: seeds the placement, ground texture, wind, estimator, rangefinder, camera effects.
        px4_params: the autopilot's parameters (default :class:`Px4Params`); its
            ``control_latency_s`` is taken from ``scn.latency``.
    """
    seeds = np.random.SeedSequence(seed).spawn(5)
    s, cam, pad = scn.start, scn.camera, scn.pad
    placement = place(seed, s.offset_max_m, s.offset_ne_m, s.pad_yaw_rad, s.vehicle_yaw_rad,
                      offset_min_m=s.offset_min_m, pad_elevation_m=pad.elevation_m)
    intrinsics = make_intrinsics(cam.width_px, cam.height_px, cam.hfov_rad, cam.distortion)
    mounting = Mounting(cam.image_x_axis, cam.image_y_axis, body_fixed=cam.body_fixed,
                        roll_deg=cam.mount_roll_deg, pitch_deg=cam.mount_pitch_deg,
                        yaw_deg=cam.mount_yaw_deg, lever_arm_frd_m=cam.lever_arm_frd_m)
    renderer = Renderer(pad_image, pad.size_m, placement.ground_seed, mounting, intrinsics,
                        cam.width_px, cam.height_px)
    v = scn.vehicle
    dynamics = DynamicsParams(
        tau_xy_s=v.tau_xy_s, tau_z_s=v.tau_z_s, tau_yaw_s=v.tau_yaw_s,
        max_speed_xy_mps=v.max_speed_xy_mps, max_speed_up_mps=v.max_speed_up_mps,
        max_speed_down_mps=v.max_speed_down_mps, vel_i_gain_1ps2=v.vel_i_gain_1ps2,
        attitude_tau_s=v.attitude_tau_s, max_tilt_rad=math.radians(v.max_tilt_deg),
        drag_linear_1ps=v.drag_linear_1ps, drag_quadratic_1pm=v.drag_quadratic_1pm)
    px4 = dataclasses.replace(px4_params or Px4Params(), control_latency_s=scn.latency.control_s)
    rangefinder = Rangefinder(scn.rangefinder, seeds[2]) if scn.rangefinder.enabled else None
    return World(placement, renderer, dynamics, px4, wind=Wind(scn.wind, seeds[0]),
                 estimator=Estimator(scn.estimator, seeds[1]), rangefinder=rangefinder,
                 effects=CameraEffects(cam, cam.width_px, cam.height_px, seeds[3]),
                 pad=pad)
