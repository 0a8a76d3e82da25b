"""Vehicle dynamics: a multirotor under PX4-like velocity control, as first-order lags.

Pure core (no Zenoh, no settings, no I/O). Deterministic: the same commands give the same states.

Armed, the vehicle's NED velocity follows the commanded velocity and its yaw rate the commanded
yaw rate through first-order lags (time constants ``tau_xy_s``, ``tau_z_s``, ``tau_yaw_s``), with
velocity limits. Disarmed in the air it falls freely (gravity, no drag). It never goes below the
ground (z = ``ground_z_m``, NED down): touching it zeroes the velocity and sets ``on_ground``.
Disarmed on the ground it does not move. Integration sub-steps at >= ``MIN_SUBSTEP_HZ``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GRAVITY_MPS2 = 9.80665  # [m/s^2]
MIN_SUBSTEP_HZ = 200.0  # [Hz] integration rate at least
LIFTOFF_M = 1e-3  # [m] above the ground by more than this, the vehicle is airborne


@dataclass(frozen=True)
class DynamicsParams:
    """Response and limits of the velocity-controlled vehicle.

    Attributes:
        tau_xy_s: horizontal velocity time constant [s].
        tau_z_s: vertical velocity time constant [s].
        tau_yaw_s: yaw rate time constant [s].
        max_speed_xy_mps: horizontal speed limit (norm) [m/s].
        max_speed_up_mps: climb rate limit [m/s].
        max_speed_down_mps: descent rate limit (armed) [m/s].
        max_yaw_rate_radps: yaw rate limit [rad/s].
        ground_z_m: ground level, NED down coordinate [m] (0 = home).
    """

    tau_xy_s: float = 0.35
    tau_z_s: float = 0.3
    tau_yaw_s: float = 0.25
    max_speed_xy_mps: float = 12.0
    max_speed_up_mps: float = 3.0
    max_speed_down_mps: float = 3.0
    max_yaw_rate_radps: float = math.radians(200.0)
    ground_z_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tau_xy_s", "tau_z_s", "tau_yaw_s", "max_speed_xy_mps", "max_speed_up_mps",
                     "max_speed_down_mps", "max_yaw_rate_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class VelocityCommand:
    """What the autopilot's controllers are asked to track.

    ``vx_mps``, ``vy_mps`` are forward/right when ``body`` (frame rotated by yaw only), else
    north/east; ``vz_mps`` is down in both. ``yaw_rate_radps`` about down (positive turns east).
    """

    vx_mps: float = 0.0
    vy_mps: float = 0.0
    vz_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    body: bool = False


ZERO_COMMAND = VelocityCommand()


def wrap_pi(a_rad: float) -> float:
    """Wrap an angle into [-pi, pi) [rad]."""
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class VehicleState:
    """The vehicle's state. Positions/velocities are NED [m], [m/s]; yaw [rad], yaw rate [rad/s].

    ``accel_ned_mps2`` is the mean acceleration over the last step (for attitude reporting).
    """

    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    yaw_rate_radps: float = 0.0
    armed: bool = False
    on_ground: bool = True
    accel_ned_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def copy(self) -> VehicleState:
        """A deep copy."""
        return VehicleState(self.position_ned_m.copy(), self.velocity_ned_mps.copy(), self.yaw_rad,
                            self.yaw_rate_radps, self.armed, self.on_ground,
                            self.accel_ned_mps2.copy())

    def height_agl_m(self, ground_z_m: float = 0.0) -> float:
        """Height above the ground [m]."""
        return ground_z_m - float(self.position_ned_m[2])


def command_ned(command: VelocityCommand, yaw_rad: float) -> np.ndarray:
    """The commanded velocity in NED, shape (3,) [m/s] (body commands rotated by yaw)."""
    if not command.body:
        return np.array([command.vx_mps, command.vy_mps, command.vz_mps], dtype=float)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([c * command.vx_mps - s * command.vy_mps,
                     s * command.vx_mps + c * command.vy_mps, command.vz_mps], dtype=float)


class Dynamics:
    """The vehicle and its integrator.

    Args:
        params: response and limits.
        state: initial state (default: disarmed on the ground at the NED origin, yaw 0).
    """

    def __init__(self, params: DynamicsParams | None = None,
                 state: VehicleState | None = None) -> None:
        self.params = params or DynamicsParams()
        self.state = state or VehicleState()
        self.state.position_ned_m = np.asarray(self.state.position_ned_m, dtype=float)
        self.state.velocity_ned_mps = np.asarray(self.state.velocity_ned_mps, dtype=float)
        if self.state.position_ned_m[2] >= self.params.ground_z_m - LIFTOFF_M:
            self.state.position_ned_m[2] = self.params.ground_z_m
            self.state.on_ground = True
        else:
            self.state.on_ground = False

    def _limit(self, v_ned: np.ndarray) -> np.ndarray:
        p = self.params
        out = v_ned.copy()
        speed_xy = math.hypot(out[0], out[1])
        if speed_xy > p.max_speed_xy_mps:
            out[:2] *= p.max_speed_xy_mps / speed_xy
        out[2] = min(max(out[2], -p.max_speed_up_mps), p.max_speed_down_mps)
        return out

    def step(self, dt_s: float, command: VelocityCommand = ZERO_COMMAND) -> VehicleState:
        """Advance by ``dt_s`` holding ``command``; returns the (live) state.

        Raises:
            ValueError: if ``dt_s`` is negative or not finite.
        """
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
        if dt_s == 0:
            return self.state
        n = max(1, math.ceil(dt_s * MIN_SUBSTEP_HZ - 1e-9))
        h = dt_s / n
        v_start = self.state.velocity_ned_mps.copy()
        for _ in range(n):
            self._substep(h, command)
        self.state.accel_ned_mps2 = (self.state.velocity_ned_mps - v_start) / dt_s
        return self.state

    def _substep(self, h: float, command: VelocityCommand) -> None:
        p, s = self.params, self.state
        if s.armed:
            target = self._limit(command_ned(command, s.yaw_rad))
            if s.on_ground and target[2] >= 0.0:
                # Pressed on the ground: the thrust never exceeds the weight, nothing moves.
                s.velocity_ned_mps[:] = 0.0
            else:
                # Exact first-order lag over h: v += (target - v) * (1 - exp(-h / tau)).
                a_xy = 1.0 - math.exp(-h / p.tau_xy_s)
                a_z = 1.0 - math.exp(-h / p.tau_z_s)
                s.velocity_ned_mps[:2] += (target[:2] - s.velocity_ned_mps[:2]) * a_xy
                s.velocity_ned_mps[2] += (target[2] - s.velocity_ned_mps[2]) * a_z
            rate = min(max(command.yaw_rate_radps, -p.max_yaw_rate_radps), p.max_yaw_rate_radps)
            s.yaw_rate_radps += (rate - s.yaw_rate_radps) * (1.0 - math.exp(-h / p.tau_yaw_s))
        elif s.on_ground:
            s.velocity_ned_mps[:] = 0.0
            s.yaw_rate_radps = 0.0
        else:
            s.velocity_ned_mps[2] += GRAVITY_MPS2 * h  # free fall, no drag
        if s.on_ground and s.velocity_ned_mps[2] >= 0.0:
            s.velocity_ned_mps[:] = 0.0
            s.yaw_rate_radps = 0.0  # no turning while standing on the legs
            return
        s.position_ned_m += s.velocity_ned_mps * h
        s.yaw_rad = wrap_pi(s.yaw_rad + s.yaw_rate_radps * h)
        if s.position_ned_m[2] >= p.ground_z_m:
            s.position_ned_m[2] = p.ground_z_m
            s.velocity_ned_mps[:] = 0.0
            s.yaw_rate_radps = 0.0
            s.on_ground = True
        elif s.position_ned_m[2] < p.ground_z_m - LIFTOFF_M:
            s.on_ground = False
