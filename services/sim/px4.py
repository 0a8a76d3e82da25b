"""A PX4 stand-in: behaves like PX4 towards a MAVLink client, and flies :mod:`dynamics`.

Pure core: no sockets, no Zenoh, no settings. Incoming messages are pymavlink message objects;
replies and streams are pymavlink message objects built with a ``MAVLink`` instance used only as a
factory (the link packs them). Time is sim time [s], given by the caller.

What it does (PX4 facts from ``/work/shared/PX4-MAVLINK.md``):

* HEARTBEAT 1 Hz: type 2 (quadrotor), autopilot 12 (PX4), base_mode CUSTOM_MODE_ENABLED (+
  SAFETY_ARMED when armed), custom_mode = main << 16 | sub << 24, system_status STANDBY/ACTIVE.
* A COMMAND_ACK for every COMMAND_LONG / COMMAND_INT addressed to it (target system 0 or 1,
  component 0 or 1); unknown commands get UNSUPPORTED. NaN in unused params is normal. A
  repeated command that already took effect is ACCEPTED again.
* ARM/DISARM (400): arming needs the vehicle on the ground, disarming needs it on the ground,
  unless p2 = 21196 (force); refused with DENIED. NaN p1 is DENIED.
* NAV_TAKEOFF (22): p7 is the AMSL altitude (NaN: ``takeoff_alt_m`` above home); needs armed;
  climbs at ``takeoff_speed_mps`` holding xy (AUTO.TAKEOFF), then AUTO.LOITER at the target once
  within ``takeoff_acceptance_m``. A target less than ``MIN_TAKEOFF_REL_M`` above home is DENIED
  (usually a relative altitude sent where PX4 wants AMSL).
* DO_SET_MODE (176): p1 must include 1; OFFBOARD (6) is accepted only while the last valid
  offboard setpoint is fresher than ``com_of_loss_t_s``, else TEMPORARILY_REJECTED (what PX4's
  commander answers to a refused mode change). AUTO.LOITER, AUTO.LAND, AUTO.TAKEOFF are
  accepted; modes the stand-in does not fly (manual ones, mission, RTL, precland) are
  TEMPORARILY_REJECTED, as PX4 does without RC or mission.
* NAV_LAND (21) -> AUTO.LAND: descends at ``land_speed_mps`` holding the xy where LAND began;
  landed state LANDING then ON_GROUND; auto-disarm ``com_disarm_land_s`` after touchdown (in any
  mode, once the vehicle has flown since arming); a vehicle armed but never lifted off disarms
  after ``com_disarm_prflt_s``.
* OFFBOARD: follows the newest valid SET_POSITION_TARGET_LOCAL_NED, frame 1 (LOCAL_NED) or 8
  (BODY_NED: velocity and position offsets rotated by the yaw at reception, as PX4 does). Per axis
  velocity wins over position (P control); acceleration-only axes get zero velocity; yaw rate wins
  over yaw. Setpoints in other frames, or ignoring position, velocity and acceleration all at once,
  are dropped and do not count as a stream. No valid setpoint for > ``com_of_loss_t_s`` in
  OFFBOARD -> AUTO.LOITER (PX4's failsafe without RC).
* Streams, all stamped with sim time: LOCAL_POSITION_NED, ATTITUDE and GLOBAL_POSITION_INT at
  ``position_rate_hz`` (limited to how often :meth:`due` is called), EXTENDED_SYS_STATE and
  SYS_STATUS 5 Hz, HOME_POSITION 0.5 Hz and once at start. MAV_CMD_SET_MESSAGE_INTERVAL (511)
  changes them; MAV_CMD_REQUEST_MESSAGE (512) and REQUEST_AUTOPILOT_CAPABILITIES (520) answer once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from schemas import FlightMode, LandedState
from services.sim.dynamics import Dynamics, VelocityCommand, wrap_pi

EARTH_RADIUS_M = 6_378_137.0  # [m] WGS-84 equatorial radius (flat-earth conversion near home)
MIN_TAKEOFF_REL_M = 0.5  # [m] a takeoff target below this height above home is refused
DUE_SLACK_S = 1e-6  # [s] a stream due within this of now is due now (float sums of periods)
FORCE_MAGIC = 21196  # ARM_DISARM p2 that forces arming/disarming
CUSTOM_MODE_ENABLED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
SAFETY_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128

# type_mask ignore bits of SET_POSITION_TARGET_LOCAL_NED.
IGNORE_POS = 0b111
IGNORE_VEL = 0b111 << 3
IGNORE_ACC = 0b111 << 6
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048
SUPPORTED_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED)  # 1, 8

MAIN_OFFBOARD = 6
MAIN_AUTO = 4
SUB_TAKEOFF, SUB_LOITER, SUB_LAND = 2, 3, 6

_MODE_NAMES: dict[tuple[int, int], FlightMode] = {
    (1, 0): FlightMode.MANUAL, (2, 0): FlightMode.ALTCTL, (3, 0): FlightMode.POSCTL,
    (4, 2): FlightMode.AUTO_TAKEOFF, (4, 3): FlightMode.AUTO_LOITER,
    (4, 4): FlightMode.AUTO_MISSION, (4, 5): FlightMode.AUTO_RTL, (4, 6): FlightMode.AUTO_LAND,
    (4, 9): FlightMode.AUTO_PRECLAND, (5, 0): FlightMode.ACRO, (6, 0): FlightMode.OFFBOARD,
    (7, 0): FlightMode.STABILIZED,
}
TAKEOFF = (MAIN_AUTO, SUB_TAKEOFF)
LOITER = (MAIN_AUTO, SUB_LOITER)
LAND = (MAIN_AUTO, SUB_LAND)
OFFBOARD = (MAIN_OFFBOARD, 0)

# Sensors PX4 SITL reports present, enabled and healthy (GPS among them).
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_PREARM_CHECK)

_LANDED_MAV = {LandedState.UNDEFINED: 0, LandedState.ON_GROUND: 1, LandedState.IN_AIR: 2,
               LandedState.TAKEOFF: 3, LandedState.LANDING: 4}


def custom_mode(main_mode: int, sub_mode: int) -> int:
    """HEARTBEAT.custom_mode of a PX4 mode: ``main << 16 | sub << 24``."""
    return (main_mode << 16) | (sub_mode << 24)


def flight_mode(main_mode: int, sub_mode: int) -> FlightMode:
    """The schemas name of a PX4 (main, sub) mode; UNKNOWN if not a PX4 mode."""
    return _MODE_NAMES.get((main_mode, sub_mode), FlightMode.UNKNOWN)


@dataclass(frozen=True)
class Px4Params:
    """The PX4 parameters and stand-in constants that shape its behaviour.

    Attributes:
        com_of_loss_t_s: offboard loss timeout COM_OF_LOSS_T [s].
        com_disarm_land_s: auto-disarm delay after touchdown COM_DISARM_LAND [s]; <= 0 disables.
        com_disarm_prflt_s: auto-disarm delay when armed but never lifted off [s]; <= 0 disables.
        takeoff_speed_mps: climb rate in AUTO.TAKEOFF (MPC_TKO_SPEED) [m/s].
        land_speed_mps: descent rate in AUTO.LAND (MPC_LAND_SPEED) [m/s].
        takeoff_alt_m: default takeoff height above home (MIS_TAKEOFF_ALT) [m].
        takeoff_acceptance_m: takeoff is done within this vertical distance [m].
        position_gain_1ps: P gain position -> velocity for hold/takeoff/land (MPC_XY_P) [1/s].
        max_hold_speed_mps: speed limit of that P control [m/s].
        yaw_gain_1ps: P gain yaw -> yaw rate for heading hold [1/s].
        home_lat_deg, home_lon_deg, home_alt_amsl_m: home (= NED origin) [deg, deg, m].
        position_rate_hz: LOCAL_POSITION_NED / ATTITUDE / GLOBAL_POSITION_INT rate [Hz].
        control_dt_s: mode logic / controller period inside :meth:`Px4StandIn.advance_to` [s].
        system_id, component_id: the autopilot's MAVLink ids.
    """

    com_of_loss_t_s: float = 1.0
    com_disarm_land_s: float = 2.0
    com_disarm_prflt_s: float = 10.0
    takeoff_speed_mps: float = 1.5
    land_speed_mps: float = 0.7
    takeoff_alt_m: float = 2.5
    takeoff_acceptance_m: float = 0.1
    position_gain_1ps: float = 1.0
    max_hold_speed_mps: float = 3.0
    yaw_gain_1ps: float = 2.0
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_amsl_m: float = 488.0
    position_rate_hz: float = 30.0
    control_dt_s: float = 0.01
    system_id: int = 1
    component_id: int = 1


@dataclass
class _OffboardTarget:
    """A valid offboard setpoint converted to NED at reception; NaN = not set."""

    vel_ned: np.ndarray
    pos_ned: np.ndarray
    yaw_rad: float
    yaw_rate_radps: float


class Px4StandIn:
    """PX4 as a MAVLink peer sees it, flying a :class:`Dynamics` vehicle.

    Typical loop: ``advance_to(t)``, send ``due(t)``, then for each received message send
    ``handle(msg, t)``.

    Args:
        dynamics: the vehicle it flies (owned from now on).
        params: PX4 parameters.
    """

    def __init__(self, dynamics: Dynamics, params: Px4Params | None = None) -> None:
        self.dynamics = dynamics
        self.params = params or Px4Params()
        self.mav = mavlink.MAVLink(None, srcSystem=self.params.system_id,
                                   srcComponent=self.params.component_id)
        self.time_s = 0.0
        self.mode: tuple[int, int] = LOITER  # PX4 boots into Hold without RC
        self._hold_pos = dynamics.state.position_ned_m.copy()
        self._hold_yaw = dynamics.state.yaw_rad
        self._takeoff_z = 0.0
        self._offboard: _OffboardTarget | None = None
        self._last_valid_setpoint_s: float | None = None
        # time_boot_ms of the newest SET_POSITION_TARGET_LOCAL_NED addressed to us, valid or not
        # (the lockstep handshake: the gateway stamps it with the frame's stamp).
        self.last_setpoint_time_boot_ms: int | None = None
        self._armed_at_s = 0.0
        self._has_flown = False
        self._on_ground_since_s: float | None = 0.0
        self.counters: dict[str, int] = {"setpoints_valid": 0, "setpoints_dropped": 0,
                                         "commands": 0, "commands_unsupported": 0}
        rate = self.params.position_rate_hz
        self._intervals_s: dict[int, float] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0 / rate,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: 1.0 / rate,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0 / rate,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.2,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
        }
        self._default_intervals_s = dict(self._intervals_s)
        self._next_due_s: dict[int, float] = {msg_id: 0.0 for msg_id in self._intervals_s}

    # -- state ----------------------------------------------------------------------------
    @property
    def flight_mode(self) -> FlightMode:
        """The current mode as :class:`schemas.FlightMode`."""
        return flight_mode(*self.mode)

    @property
    def armed(self) -> bool:
        """Whether the motors are armed."""
        return self.dynamics.state.armed

    @property
    def landed_state(self) -> LandedState:
        """MAV_LANDED_STATE as PX4's land detector would report it."""
        if self.dynamics.state.on_ground:
            return LandedState.ON_GROUND
        if self.mode == TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def offboard_stream_fresh(self, now_s: float) -> bool:
        """Whether a valid offboard setpoint arrived within COM_OF_LOSS_T of ``now_s``."""
        last = self._last_valid_setpoint_s
        return last is not None and now_s - last <= self.params.com_of_loss_t_s

    def _hold_here(self) -> None:
        self._hold_pos = self.dynamics.state.position_ned_m.copy()
        self._hold_yaw = self.dynamics.state.yaw_rad

    def _set_armed(self, armed: bool, now_s: float) -> None:
        state = self.dynamics.state
        state.armed = armed
        if armed:
            self._armed_at_s = now_s
            self._has_flown = False
            self._on_ground_since_s = now_s if state.on_ground else None
            self._hold_here()

    # -- time -----------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> None:
        """Run mode logic and dynamics from the current time to ``t_s`` (no-op if not later)."""
        span = t_s - self.time_s
        if span <= 0:
            return
        n = max(1, math.ceil(span / self.params.control_dt_s - 1e-9))
        h = span / n
        for i in range(n):
            now = self.time_s + i * h
            self._update_mode(now)
            self.dynamics.step(h, self._command())
        self.time_s = t_s
        self._update_mode(t_s)

    def _update_mode(self, now_s: float) -> None:
        p, state = self.params, self.dynamics.state
        if self.mode == OFFBOARD and not self.offboard_stream_fresh(now_s):
            self.mode = LOITER  # offboard loss failsafe without RC ends in Hold
            self._hold_here()
        if self.mode == TAKEOFF and abs(state.position_ned_m[2] - self._takeoff_z) \
                <= p.takeoff_acceptance_m:
            self.mode = LOITER
            self._hold_pos = np.array([*self._hold_pos[:2], self._takeoff_z])
        if not state.armed:
            self._on_ground_since_s = None
            return
        if not state.on_ground:
            self._has_flown = True
            self._on_ground_since_s = None
            return
        if self._on_ground_since_s is None:
            self._on_ground_since_s = now_s
        grounded_s = now_s - self._on_ground_since_s
        if self._has_flown and 0 < p.com_disarm_land_s <= grounded_s:
            self._set_armed(False, now_s)
        elif not self._has_flown and 0 < p.com_disarm_prflt_s <= now_s - self._armed_at_s:
            self._set_armed(False, now_s)

    def _p_velocity(self, target_ned: np.ndarray) -> np.ndarray:
        v = self.params.position_gain_1ps * (target_ned - self.dynamics.state.position_ned_m)
        speed = float(np.linalg.norm(v))
        if speed > self.params.max_hold_speed_mps:
            v *= self.params.max_hold_speed_mps / speed
        return v

    def _yaw_hold_rate(self, yaw_rad: float) -> float:
        return self.params.yaw_gain_1ps * wrap_pi(yaw_rad - self.dynamics.state.yaw_rad)

    def _command(self) -> VelocityCommand:
        """The velocity command the current mode produces now."""
        p, state = self.params, self.dynamics.state
        if self.mode == OFFBOARD and self._offboard is not None:
            sp = self._offboard
            v = np.where(np.isfinite(sp.vel_ned), sp.vel_ned, 0.0)
            pos_axes = ~np.isfinite(sp.vel_ned) & np.isfinite(sp.pos_ned)
            if pos_axes.any():
                v_pos = self._p_velocity(np.where(pos_axes, sp.pos_ned, state.position_ned_m))
                v = np.where(pos_axes, v_pos, v)
            if math.isfinite(sp.yaw_rate_radps):
                rate = sp.yaw_rate_radps
            elif math.isfinite(sp.yaw_rad):
                rate = self._yaw_hold_rate(sp.yaw_rad)
            else:
                rate = 0.0
            return VelocityCommand(float(v[0]), float(v[1]), float(v[2]), rate)
        rate = self._yaw_hold_rate(self._hold_yaw)
        if self.mode == TAKEOFF:
            v = self._p_velocity(np.array([*self._hold_pos[:2], state.position_ned_m[2]]))
            vz = p.position_gain_1ps * (self._takeoff_z - state.position_ned_m[2])
            vz = min(max(vz, -p.takeoff_speed_mps), p.takeoff_speed_mps)
            return VelocityCommand(float(v[0]), float(v[1]), vz, rate)
        if self.mode == LAND:
            v = self._p_velocity(np.array([*self._hold_pos[:2], state.position_ned_m[2]]))
            return VelocityCommand(float(v[0]), float(v[1]), p.land_speed_mps, rate)
        v = self._p_velocity(self._hold_pos)  # LOITER, and OFFBOARD without a setpoint
        return VelocityCommand(float(v[0]), float(v[1]), float(v[2]), rate)

    # -- incoming -------------------------------------------------------------------------
    def _addressed_to_me(self, target_system: int, target_component: int) -> bool:
        return (target_system in (0, self.params.system_id)
                and target_component in (0, self.params.component_id))

    def handle(self, msg: Any, now_s: float) -> list[Any]:
        """React to one received message; returns the replies to send (possibly none).

        Handles COMMAND_LONG, COMMAND_INT and SET_POSITION_TARGET_LOCAL_NED addressed to this
        autopilot; everything else (HEARTBEAT, BAD_DATA, other targets) is ignored.
        """
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self._addressed_to_me(msg.target_system, msg.target_component):
                self._on_setpoint(msg, now_s)
            return []
        if kind == "COMMAND_LONG":
            if not self._addressed_to_me(msg.target_system, msg.target_component):
                return []
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)
            return self._on_command(msg, msg.command, params, now_s)
        if kind == "COMMAND_INT":
            if not self._addressed_to_me(msg.target_system, msg.target_component):
                return []
            z = float(msg.z)
            relative = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            if msg.command == mavlink.MAV_CMD_NAV_TAKEOFF and msg.frame in relative:
                z += self.params.home_alt_amsl_m
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), z)
            return self._on_command(msg, msg.command, params, now_s)
        return []

    def _on_setpoint(self, msg: Any, now_s: float) -> None:
        self.last_setpoint_time_boot_ms = int(msg.time_boot_ms)
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        all_ignored = (mask & IGNORE_POS == IGNORE_POS and mask & IGNORE_VEL == IGNORE_VEL
                       and mask & IGNORE_ACC == IGNORE_ACC)
        if frame not in SUPPORTED_FRAMES or all_ignored:
            self.counters["setpoints_dropped"] += 1
            return
        nan = float("nan")

        def used(values: tuple[float, float, float], first_bit: int) -> np.ndarray:
            return np.array([float(v) if not mask & (first_bit << i) else nan
                             for i, v in enumerate(values)])

        vel = used((msg.vx, msg.vy, msg.vz), 1 << 3)
        pos = used((msg.x, msg.y, msg.z), 1)
        state = self.dynamics.state
        if frame == mavlink.MAV_FRAME_BODY_NED:
            # Rotate by the yaw at reception (PX4 does the same); positions are offsets.
            c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
            rot = np.array([[c, -s], [s, c]])
            if np.isfinite(vel[:2]).any():
                vel[:2] = rot @ np.nan_to_num(vel[:2], nan=0.0)
            if np.isfinite(pos[:2]).any():
                pos[:2] = state.position_ned_m[:2] + rot @ np.nan_to_num(pos[:2], nan=0.0)
            pos[2] = pos[2] + state.position_ned_m[2]  # NaN stays NaN
        yaw = float(msg.yaw) if not mask & IGNORE_YAW else nan
        yaw_rate = float(msg.yaw_rate) if not mask & IGNORE_YAW_RATE else nan
        self._offboard = _OffboardTarget(vel, pos, yaw, yaw_rate)
        self._last_valid_setpoint_s = now_s
        self.counters["setpoints_valid"] += 1

    def _ack(self, msg: Any, command: int, result: int) -> Any:
        return self.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                           msg.get_srcComponent())

    def _on_command(self, msg: Any, command: int, params: tuple[float, ...],
                    now_s: float) -> list[Any]:
        self.counters["commands"] += 1
        extra: list[Any] = []
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._cmd_arm(params, now_s)
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = self._cmd_takeoff(params[6])
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result = self._cmd_land()
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            result = self._cmd_set_mode(params, now_s)
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._cmd_message_interval(params)
        elif command in (mavlink.MAV_CMD_REQUEST_MESSAGE,
                         mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                      if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
                      else _int_or(params[0], -1))
            requested = self._build(msg_id, now_s)
            result = mavlink.MAV_RESULT_ACCEPTED if requested is not None \
                else mavlink.MAV_RESULT_DENIED
            extra = [requested] if requested is not None else []
        else:
            self.counters["commands_unsupported"] += 1
            result = mavlink.MAV_RESULT_UNSUPPORTED
        return [self._ack(msg, command, result), *extra]

    def _cmd_arm(self, params: tuple[float, ...], now_s: float) -> int:
        p1, p2 = params[0], params[1]
        if not math.isfinite(p1):
            return mavlink.MAV_RESULT_DENIED
        force = math.isfinite(p2) and round(p2) == FORCE_MAGIC
        want_armed = round(p1) == 1
        state = self.dynamics.state
        if want_armed == state.armed:
            return mavlink.MAV_RESULT_ACCEPTED  # already so (e.g. a retry whose ACK was lost)
        if not state.on_ground and not force:
            return mavlink.MAV_RESULT_DENIED
        self._set_armed(want_armed, now_s)
        if want_armed and self.mode in (LAND, TAKEOFF):
            self.mode = LOITER  # a new flight starts in Hold
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_takeoff(self, alt_amsl_m: float) -> int:
        p, state = self.params, self.dynamics.state
        if not state.armed:
            return mavlink.MAV_RESULT_DENIED
        rel_m = alt_amsl_m - p.home_alt_amsl_m if math.isfinite(alt_amsl_m) else p.takeoff_alt_m
        if rel_m < MIN_TAKEOFF_REL_M:
            return mavlink.MAV_RESULT_DENIED
        target_z = self.dynamics.params.ground_z_m - rel_m
        if self.mode != TAKEOFF or target_z != self._takeoff_z:
            self._hold_here()
        self._takeoff_z = target_z
        self.mode = TAKEOFF
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_land(self) -> int:
        if self.mode != LAND:
            self._hold_here()
            self.mode = LAND
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, params: tuple[float, ...], now_s: float) -> int:
        base, main, sub = params[0], params[1], params[2]
        if not (math.isfinite(base) and int(base) & CUSTOM_MODE_ENABLED and math.isfinite(main)):
            return mavlink.MAV_RESULT_DENIED
        wanted = (int(main), _int_or(sub, 0) if int(main) == MAIN_AUTO else 0)
        if wanted == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if wanted == OFFBOARD:
            if not self.offboard_stream_fresh(now_s):
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self.mode = OFFBOARD
            return mavlink.MAV_RESULT_ACCEPTED
        if wanted == LOITER:
            self._hold_here()
            self.mode = LOITER
            return mavlink.MAV_RESULT_ACCEPTED
        if wanted == LAND:
            return self._cmd_land()
        if wanted == TAKEOFF:
            return self._cmd_takeoff(float("nan"))
        return mavlink.MAV_RESULT_TEMPORARILY_REJECTED

    def _cmd_message_interval(self, params: tuple[float, ...]) -> int:
        msg_id, interval_us = _int_or(params[0], -1), params[1]
        if msg_id not in self._intervals_s or not math.isfinite(interval_us):
            return mavlink.MAV_RESULT_DENIED
        if interval_us < 0:
            self._intervals_s[msg_id] = math.inf  # -1: disable
        elif interval_us == 0:
            self._intervals_s[msg_id] = self._default_intervals_s[msg_id]
        else:
            self._intervals_s[msg_id] = interval_us * 1e-6
        self._next_due_s[msg_id] = min(self._next_due_s[msg_id], self.time_s)
        return mavlink.MAV_RESULT_ACCEPTED

    # -- outgoing -------------------------------------------------------------------------
    def due(self, now_s: float) -> list[Any]:
        """The periodic messages due at ``now_s`` (each stream at most once per call)."""
        out = []
        for msg_id, interval_s in self._intervals_s.items():
            if math.isinf(interval_s) or now_s + DUE_SLACK_S < self._next_due_s[msg_id]:
                continue
            nxt = self._next_due_s[msg_id] + interval_s
            self._next_due_s[msg_id] = nxt if nxt > now_s + DUE_SLACK_S else now_s + interval_s
            built = self._build(msg_id, now_s)
            if built is not None:
                out.append(built)
        return out

    def heartbeat(self) -> Any:
        """The HEARTBEAT PX4 sends in the current state."""
        armed = self.armed
        base_mode = CUSTOM_MODE_ENABLED | (SAFETY_ARMED if armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                         base_mode, custom_mode(*self.mode), status)

    def _build(self, msg_id: int, now_s: float) -> Any | None:
        """Build one message by id, or None if the stand-in cannot produce it."""
        p, state = self.params, self.dynamics.state
        boot_ms = int(round(now_s * 1000)) % 2**32
        pos, vel, yaw = state.position_ned_m, state.velocity_ned_mps, state.yaw_rad
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return self.mav.local_position_ned_encode(boot_ms, *map(float, pos), *map(float, vel))
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch = self._tilt_rad()
            return self.mav.attitude_encode(boot_ms, roll, pitch, wrap_pi(yaw), 0.0, 0.0,
                                            state.yaw_rate_radps)
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon = self._latlon_deg(pos)
            alt_mm = int(round((p.home_alt_amsl_m - pos[2]) * 1000))
            hdg = int(round(math.degrees(yaw % (2 * math.pi)) * 100)) % 36000
            return self.mav.global_position_int_encode(
                boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), alt_mm,
                int(round(-pos[2] * 1000)), *(int(round(v * 100)) for v in vel), hdg)
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                      _LANDED_MAV[self.landed_state])
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            return self.mav.sys_status_encode(SENSORS, SENSORS, SENSORS, 250, 16200, 1200, 90,
                                              0, 0, 0, 0, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return self.mav.home_position_encode(
                int(round(p.home_lat_deg * 1e7)), int(round(p.home_lon_deg * 1e7)),
                int(round(p.home_alt_amsl_m * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                0.0, 0.0, 0.0, int(round(now_s * 1e6)))
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
            version = (1 << 24) | (14 << 16) | (0 << 8) | 255  # 1.14.0 official release
            return self.mav.autopilot_version_encode(caps, version, version, 0, 0, [0] * 8,
                                                     [0] * 8, [0] * 8, 0, 0, 1)
        return None

    def _tilt_rad(self) -> tuple[float, float]:
        """Roll and pitch a multirotor needs for its current acceleration [rad]."""
        state = self.dynamics.state
        if state.on_ground or not state.armed:
            return 0.0, 0.0
        a = state.accel_ned_mps2
        c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
        a_fwd, a_right = c * a[0] + s * a[1], -s * a[0] + c * a[1]
        lift = max(9.80665 - float(a[2]), 1.0)
        return math.atan2(a_right, lift), math.atan2(-a_fwd, lift)

    def _latlon_deg(self, pos_ned: np.ndarray) -> tuple[float, float]:
        p = self.params
        lat = p.home_lat_deg + math.degrees(float(pos_ned[0]) / EARTH_RADIUS_M)
        lon = p.home_lon_deg + math.degrees(
            float(pos_ned[1]) / (EARTH_RADIUS_M * math.cos(math.radians(p.home_lat_deg))))
        return lat, lon


def _int_or(value: float, default: int) -> int:
    """``int(value)`` for finite floats, else ``default`` (NaN params are normal)."""
    return int(value) if math.isfinite(value) else default
