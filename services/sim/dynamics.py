"""Vehicle dynamics: a multirotor under PX4-like velocity control, with attitude, drag and wind.

Pure core (no Zenoh, no settings, no I/O). Deterministic: the same commands (and wind) give the
same states.

Armed in the air, PX4's velocity loop turns the velocity error into an acceleration setpoint
(P gain 1 / ``tau_xy_s`` horizontally and 1 / ``tau_z_s`` vertically, plus an integral term
``vel_i_gain_1ps2`` horizontally that trims out steady drag and wind, as MPC_XY_VEL_I_ACC does).
A multirotor makes horizontal acceleration by tilting its thrust: the tilt needed for the
setpoint (limited to ``max_tilt_rad``) is reached through a first-order attitude response
(``attitude_tau_s``), the collective thrust keeps the commanded vertical acceleration (tilt
compensated). The vehicle accelerates by its thrust, gravity and drag
``-(drag_linear_1ps + drag_quadratic_1pm |v_air|) v_air`` of its airspeed ``v_air = v - wind``:
the wind acts only through drag. Roll and pitch (body FRD, ZYX Euler angles) follow from the
thrust direction and yaw; yaw rate follows the command through a first-order lag ``tau_yaw_s``.
With no attitude lag, drag, wind or integral gain the horizontal velocity is exactly the old
first-order lag of ``tau_xy_s``.

Defaults (a 1.5 kg quadcopter): tau_xy 0.35 s, tau_z 0.3 s, vel_i_gain 0.4 1/s^2 (PX4's default),
attitude_tau 0.12 s (MC_ROLL_P 6.5 with a rate loop), max tilt 35 deg (PX4 allows 45), rotor
drag 0.3 1/s and body drag 0.02 1/m (about 6 deg of tilt to hold position in 3 m/s of wind).

Disarmed in the air it falls freely (gravity, no drag). It never goes below the ground (NED down
``ground_z_m``, or the height the ``terrain`` function gives under it, e.g. a raised platform):
touching it zeroes the velocity and the tilt and sets ``on_ground``. Disarmed on the ground it
does not move. Integration sub-steps at >= ``MIN_SUBSTEP_HZ``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

GRAVITY_MPS2 = 9.80665  # [m/s^2]
MIN_SUBSTEP_HZ = 200.0  # [Hz] integration rate at least
LIFTOFF_M = 1e-3  # [m] above the ground by more than this, the vehicle is airborne
MIN_THRUST_G = 0.1  # [g] the collective never goes below this (the vehicle stays controllable)


class WindField(Protocol):
    """What the dynamics need of a wind model (see :mod:`services.sim.wind`)."""

    def advance(self, dt_s: float) -> np.ndarray:
        """Move on by ``dt_s``; the wind now, NED (3,) [m/s]."""
        ...


@dataclass(frozen=True)
class DynamicsParams:
    """Response and limits of the velocity-controlled vehicle (see the module docstring).

    Attributes:
        tau_xy_s: horizontal velocity time constant (1 / P gain) [s].
        tau_z_s: vertical velocity time constant [s].
        tau_yaw_s: yaw rate time constant [s].
        max_speed_xy_mps: horizontal speed limit (norm) [m/s].
        max_speed_up_mps: climb rate limit [m/s].
        max_speed_down_mps: descent rate limit (armed) [m/s].
        max_yaw_rate_radps: yaw rate limit [rad/s].
        ground_z_m: ground level, NED down coordinate [m] (0 = home).
        vel_i_gain_1ps2: horizontal velocity integral gain [1/s^2]; 0 = none.
        attitude_tau_s: tilt time constant [s]; 0 = the tilt is the setpoint's at once.
        max_tilt_rad: tilt limit [rad].
        drag_linear_1ps: linear (rotor) drag per unit mass [1/s].
        drag_quadratic_1pm: quadratic (body) drag per unit mass [1/m].
    """

    tau_xy_s: float = 0.35
    tau_z_s: float = 0.3
    tau_yaw_s: float = 0.25
    max_speed_xy_mps: float = 12.0
    max_speed_up_mps: float = 3.0
    max_speed_down_mps: float = 3.0
    max_yaw_rate_radps: float = math.radians(200.0)
    ground_z_m: float = 0.0
    vel_i_gain_1ps2: float = 0.0
    attitude_tau_s: float = 0.0
    max_tilt_rad: float = math.radians(89.0)
    drag_linear_1ps: float = 0.0
    drag_quadratic_1pm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tau_xy_s", "tau_z_s", "tau_yaw_s", "max_speed_xy_mps", "max_speed_up_mps",
                     "max_speed_down_mps", "max_yaw_rate_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name in ("vel_i_gain_1ps2", "attitude_tau_s", "drag_linear_1ps",
                     "drag_quadratic_1pm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not 0 < self.max_tilt_rad < math.pi / 2:
            raise ValueError(f"max_tilt_rad must be in (0, pi/2), got {self.max_tilt_rad!r}")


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


def tilt_to_roll_pitch(tilt_ne: tuple[float, float], yaw_rad: float) -> tuple[float, float]:
    """Roll and pitch (FRD, ZYX Euler) [rad] of a thrust tilted by ``tilt_ne``.

    ``tilt_ne`` is the horizontal specific force per unit vertical one (north, east), i.e. the
    horizontal acceleration the tilt gives in g: the body down axis is (-tn, -te, 1) normalised.
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    t_fwd = c * tilt_ne[0] + s * tilt_ne[1]
    t_right = -s * tilt_ne[0] + c * tilt_ne[1]
    norm = math.sqrt(1.0 + t_fwd * t_fwd + t_right * t_right)
    # Body z in the yaw frame = R_y(pitch) R_x(roll) e_z = (sin p cos r, -sin r, cos p cos r).
    roll = math.asin(max(-1.0, min(1.0, t_right / norm)))
    pitch = math.atan2(-t_fwd, 1.0)
    return roll, pitch


