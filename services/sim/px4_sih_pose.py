"""The true pose of a real PX4 SIH vehicle, from the HIL_STATE_QUATERNION it publishes.

Pure: pymavlink messages in, local NED pose out. PX4's SIH simulator sends the true vehicle state
as HIL_STATE_QUATERNION on its display link (UDP 19410 + instance; ``/work/shared/PX4-SITL.md``;
``src/modules/simulation/simulator_sih/sih.cpp``, ``send_hil_state_quaternion``): ``lat``/``lon``
[1e-7 deg], ``alt`` [mm AMSL], ``vx``/``vy``/``vz`` [cm/s NED], the attitude quaternion [w, x, y, z]
and ``time_usec`` — left 0 by SIH (seen here), so PX4's clock is taken from the
HIL_ACTUATOR_CONTROLS it sends on the same link (``time_usec`` = PX4's boot time, ~124/s). The
first state is the origin: the vehicle starts on the ground there, like the stand-in's world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.sim.px4_streams import euler_from_quaternion

EARTH_RADIUS_M = 6_378_137.0


@dataclass(frozen=True)
class TruePose:
    """One true state in the sim's local NED frame (origin: the first state)."""

    time_ns: int  # PX4's clock
    position_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray
    yaw_rad: float
    roll_rad: float = 0.0
    pitch_rad: float = 0.0


class HilStatePose:
    """Converts HIL_STATE_QUATERNION to :class:`TruePose` relative to the first one."""

    def __init__(self) -> None:
        self.origin: tuple[float, float, float] | None = None  # lat, lon [deg], alt [m]
        self.time_ns = 0  # PX4's clock, from the newest message that carries it

    def update(self, msg) -> TruePose | None:  # noqa: ANN001 (a pymavlink message)
        """The pose in ``msg`` (None if it is not a HIL_STATE_QUATERNION)."""
        kind = msg.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS" and msg.time_usec:
            self.time_ns = max(self.time_ns, int(msg.time_usec) * 1000)
        if kind != "HIL_STATE_QUATERNION":
            return None
        if msg.time_usec:
            self.time_ns = max(self.time_ns, int(msg.time_usec) * 1000)
        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
        if self.origin is None:
            self.origin = (lat, lon, alt)
        lat0, lon0, alt0 = self.origin
        north = math.radians(lat - lat0) * EARTH_RADIUS_M
        east = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        roll, pitch, yaw = euler_from_quaternion(list(msg.attitude_quaternion))
        return TruePose(self.time_ns, np.array([north, east, -(alt - alt0)]),
                        np.array([msg.vx, msg.vy, msg.vz], dtype=float) / 100.0, yaw, roll,
                        pitch)
