"""The simulated world: seeded placement, vehicle + PX4 stand-in, camera; one step per frame.

Pure core (no Zenoh, no settings, no I/O): the shell builds a :class:`World` from settings and
moves it along in sim time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas import GroundTruth, Header
from services.sim.camera_model import Renderer, corners_theta_rad, pad_corners_px, project
from services.sim.dynamics import Dynamics, DynamicsParams, VehicleState
from services.sim.px4 import Px4Params, Px4StandIn


@dataclass(frozen=True)
class Placement:
    """Where things are at the start. NED [m], yaw [rad]."""

    pad_position_ned_m: tuple[float, float, float]
    pad_yaw_rad: float
    vehicle_yaw_rad: float
    ground_seed: int


def place(seed: int, pad_offset_max_m: float, pad_north_east_m: tuple[float, float] | None = None,
          pad_yaw_rad: float | None = None, vehicle_yaw_rad: float | None = None) -> Placement:
    """Place the pad and the vehicle from ``seed``.

    Draws the pad's offset (uniform on the disc of radius ``pad_offset_max_m`` around the
    vehicle's start at the origin), the pad yaw and the vehicle yaw (uniform in [0, 2 pi)), and
    the ground texture seed, from ``seed``. Given values replace their draw; the draws are always
    made in the same order, so fixing one value leaves the others unchanged.
    """
    rng = np.random.default_rng(seed)
    radius = pad_offset_max_m * math.sqrt(float(rng.random()))
    bearing = 2 * math.pi * float(rng.random())
    drawn_pad_yaw = 2 * math.pi * float(rng.random())
    drawn_vehicle_yaw = 2 * math.pi * float(rng.random())
    ground_seed = int(rng.integers(0, 2**31 - 1))
    north, east = pad_north_east_m or (radius * math.cos(bearing), radius * math.sin(bearing))
    return Placement(
        pad_position_ned_m=(float(north), float(east), 0.0),
        pad_yaw_rad=drawn_pad_yaw if pad_yaw_rad is None else float(pad_yaw_rad),
        vehicle_yaw_rad=drawn_vehicle_yaw if vehicle_yaw_rad is None else float(vehicle_yaw_rad),
        ground_seed=ground_seed)


def _wrap_angle(a_rad: float) -> float:
    return (a_rad + math.pi) % (2 * math.pi) - math.pi


class World:
    """Vehicle, autopilot stand-in and camera, advanced together in sim time.

    Args:
        placement: the start.
        renderer: camera renderer (built with the pad image and ``placement.ground_seed``).
        dynamics_params: vehicle response.
        px4_params: autopilot behaviour.
    """

    def __init__(self, placement: Placement, renderer: Renderer,
                 dynamics_params: DynamicsParams | None = None,
                 px4_params: Px4Params | None = None) -> None:
        self.placement = placement
        self.renderer = renderer
        self.pad_position_ned_m = np.array(placement.pad_position_ned_m, dtype=float)
        params = dynamics_params or DynamicsParams()
        start = VehicleState(position_ned_m=np.array([0.0, 0.0, params.ground_z_m]),
                             yaw_rad=_wrap_angle(placement.vehicle_yaw_rad))
        self.px4 = Px4StandIn(Dynamics(params, start), px4_params)

    @property
    def state(self) -> VehicleState:
        """The vehicle's live state."""
        return self.px4.dynamics.state

    def advance_to(self, t_s: float) -> None:
        """Integrate the autopilot and vehicle to sim time ``t_s``."""
        self.px4.advance_to(t_s)

    def render(self) -> np.ndarray:
        """The camera image now, BGR uint8 (the renderer's buffer: copy to keep)."""
        s = self.state
        return self.renderer.render(s.position_ned_m, s.yaw_rad, self.pad_position_ned_m,
                                    self.placement.pad_yaw_rad)

    def ground_truth(self, header: Header) -> GroundTruth:
        """The truth for the frame rendered now (``header`` carries that frame's stamps)."""
        s, r = self.state, self.renderer
        corners = pad_corners_px(s.position_ned_m, s.yaw_rad, self.pad_position_ned_m,
                                 self.placement.pad_yaw_rad, r.pad_size_m, r.mounting, r.intrinsics)
        in_view = corners is not None and bool(
            np.all((corners[:, 0] >= 0) & (corners[:, 0] <= r.width_px)
                   & (corners[:, 1] >= 0) & (corners[:, 1] <= r.height_px)))
        centroid = theta = corner_list = None
        if corners is not None:
            c = project(self.pad_position_ned_m[None], s.position_ned_m, s.yaw_rad, r.mounting,
                        r.intrinsics)[0]
            centroid = (float(c[0]), float(c[1]))
            theta = corners_theta_rad(corners)
            corner_list = tuple((float(x), float(y)) for x, y in corners)
        ground_z = self.px4.dynamics.params.ground_z_m
        return GroundTruth(
            header=header,
            vehicle_position_ned_m=tuple(float(v) for v in s.position_ned_m),
            vehicle_velocity_ned_mps=tuple(float(v) for v in s.velocity_ned_mps),
            vehicle_yaw_rad=float(s.yaw_rad), height_agl_m=float(ground_z - s.position_ned_m[2]),
            on_ground=s.on_ground, armed=s.armed, flight_mode=self.px4.flight_mode,
            pad_position_ned_m=tuple(float(v) for v in self.pad_position_ned_m),
            pad_yaw_rad=_wrap_angle(self.placement.pad_yaw_rad), pad_size_m=r.pad_size_m,
            pad_in_view=in_view, pad_centroid_px=centroid, pad_theta_rad=theta,
            pad_corners_px=corner_list)
