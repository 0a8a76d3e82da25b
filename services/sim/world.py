"""The simulated world: seeded placement, vehicle + PX4 stand-in, wind, sensors, pad, camera.

Pure core (no Zenoh, no settings, no I/O): :func:`services.sim.scenario.build_world` builds a
:class:`World` from a scenario; the shell (or an in-process evaluation) moves it along in sim
time, one camera frame at a time.

The pad: its centre moves as the scenario says (static, constant velocity, or a circle around
its start, from ``motion_start_s``); it lies on a platform ``elevation_m`` above home ground
(exactly the pad's square; the vehicle lands on it when over it, and the rangefinder and
``height_agl_m`` measure to it). An occlusion hides ``occlusion_fraction`` of it for
``occlusion_duration_s``, from a fixed time or from when the vehicle first descends below a
height above the pad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from schemas import GroundTruth, Header
from services.sim.camera_effects import CameraEffects
from services.sim.camera_model import (
    Renderer,
    camera_pose,
    corners_theta_rad,
    pad_corners_px,
    project,
)
from services.sim.dynamics import Dynamics, DynamicsParams, VehicleState, WindField
from services.sim.px4 import Px4Params, Px4StandIn
from services.sim.sensors import Estimator, Rangefinder

if TYPE_CHECKING:
    from services.sim.scenario import PadConfig


@dataclass(frozen=True)
class Placement:
    """Where things are at the start. NED [m], yaw [rad]."""

    pad_position_ned_m: tuple[float, float, float]
    pad_yaw_rad: float
    vehicle_yaw_rad: float
    ground_seed: int


def place(seed: int, pad_offset_max_m: float, pad_north_east_m: tuple[float, float] | None = None,
          pad_yaw_rad: float | None = None, vehicle_yaw_rad: float | None = None,
          offset_min_m: float = 0.0, pad_elevation_m: float = 0.0) -> Placement:
    """Place the pad and the vehicle from ``seed``.

    Draws the pad's offset (uniform in area on the annulus ``offset_min_m`` .. ``pad_offset_max_m``
    around the vehicle's start at the origin), the pad yaw and the vehicle yaw (uniform in
    [0, 2 pi)), and the ground texture seed, from ``seed``. Given values replace their draw; the
    draws are always made in the same order, so fixing one value leaves the others unchanged.
    """
    rng = np.random.default_rng(seed)
    r_min2, r_max2 = offset_min_m**2, pad_offset_max_m**2
    radius = math.sqrt(r_min2 + (r_max2 - r_min2) * float(rng.random()))
    bearing = 2 * math.pi * float(rng.random())
    drawn_pad_yaw = 2 * math.pi * float(rng.random())
    drawn_vehicle_yaw = 2 * math.pi * float(rng.random())
    ground_seed = int(rng.integers(0, 2**31 - 1))
    north, east = pad_north_east_m or (radius * math.cos(bearing), radius * math.sin(bearing))
    return Placement(
        pad_position_ned_m=(float(north), float(east), -float(pad_elevation_m)),
        pad_yaw_rad=drawn_pad_yaw if pad_yaw_rad is None else float(pad_yaw_rad),
        vehicle_yaw_rad=drawn_vehicle_yaw if vehicle_yaw_rad is None else float(vehicle_yaw_rad),
        ground_seed=ground_seed)


def _wrap_angle(a_rad: float) -> float:
    return (a_rad + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Shot:
    """One camera frame.

    ``image`` is None when the frame was dropped; ``stamp_ns`` is the stamp it carries (capture
    time plus the camera's stamp error).
    """

    image: np.ndarray | None
    stamp_ns: int


class World:
    """Vehicle, autopilot stand-in, sensors, pad and camera, advanced together in sim time.

    Args:
        placement: the start.
        renderer: camera renderer (built with the pad image and ``placement.ground_seed``).
        dynamics_params: vehicle response.
        px4_params: autopilot behaviour (and the control latency).
        wind: the wind (default: still air).
        estimator: the autopilot's position estimate (default: the truth).
        rangefinder: a downward rangefinder (default: none).
        effects: the camera's effects (default: none).
        pad: pad motion and occlusion (default: static, never hidden).
    """

    def __init__(self, placement: Placement, renderer: Renderer,
                 dynamics_params: DynamicsParams | None = None,
                 px4_params: Px4Params | None = None, *, wind: WindField | None = None,
                 estimator: Estimator | None = None, rangefinder: Rangefinder | None = None,
                 effects: CameraEffects | None = None, pad: PadConfig | None = None) -> None:
        self.placement = placement
        self.renderer = renderer
        if pad is None:
            from services.sim.scenario import PadConfig  # scenario imports this module

            pad = PadConfig()
        self.pad = pad  # how the pad moves and when it is hidden
        self.effects = effects
        self.time_s = 0.0
        self._pad_start = np.array(placement.pad_position_ned_m, dtype=float)
        self.pad_position_ned_m = self._pad_start.copy()
        params = dynamics_params or DynamicsParams()
        self.ground_z_m = params.ground_z_m
        start = VehicleState(position_ned_m=np.array([0.0, 0.0, params.ground_z_m]),
                             yaw_rad=_wrap_angle(placement.vehicle_yaw_rad))
        terrain = self.surface_z_m if self.pad_elevated else None
        if rangefinder is not None:
            rangefinder.surface_z = self.surface_z_m
        self.px4 = Px4StandIn(Dynamics(params, start, wind=wind, terrain=terrain), px4_params,
                              estimator=estimator, rangefinder=rangefinder)
        self._occlusion_from_s = self.pad.occlusion_start_s
        self._armed_above_trigger = False

    @property
    def state(self) -> VehicleState:
        """The vehicle's live state."""
        return self.px4.dynamics.state

    @property
    def intrinsics(self):  # noqa: ANN201 (schemas.CameraIntrinsics)
        """The intrinsics the frames carry (with the lens distortion)."""
        return self.renderer.intrinsics

    @property
    def pad_elevated(self) -> bool:
        """Whether the pad lies on a platform above the ground."""
        return float(self._pad_start[2]) < self.ground_z_m

    def _over_pad(self, north_m: float, east_m: float) -> bool:
        c, s = math.cos(self.placement.pad_yaw_rad), math.sin(self.placement.pad_yaw_rad)
        dn, de = north_m - self.pad_position_ned_m[0], east_m - self.pad_position_ned_m[1]
        half = self.renderer.pad_size_m / 2.0
        return abs(c * dn + s * de) <= half and abs(-s * dn + c * de) <= half

    def surface_z_m(self, north_m: float, east_m: float) -> float:
        """NED down coordinate of what is at (north, east): the platform top or the ground [m]."""
        if self.pad_elevated and self._over_pad(north_m, east_m):
            return float(self.pad_position_ned_m[2])
        return self.ground_z_m

    def pad_position_at(self, t_s: float) -> np.ndarray:
        """The pad centre at sim time ``t_s``, NED (3,) [m]."""
        b = self.pad
        moving_s = max(t_s - b.motion_start_s, 0.0)
        if b.motion == "linear":
            return self._pad_start + moving_s * np.array([*b.velocity_ne_mps, 0.0])
        if b.motion == "circle":
            angle = b.circle_speed_mps * moving_s / b.circle_radius_m
            offset = b.circle_radius_m * np.array([math.cos(angle) - 1.0, math.sin(angle), 0.0])
            return self._pad_start + offset
        return self._pad_start.copy()

    def pad_visible_fraction(self) -> float:
        """Fraction of the pad's area not occluded now."""
        start, b = self._occlusion_from_s, self.pad
        if start is None or b.occlusion_duration_s <= 0:
            return 1.0
        if start <= self.time_s < start + b.occlusion_duration_s:
            return 1.0 - b.occlusion_fraction
        return 1.0

    def advance_to(self, t_s: float) -> None:
        """Integrate the autopilot and vehicle to sim time ``t_s``; move the pad."""
        self.px4.advance_to(t_s)
        self.time_s = t_s
        self.pad_position_ned_m = self.pad_position_at(t_s)
        trigger = self.pad.occlusion_below_height_m
        if trigger is not None and self._occlusion_from_s is None:
            above_pad_m = float(self.pad_position_ned_m[2] - self.state.position_ned_m[2])
            if above_pad_m > trigger:
                self._armed_above_trigger = True
            elif self._armed_above_trigger:
                self._occlusion_from_s = t_s

    def _blur_px(self) -> tuple[float, float]:
        """Image motion of the principal point's scene point over the exposure [px]."""
        exposure = self.effects.config.exposure_s if self.effects is not None else 0.0
        s, r = self.state, self.renderer
        if exposure <= 0 or s.on_ground:
            return 0.0, 0.0
        k = r.intrinsics
        # The ground point at the principal point now, seen from the pose exposure_s earlier.
        pos, yaw, roll, pitch = s.position_ned_m, s.yaw_rad, s.roll_rad, s.pitch_rad
        height = max(self.surface_z_m(pos[0], pos[1]) - pos[2], 0.05)
        r_cn, centre = camera_pose(pos, yaw, r.mounting, roll, pitch)
        ray = r_cn.T @ np.array([0.0, 0.0, 1.0])
        if ray[2] <= 1e-3:
            return 0.0, 0.0
        point = centre + ray * height / ray[2]
        before = project(point[None], pos - s.velocity_ned_mps * exposure,
                         yaw - s.yaw_rate_radps * exposure, r.mounting, k,
                         roll - s.roll_rate_radps * exposure,
                         pitch - s.pitch_rate_radps * exposure)[0]
        return float(k.cx_px - before[0]), float(k.cy_px - before[1])

    def render(self) -> np.ndarray:
        """The camera image now, BGR uint8 (a buffer of the renderer or effects: copy to keep)."""
        s = self.state
        image = self.renderer.render(s.position_ned_m, s.yaw_rad, self.pad_position_ned_m,
                                     self.placement.pad_yaw_rad, s.roll_rad, s.pitch_rad,
                                     ground_z_m=self.ground_z_m,
                                     pad_visible_fraction=self.pad_visible_fraction())
        if self.effects is None:
            return image
        return self.effects.apply(image, self.time_s, self._blur_px())

    def shoot(self, t_ns: int) -> Shot:
        """The frame captured now (call after ``advance_to(t_ns / 1e9)``).

        Decides whether it is dropped and the stamp it carries (capture time + stamp error).
        """
        if self.effects is None:
            return Shot(self.render(), t_ns)
        stamp_ns = max(t_ns + self.effects.stamp_error_ns(), 0)
        if self.effects.dropped():
            return Shot(None, stamp_ns)
        return Shot(self.render(), stamp_ns)

    def height_agl_m(self) -> float:
        """The vehicle's height above what is below it (ground or the pad's platform) [m]."""
        p = self.state.position_ned_m
        return float(self.surface_z_m(p[0], p[1]) - p[2])

    def ground_truth(self, header: Header) -> GroundTruth:
        """The truth for the frame rendered now (``header`` carries that frame's stamps).

        ``pad_in_view``: the whole pad is inside the image and not wholly occluded.
        """
        s, r = self.state, self.renderer
        visible = self.pad_visible_fraction()
        corners = pad_corners_px(s.position_ned_m, s.yaw_rad, self.pad_position_ned_m,
                                 self.placement.pad_yaw_rad, r.pad_size_m, r.mounting, r.intrinsics,
                                 s.roll_rad, s.pitch_rad)
        in_view = corners is not None and visible > 0 and bool(
            np.all((corners[:, 0] >= 0) & (corners[:, 0] <= r.width_px)
                   & (corners[:, 1] >= 0) & (corners[:, 1] <= r.height_px)))
        centroid = theta = corner_list = None
        if corners is not None:
            c = project(self.pad_position_ned_m[None], s.position_ned_m, s.yaw_rad, r.mounting,
                        r.intrinsics, s.roll_rad, s.pitch_rad)[0]
            centroid = (float(c[0]), float(c[1]))
            theta = corners_theta_rad(corners)
            corner_list = tuple((float(x), float(y)) for x, y in corners)
        return GroundTruth(
            header=header,
            vehicle_position_ned_m=tuple(float(v) for v in s.position_ned_m),
            vehicle_velocity_ned_mps=tuple(float(v) for v in s.velocity_ned_mps),
            vehicle_yaw_rad=float(s.yaw_rad), height_agl_m=self.height_agl_m(),
            on_ground=s.on_ground, armed=s.armed, flight_mode=self.px4.flight_mode,
            pad_position_ned_m=tuple(float(v) for v in self.pad_position_ned_m),
            pad_yaw_rad=_wrap_angle(self.placement.pad_yaw_rad), pad_size_m=r.pad_size_m,
            pad_in_view=in_view, pad_centroid_px=centroid, pad_theta_rad=theta,
            pad_corners_px=corner_list, vehicle_roll_rad=float(s.roll_rad),
            vehicle_pitch_rad=float(s.pitch_rad), pad_visible_fraction=visible)