def rotation_ned_from_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R, shape (3, 3): v_ned = R @ v_frd, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr]])


@dataclass
class VehicleState:
    """The vehicle's state. Positions/velocities are NED [m], [m/s]; angles [rad], rates [rad/s].

    ``accel_ned_mps2`` is the mean acceleration over the last step; ``roll_rad``/``pitch_rad`` the
    attitude (FRD, ZYX Euler) and ``roll_rate_radps``/``pitch_rate_radps`` their rates of change.
    ``wind_ned_mps`` is the wind the vehicle was in during the last step.
    """

    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    yaw_rate_radps: float = 0.0
    armed: bool = False
    on_ground: bool = True
    accel_ned_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rate_radps: float = 0.0
    pitch_rate_radps: float = 0.0
    wind_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def copy(self) -> VehicleState:
        """A deep copy."""
        return VehicleState(self.position_ned_m.copy(), self.velocity_ned_mps.copy(), self.yaw_rad,
                            self.yaw_rate_radps, self.armed, self.on_ground,
                            self.accel_ned_mps2.copy(), self.roll_rad, self.pitch_rad,
                            self.roll_rate_radps, self.pitch_rate_radps,
                            self.wind_ned_mps.copy())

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
        wind: the wind it flies in (default: still air).
        terrain: (north, east) -> ground NED down coordinate [m] (default: ``params.ground_z_m``
            everywhere).
    """

    def __init__(self, params: DynamicsParams | None = None,
                 state: VehicleState | None = None, wind: WindField | None = None,
                 terrain: Callable[[float, float], float] | None = None) -> None:
        self.params = params or DynamicsParams()
        self.state = state or VehicleState()
        self.wind = wind
        self.terrain = terrain
        self.state.position_ned_m = np.asarray(self.state.position_ned_m, dtype=float)
        self.state.velocity_ned_mps = np.asarray(self.state.velocity_ned_mps, dtype=float)
        self._tilt_ne = [0.0, 0.0]  # horizontal specific force / vertical one, NED
        self._integral_ne = [0.0, 0.0]  # velocity error integral [m]
        ground = self.ground_z_m()
        if self.state.position_ned_m[2] >= ground - LIFTOFF_M:
            self.state.position_ned_m[2] = ground
            self.state.on_ground = True
        else:
            self.state.on_ground = False

    def ground_z_m(self) -> float:
        """NED down coordinate of the surface under the vehicle [m]."""
        if self.terrain is None:
            return self.params.ground_z_m
        p = self.state.position_ned_m
        return float(self.terrain(float(p[0]), float(p[1])))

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
        s = self.state
        s.wind_ned_mps = self.wind.advance(dt_s) if self.wind is not None else np.zeros(3)
        n = max(1, math.ceil(dt_s * MIN_SUBSTEP_HZ - 1e-9))
        h = dt_s / n
        v_start = s.velocity_ned_mps.copy()
        roll0, pitch0 = s.roll_rad, s.pitch_rad
        target = self._limit(command_ned(command, s.yaw_rad))
        for _ in range(n):
            self._substep(h, command, target)
        s.accel_ned_mps2 = (s.velocity_ned_mps - v_start) / dt_s
        s.roll_rad, s.pitch_rad = tilt_to_roll_pitch(self._tilt_ne, s.yaw_rad)
        s.roll_rate_radps = (s.roll_rad - roll0) / dt_s
        s.pitch_rate_radps = (s.pitch_rad - pitch0) / dt_s
        return s

    def _drag(self, v: np.ndarray) -> np.ndarray:
        p = self.params
        if p.drag_linear_1ps == 0.0 and p.drag_quadratic_1pm == 0.0:
            return np.zeros(3)
        air = v - self.state.wind_ned_mps
        return -(p.drag_linear_1ps + p.drag_quadratic_1pm * float(np.linalg.norm(air))) * air

    def _reset_attitude(self) -> None:
        self._tilt_ne = [0.0, 0.0]
        self._integral_ne = [0.0, 0.0]

    def _substep(self, h: float, command: VelocityCommand, target: np.ndarray) -> None:
        p, s = self.params, self.state
        v = s.velocity_ned_mps
        if s.armed:
            if s.on_ground and target[2] >= 0.0:
                # Pressed on the ground: the thrust never exceeds the weight, nothing moves.
                v[:] = 0.0
                self._reset_attitude()
            else:
                self._fly(h, target)
            rate = min(max(command.yaw_rate_radps, -p.max_yaw_rate_radps), p.max_yaw_rate_radps)
            s.yaw_rate_radps += (rate - s.yaw_rate_radps) * (1.0 - math.exp(-h / p.tau_yaw_s))
        elif s.on_ground:
            v[:] = 0.0
            s.yaw_rate_radps = 0.0
            self._reset_attitude()
        else:
            v[2] += GRAVITY_MPS2 * h  # free fall, no drag
            self._reset_attitude()
        if s.on_ground and v[2] >= 0.0:
            v[:] = 0.0
            s.yaw_rate_radps = 0.0  # no turning while standing on the legs
            return
        s.position_ned_m += v * h
        s.yaw_rad = wrap_pi(s.yaw_rad + s.yaw_rate_radps * h)
        ground = self.ground_z_m()
        if s.position_ned_m[2] >= ground:
            s.position_ned_m[2] = ground
            v[:] = 0.0
            s.yaw_rate_radps = 0.0
            s.on_ground = True
            self._reset_attitude()
        elif s.position_ned_m[2] < ground - LIFTOFF_M:
            s.on_ground = False

    def _fly(self, h: float, target: np.ndarray) -> None:
        """One sub-step of PX4's velocity loop, the attitude response and the forces."""
        p, v = self.params, self.state.velocity_ned_mps
        e = target - v
        # Acceleration setpoint: P on the velocity error, I horizontally (anti-windup: the
        # integral alone never asks for more than the tilt limit).
        a_sp = e / np.array([p.tau_xy_s, p.tau_xy_s, p.tau_z_s])
        if p.vel_i_gain_1ps2 > 0.0:
            i_max = GRAVITY_MPS2 * math.tan(p.max_tilt_rad) / p.vel_i_gain_1ps2
            for k in (0, 1):
                self._integral_ne[k] = min(max(self._integral_ne[k] + e[k] * h, -i_max), i_max)
                a_sp[k] += p.vel_i_gain_1ps2 * self._integral_ne[k]
        # Thrust per unit mass (NED, up is -z): the vertical part is kept, the tilt limited.
        lift = max(GRAVITY_MPS2 - a_sp[2], MIN_THRUST_G * GRAVITY_MPS2)  # [m/s^2] upwards
        want = [a_sp[0] / lift, a_sp[1] / lift]
        norm = math.hypot(*want)
        limit = math.tan(p.max_tilt_rad)
        if norm > limit:
            want = [want[0] * limit / norm, want[1] * limit / norm]
        if p.attitude_tau_s > 0.0:
            k_att = 1.0 - math.exp(-h / p.attitude_tau_s)
            self._tilt_ne = [t + (w - t) * k_att for t, w in zip(self._tilt_ne, want, strict=True)]
        else:
            self._tilt_ne = want
        accel = np.array([lift * self._tilt_ne[0], lift * self._tilt_ne[1],
                          GRAVITY_MPS2 - lift]) + self._drag(v)
        # Integrate as the first-order lag it is when nothing else acts: the P part exactly
        # (v -> target with tau), the rest (I, tilt lag and limit, drag) held over the step.
        tau = np.array([p.tau_xy_s, p.tau_xy_s, p.tau_z_s])
        extra = accel - e / tau
        v += (target + tau * extra - v) * (1.0 - np.exp(-h / tau))
