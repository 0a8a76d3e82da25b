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
* Streams, all stamped with sim time, per link (:mod:`.px4_streams`: PX4's onboard-mode rates on
  the default link, LOCAL_POSITION_NED and ODOMETRY at ``position_rate_hz``; limited to how often
  :meth:`due` is called). MAV_CMD_SET_MESSAGE_INTERVAL (511) changes the receiving link's rates;
  MAV_CMD_REQUEST_MESSAGE (512) and REQUEST_AUTOPILOT_CAPABILITIES (520) answer once.

Closer to PX4 (issue 7; facts checked on PX4 SIH, ``/work/shared/PX4-SITL.md``, and PX4's
``commander/Commander.cpp`` / ``mavlink/mavlink_receiver.cpp``):

* Parameters (:mod:`.px4_params`), mission/fence/rally plans (:mod:`.px4_mission`), TIMESYNC and
  PING answered (:mod:`.px4_streams`), STATUSTEXT on links that have seen a GCS heartbeat.
* DO_SET_MODE is answered twice, as PX4 does: ACCEPTED from the MAVLink receiver, then
  commander's verdict. Disarmed, every mode is accepted (PX4 SIH accepted POSCTL, RTL, ALTCTL,
  MANUAL, MISSION, OFFBOARD without setpoints); armed, OFFBOARD needs a fresh setpoint stream,
  POSCTL a live MANUAL_CONTROL stream, MISSION a plan; refusals are TEMPORARILY_REJECTED, and
  so is a base mode without CUSTOM_MODE_ENABLED.
* Arming is refused (TEMPORARILY_REJECTED with a STATUSTEXT, as commander's TRANSITION_DENIED)
  until the estimator is ready ``estimator_ready_s`` after boot (PX4 SIH: 1-4 s), in a mode that
  cannot fly now (OFFBOARD without setpoints, POSCTL without manual control, MISSION without a
  plan, LAND, RTL, PRECLAND), and disarming in the air without force. HOME_POSITION exists
  only once the estimator is ready. A non-finite p1 changes nothing and is ACCEPTED (PX4 SIH).
* AUTO.RTL: climb to RTL_RETURN_ALT, fly home, descend, land; NAV_RETURN_TO_LAUNCH (20) too.
* Offboard loss: the failsafe action of COM_OBL_RC_ACT (0-3 RTL (no RC: position/altitude/manual
  fall back to Return, as PX4 SIH did), 4 LAND, 5 HOLD, 6-7 disarm), STATUSTEXT "Failsafe
  activated", system_status CRITICAL; when setpoints come back PX4 returns to OFFBOARD.
* Sim-only modelling (not PX4 behaviour), from the scenario: ATTITUDE, ATTITUDE_QUATERNION and
  ODOMETRY carry the vehicle's real roll and pitch (:mod:`dynamics`); with a rangefinder,
  DISTANCE_SENSOR (downward, PITCH_270) streams at its rate. The pipeline latency
  ``control_latency_s``: a setpoint stamped ``time_boot_ms`` (the gateway stamps each with the
  frame it derives from) takes effect no earlier than that stamp + the latency (and no earlier
  than it arrived; in arrival order). It applies to padland's gateway only (the lockstep peer);
  another client's setpoints act on receipt, as PX4's do. A repeat of the gateway's newest
  setpoint, or an older one, then only keeps OFFBOARD alive. An :class:`sensors.Estimator`
  makes the position PX4 holds and reports an estimate (drift, noise, latency), not the truth.
* SET_ATTITUDE_TARGET in OFFBOARD: attitude + thrust become an acceleration (tilt * g, thrust
  against MPC_THR_HOVER) and count as the offboard stream, as PX4's attitude offboard does.
* POSCTL: MANUAL_CONTROL sticks command velocity (centred: hold); manual loss after
  ``manual_loss_s`` -> NAV_RCL_ACT (1 HOLD, 2 RTL, 3 LAND).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from schemas import FlightMode, LandedState
from services.sim.dynamics import Dynamics, VelocityCommand, wrap_pi
from services.sim.px4_mission import MissionStore
from services.sim.px4_params import PARAMS, ParamDef, ParamStore
from services.sim.px4_precland import FINAL, PrecLand, PrecLandParams
from services.sim.px4_streams import (
    DUE_SLACK_S,
    ONBOARD_RATES_HZ,
    LinkStreams,
    euler_from_quaternion,
    ping_reply,
    quaternion_wxyz,
    timesync_reply,
)
from services.sim.sensors import Estimator, Rangefinder

EARTH_RADIUS_M = 6_378_137.0  # [m] WGS-84 equatorial radius (flat-earth conversion near home)
MIN_TAKEOFF_REL_M = 0.5  # [m] a takeoff target below this height above home is refused
GRAVITY_MPS2 = 9.80665
MAV_CMD_NAV_PRECLAND_PX4 = 23  # PX4 starts AUTO.PRECLAND on COMMAND_LONG 23 (PX4 SIH)
LOCKSTEP_NAME = b"PADLAND_LS"  # NAMED_VALUE_INT the padland gateway sends to ask for lockstep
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
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND, SUB_PRECLAND = 2, 3, 4, 5, 6, 9
MAIN_POSCTL = 3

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
RTL = (MAIN_AUTO, SUB_RTL)
MISSION = (MAIN_AUTO, SUB_MISSION)
PRECLAND = (MAIN_AUTO, SUB_PRECLAND)
POSCTL = (MAIN_POSCTL, 0)
MANUAL_MODES = ((1, 0), (2, 0), (3, 0), (5, 0), (7, 0))  # need manual control when armed
# AUTOPILOT_VERSION.capabilities exactly as PX4 SIH reported them (0xE8FF: MISSION_FLOAT,
# PARAM_FLOAT, MISSION_INT, COMMAND_INT, PARAM_ENCODE_BYTEWISE, FTP, SET_ATTITUDE_TARGET,
# SET_POSITION_TARGET_LOCAL_NED, FLIGHT_TERMINATION, MAVLINK2, MISSION_FENCE, MISSION_RALLY).
PX4_CAPABILITIES = 59647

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
        position_rate_hz: LOCAL_POSITION_NED / ODOMETRY rate on the default link [Hz].
        com_obl_rc_act: COM_OBL_RC_ACT, the offboard-loss failsafe action (see module doc).
        nav_rcl_act: NAV_RCL_ACT, the manual-control-loss action in POSCTL.
        estimator_ready_s: arming is refused before this sim time (PX4 waiting for its EKF) [s].
        rtl_return_alt_m, rtl_descend_alt_m: RTL_RETURN_ALT / RTL_DESCEND_ALT [m above home].
        rtl_climb_speed_mps, rtl_descent_speed_mps: MPC_Z_VEL_MAX_UP / _DN [m/s].
        rtl_cruise_speed_mps: horizontal speed of the return (MPC_XY_CRUISE) [m/s].
        hover_thrust: MPC_THR_HOVER, the thrust of SET_ATTITUDE_TARGET that holds height.
        manual_loss_s: MANUAL_CONTROL older than this is lost (COM_RC_LOSS_T) [s].
        manual_speed_mps, manual_yaw_rate_radps: full-stick velocity / yaw rate in POSCTL.
        pld_*: precision-land parameters PLD_BTOUT, PLD_FAPPR_ALT, PLD_HACC_RAD, PLD_MAX_SRCH,
            PLD_SRCH_ALT, PLD_SRCH_TOUT.
        control_dt_s: mode logic / controller period inside :meth:`Px4StandIn.advance_to` [s].
        system_id, component_id: the autopilot's MAVLink ids.
        control_latency_s: sim-only: the earliest a setpoint acts after its stamp [s].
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
    com_obl_rc_act: int = 0
    nav_rcl_act: int = 2
    estimator_ready_s: float = 3.0
    rtl_return_alt_m: float = 30.0
    rtl_descend_alt_m: float = 10.0
    rtl_climb_speed_mps: float = 3.0
    rtl_descent_speed_mps: float = 1.5
    rtl_cruise_speed_mps: float = 5.0
    hover_thrust: float = 0.5
    manual_loss_s: float = 0.5
    manual_speed_mps: float = 5.0
    manual_yaw_rate_radps: float = math.radians(150.0)
    pld_btout_s: float = 5.0
    pld_fappr_alt_m: float = 0.1
    pld_hacc_rad_m: float = 0.2
    pld_max_srch: int = 3
    pld_srch_alt_m: float = 10.0
    pld_srch_tout_s: float = 10.0
    control_dt_s: float = 0.01
    system_id: int = 1
    component_id: int = 1
    control_latency_s: float = 0.0


@dataclass
class _OffboardTarget:
    """A valid offboard setpoint converted to NED at reception; NaN = not set."""

    vel_ned: np.ndarray
    pos_ned: np.ndarray
    yaw_rad: float
    yaw_rate_radps: float
    accel_ned_mps2: np.ndarray | None = None  # an attitude setpoint's acceleration


class Px4StandIn:
    """PX4 as a MAVLink peer sees it, flying a :class:`Dynamics` vehicle.

    Typical loop: ``advance_to(t)``, send ``due(t)``, then for each received message send
    ``handle(msg, t)``.

    Args:
        dynamics: the vehicle it flies (owned from now on).
        params: PX4 parameters.
        estimator: the position estimate it holds and reports (default: the truth).
        rangefinder: a downward rangefinder whose DISTANCE_SENSOR it streams (default: none).
    """

    def __init__(self, dynamics: Dynamics, params: Px4Params | None = None,
                 estimator: Estimator | None = None,
                 rangefinder: Rangefinder | None = None) -> None:
        self.dynamics = dynamics
        self.params = params or Px4Params()
        self.estimator = estimator
        self.rangefinder = rangefinder
        # Setpoints received but not yet acting (control latency): (act at [s], target).
        self._pending: list[tuple[float, _OffboardTarget]] = []
        # The newest setpoint scheduled under that latency, as received: (time_boot_ms, fields).
        self._scheduled: tuple[int, tuple[float, ...]] | None = None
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
                                         "setpoints_repeated": 0, "offboard_failsafes": 0,
                                         "commands": 0, "commands_unsupported": 0}
        self.streams = self.new_link("offboard")  # the default link (offboard API, 14540)
        self.texts: list[Any] = []  # every STATUSTEXT said, in order (links pick what is new)
        self.params_store = ParamStore(self.mav, self._param_values(), self._on_param_set)
        self.missions = MissionStore(self.mav)
        # The padland gateway that asked for lockstep (NAMED_VALUE_INT PADLAND_LS = 1): its
        # (system, component), or None. Only the sim shell acts on it.
        self.lockstep_peer: tuple[int, int] | None = None
        self.lockstep_available = True  # the shell clears it when lockstep is off
        self._failsafe_from_offboard = False
        self._last_manual_s: float | None = None
        self._manual_sticks = (0.0, 0.0, 0.5, 0.0)  # forward, right, thrust 0..1, yaw
        self._rtl_stage = ""
        self.precland: PrecLand | None = None  # the running AUTO.PRECLAND, if any
        self._landing_target: tuple[np.ndarray, float] | None = None  # newest, local NED

    def new_link(self, name: str, rates_hz: dict[int, float] | None = None) -> LinkStreams:
        """A link's streams with PX4's rates (onboard mode unless ``rates_hz`` is given)."""
        rates = dict(ONBOARD_RATES_HZ if rates_hz is None else rates_hz)
        if rates_hz is None:
            for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                           mavlink.MAVLINK_MSG_ID_ODOMETRY):
                rates[msg_id] = self.params.position_rate_hz
            if self.rangefinder is not None:
                rates[mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR] = self.rangefinder.config.rate_hz
        return LinkStreams(rates, name)

    # -- parameters -----------------------------------------------------------------------
    def _param_values(self) -> dict[str, float]:
        return {d.name: float(getattr(self.params, d.field)) for d in PARAMS if d.field}

    def _on_param_set(self, definition: ParamDef, value: float) -> None:
        if definition.field is None:
            return
        current = getattr(self.params, definition.field)
        new = int(value) if isinstance(current, int) else float(value)
        self.params = replace(self.params, **{definition.field: new})

    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (sent on links that have seen a GCS heartbeat)."""
        self.texts.append(self.mav.statustext_encode(severity, text.encode("ascii")[:50]))

    @property
    def estimator_ready(self) -> bool:
        """Whether the (modelled) EKF has converged: arming possible, home known."""
        return self.time_s >= self.params.estimator_ready_s

    def manual_control_live(self, now_s: float) -> bool:
        """Whether MANUAL_CONTROL arrived within ``manual_loss_s``."""
        last = self._last_manual_s
        return last is not None and now_s - last <= self.params.manual_loss_s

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
        if self.mode in (LAND, PRECLAND) or (self.mode == RTL and self._rtl_stage == "land"):
            return LandedState.LANDING
        return LandedState.IN_AIR

    def offboard_stream_fresh(self, now_s: float) -> bool:
        """Whether a valid offboard setpoint arrived within COM_OF_LOSS_T of ``now_s``."""
        last = self._last_valid_setpoint_s
        return last is not None and now_s - last <= self.params.com_of_loss_t_s

    def nav_position_ned_m(self) -> np.ndarray:
        """The position PX4 believes the vehicle is at (its estimate; a new array)."""
        state = self.dynamics.state
        if self.estimator is None:
            return state.position_ned_m.copy()
        return self.estimator.nav_position_ned_m(state)

    def _hold_here(self) -> None:
        self._hold_pos = self.nav_position_ned_m()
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
            self._apply_due_setpoints(now)
            self._update_mode(now)
            cmd = self._command()
            if self.estimator is not None:
                cmd = self.estimator.true_command(cmd, self.dynamics.state.yaw_rad)
            self.dynamics.step(h, cmd)
            if self.estimator is not None:
                self.estimator.step(now + h, h, self.dynamics.state)
        self.time_s = t_s
        self._apply_due_setpoints(t_s)
        self._update_mode(t_s)

    def _update_mode(self, now_s: float) -> None:
        p, state = self.params, self.dynamics.state
        if self.mode == OFFBOARD and not self.offboard_stream_fresh(now_s) and state.armed:
            self._offboard_lost(now_s)
        elif (self._failsafe_from_offboard and self.offboard_stream_fresh(now_s)
              and state.armed):
            self._failsafe_from_offboard = False  # PX4 returns to OFFBOARD by itself
            self.mode = OFFBOARD
            self.say(6, "Failsafe: offboard control regained")
        if self.mode == POSCTL and state.armed and not self.manual_control_live(now_s):
            action = {1: LOITER, 3: LAND}.get(p.nav_rcl_act, RTL)
            self.say(2, "Failsafe activated: manual control lost")
            self._enter(action)
        if self.mode == RTL:
            self._update_rtl()
        if self.mode == TAKEOFF and abs(self.nav_position_ned_m()[2] - self._takeoff_z) \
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

    def _offboard_lost(self, now_s: float) -> None:
        """COM_OBL_RC_ACT: 0-3 Return (no RC here), 4 Land, 5 Hold, 6-7 disarm."""
        action = self.params.com_obl_rc_act
        self.say(2, "Failsafe activated: offboard control lost")
        self.counters["offboard_failsafes"] += 1
        if action in (6, 7):
            self._failsafe_from_offboard = False
            self._set_armed(False, now_s)
            return
        self._failsafe_from_offboard = True
        self._enter({4: LAND, 5: LOITER}.get(action, RTL))

    def _enter(self, mode: tuple[int, int]) -> None:
        """Switch to an autonomous mode from where the vehicle is now."""
        self._hold_here()
        self.mode = mode
        if mode == RTL:
            self._rtl_stage = "climb"
        if mode == PRECLAND:
            p = self.params
            self.precland = PrecLand(PrecLandParams(
                p.pld_btout_s, p.pld_hacc_rad_m, p.pld_fappr_alt_m, p.pld_srch_alt_m,
                p.pld_srch_tout_s, p.pld_max_srch, p.land_speed_mps),
                self.dynamics.params.ground_z_m)
            if self._landing_target is not None:
                self.precland.on_target(*self._landing_target)

    def _update_rtl(self) -> None:
        p, pos = self.params, self.dynamics.state.position_ned_m
        ground = self.dynamics.params.ground_z_m
        if self.dynamics.state.on_ground and self._rtl_stage != "climb":
            return
        if self._rtl_stage == "climb" and ground - pos[2] >= p.rtl_return_alt_m - 0.1:
            self._rtl_stage = "return"
        if self._rtl_stage == "climb" and self.dynamics.state.on_ground \
                and not self._has_flown:
            self._rtl_stage = "land"  # armed on the ground: nothing to return from
        if self._rtl_stage == "return" and float(np.linalg.norm(pos[:2])) < 0.2:
            self._rtl_stage = "descend"
        if self._rtl_stage == "descend" and ground - pos[2] <= p.rtl_descend_alt_m + 0.1:
            self._rtl_stage = "land"

    def _rtl_command(self, yaw_rate: float) -> VelocityCommand:
        p, state = self.params, self.dynamics.state
        pos, ground = state.position_ned_m, self.dynamics.params.ground_z_m
        stage = self._rtl_stage
        if stage == "climb":
            v = self._p_velocity(np.array([*self._hold_pos[:2], pos[2]]))
            # Slowing into RTL_RETURN_ALT as PX4's trajectory does (no overshoot).
            below_m = p.rtl_return_alt_m - (ground - pos[2])
            vz = -min(p.rtl_climb_speed_mps, max(p.position_gain_1ps * below_m, 0.0))
            return VelocityCommand(float(v[0]), float(v[1]), vz, yaw_rate)
        if stage == "return":
            to_home = -pos[:2]
            dist = float(np.linalg.norm(to_home))
            speed = min(p.rtl_cruise_speed_mps, p.position_gain_1ps * dist)
            v = to_home / dist * speed if dist > 1e-9 else np.zeros(2)
            return VelocityCommand(float(v[0]), float(v[1]), 0.0, yaw_rate)
        v = self._p_velocity(np.array([0.0, 0.0, pos[2]]))
        vz = p.rtl_descent_speed_mps if stage == "descend" else p.land_speed_mps
        return VelocityCommand(float(v[0]), float(v[1]), vz, yaw_rate)

    def _p_velocity(self, target_ned: np.ndarray) -> np.ndarray:
        v = self.params.position_gain_1ps * (target_ned - self.nav_position_ned_m())
        speed = float(np.linalg.norm(v))
        if speed > self.params.max_hold_speed_mps:
            v *= self.params.max_hold_speed_mps / speed
        return v

    def _yaw_hold_rate(self, yaw_rad: float) -> float:
        return self.params.yaw_gain_1ps * wrap_pi(yaw_rad - self.dynamics.state.yaw_rad)

    def _command(self) -> VelocityCommand:
        """The velocity command the current mode produces now."""
        p, state = self.params, self.dynamics.state
        nav = self.nav_position_ned_m()  # the autopilot holds what its estimator believes
        if self.mode == OFFBOARD and self._offboard is not None:
            sp = self._offboard
            if sp.accel_ned_mps2 is not None:
                # First-order velocity dynamics: commanding v + a * tau accelerates at a.
                dp = self.dynamics.params
                tau = np.array([dp.tau_xy_s, dp.tau_xy_s, dp.tau_z_s])
                v = state.velocity_ned_mps + sp.accel_ned_mps2 * tau
                rate = (sp.yaw_rate_radps if math.isfinite(sp.yaw_rate_radps)
                        else self._yaw_hold_rate(sp.yaw_rad) if math.isfinite(sp.yaw_rad)
                        else 0.0)
                return VelocityCommand(float(v[0]), float(v[1]), float(v[2]), rate)
            v = np.where(np.isfinite(sp.vel_ned), sp.vel_ned, 0.0)
            pos_axes = ~np.isfinite(sp.vel_ned) & np.isfinite(sp.pos_ned)
            if pos_axes.any():
                v_pos = self._p_velocity(np.where(pos_axes, sp.pos_ned, nav))
                v = np.where(pos_axes, v_pos, v)
            if math.isfinite(sp.yaw_rate_radps):
                rate = sp.yaw_rate_radps
            elif math.isfinite(sp.yaw_rad):
                rate = self._yaw_hold_rate(sp.yaw_rad)
            else:
                rate = 0.0
            return VelocityCommand(float(v[0]), float(v[1]), float(v[2]), rate)
        rate = self._yaw_hold_rate(self._hold_yaw)
        if self.mode == RTL:
            return self._rtl_command(rate)
        if self.mode == PRECLAND and self.precland is not None and state.armed:
            cmd = self.precland.command(self.time_s, nav)
            if cmd.xy_ned_m is not None:
                v = self._p_velocity(np.array([*cmd.xy_ned_m, nav[2]]))
            elif self.precland.state == FINAL:
                v = np.zeros(3)  # final approach: straight down, no corrections
            else:
                v = self._p_velocity(np.array([*self._hold_pos[:2], nav[2]]))
            if cmd.vz_mps is not None:
                vz = cmd.vz_mps
            else:
                vz = float(np.clip(p.position_gain_1ps * (cmd.z_ned_m - nav[2]),
                                   -p.rtl_climb_speed_mps, p.rtl_descent_speed_mps))
            return VelocityCommand(float(v[0]), float(v[1]), vz, rate)
        if self.mode == POSCTL and state.armed:
            fwd, right, thrust, yaw = self._manual_sticks
            if abs(fwd) + abs(right) > 0.05:
                c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
                self._hold_pos[:2] = nav[:2]
                vxy = p.manual_speed_mps * np.array([c * fwd - s * right, s * fwd + c * right])
            else:
                vxy = self._p_velocity(np.array([*self._hold_pos[:2], nav[2]]))[:2]
            if abs(thrust - 0.5) > 0.05:
                self._hold_pos[2] = nav[2]
                vz = -(thrust - 0.5) * 2 * p.rtl_climb_speed_mps
            else:
                vz = p.position_gain_1ps * (self._hold_pos[2] - nav[2])
            if abs(yaw) > 0.05:
                self._hold_yaw = state.yaw_rad
                rate = yaw * p.manual_yaw_rate_radps
            return VelocityCommand(float(vxy[0]), float(vxy[1]), float(vz), rate)
        if self.mode == TAKEOFF:
            v = self._p_velocity(np.array([*self._hold_pos[:2], nav[2]]))
            vz = p.position_gain_1ps * (self._takeoff_z - nav[2])
            vz = min(max(vz, -p.takeoff_speed_mps), p.takeoff_speed_mps)
            return VelocityCommand(float(v[0]), float(v[1]), vz, rate)
        if self.mode in (LAND, PRECLAND):
            v = self._p_velocity(np.array([*self._hold_pos[:2], nav[2]]))
            return VelocityCommand(float(v[0]), float(v[1]), p.land_speed_mps, rate)
        v = self._p_velocity(self._hold_pos)  # LOITER, and OFFBOARD without a setpoint
        return VelocityCommand(float(v[0]), float(v[1]), float(v[2]), rate)

    # -- incoming -------------------------------------------------------------------------
    def _addressed_to_me(self, target_system: int, target_component: int) -> bool:
        return (target_system in (0, self.params.system_id)
                and target_component in (0, self.params.component_id))

    def handle(self, msg: Any, now_s: float, link: LinkStreams | None = None) -> list[Any]:
        """React to one received message; returns the replies to send (possibly none).

        Handles commands, setpoints, MANUAL_CONTROL, the parameter and mission protocols,
        TIMESYNC, PING and the lockstep handshake addressed to this autopilot, on ``link``
        (default: :attr:`streams`); everything else (BAD_DATA, other targets) is ignored.
        """
        link = link if link is not None else self.streams
        link.observe(msg)
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return []
        target = (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self._addressed_to_me(msg.target_system, msg.target_component):
                self._on_setpoint(msg, now_s)
            return []
        if kind == "SET_ATTITUDE_TARGET":
            if self._addressed_to_me(*target):
                self._on_attitude_setpoint(msg, now_s)
            return []
        if kind == "MANUAL_CONTROL":
            if msg.target in (0, self.params.system_id):
                self._last_manual_s = now_s
                self._manual_sticks = (msg.x / 1000.0, msg.y / 1000.0, msg.z / 1000.0,
                                       msg.r / 1000.0)
            return []
        if kind == "LANDING_TARGET":
            self._on_landing_target(msg, now_s)
            return []
        if kind == "TIMESYNC":
            return timesync_reply(self.mav, msg, now_s)
        if kind == "PING":
            return ping_reply(self.mav, msg)
        if kind == "NAMED_VALUE_INT" and bytes(msg.name.encode() if isinstance(msg.name, str)
                                               else msg.name).rstrip(b"\0") == LOCKSTEP_NAME:
            if msg.value == 1:
                self.lockstep_peer = (msg.get_srcSystem(), msg.get_srcComponent())
                # The answer says whether this sim will lockstep (1) or runs in real time (0).
                return [self.mav.named_value_int_encode(int(round(now_s * 1000)) % 2**32,
                                                        LOCKSTEP_NAME,
                                                        int(self.lockstep_available))]
            self.lockstep_peer = None
            return []
        if kind.startswith("PARAM_"):
            if not self._addressed_to_me(*target):
                return []
            return self.params_store.handle(msg) or []
        if kind.startswith("MISSION_"):
            if not self._addressed_to_me(*target):
                return []
            return self.missions.handle(msg) or []
        if kind == "COMMAND_LONG":
            if not self._addressed_to_me(msg.target_system, msg.target_component):
                return []
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)
            return self._on_command(msg, msg.command, params, now_s, link)
        if kind == "COMMAND_INT":
            if not self._addressed_to_me(msg.target_system, msg.target_component):
                return []
            z = float(msg.z)
            relative = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            if msg.command == mavlink.MAV_CMD_NAV_TAKEOFF and msg.frame in relative:
                z += self.params.home_alt_amsl_m
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), z)
            return self._on_command(msg, msg.command, params, now_s, link)
        return []

    def _on_landing_target(self, msg: Any, now_s: float) -> None:
        """LANDING_TARGET as PX4's receiver takes it: a local-NED position, or nothing."""
        if not getattr(msg, "position_valid", 0):
            self.counters["landing_targets_ignored"] = \
                self.counters.get("landing_targets_ignored", 0) + 1
            return  # angles only: PX4's IR-LOCK path, whose estimator SIH does not run
        if msg.frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.say(4, "landing target: coordinate frame not supported")
            return
        pos = np.array([float(msg.x), float(msg.y), float(msg.z)])
        if not np.isfinite(pos).all():
            return
        self._landing_target = (pos, now_s)
        self.counters["landing_targets"] = self.counters.get("landing_targets", 0) + 1
        if self.precland is not None:
            self.precland.on_target(pos, now_s)

    def _on_attitude_setpoint(self, msg: Any, now_s: float) -> None:
        """SET_ATTITUDE_TARGET: attitude + thrust as an acceleration (PX4's attitude offboard)."""
        mask = int(msg.type_mask)
        if mask & 128 or mask & 64 or not all(math.isfinite(v) for v in (*msg.q, msg.thrust)):
            self.counters["setpoints_dropped"] += 1  # attitude or thrust ignored: no control
            return
        roll, pitch, yaw = euler_from_quaternion(list(msg.q))
        c, s = math.cos(yaw), math.sin(yaw)
        a_fwd, a_right = -GRAVITY_MPS2 * math.tan(pitch), GRAVITY_MPS2 * math.tan(roll)
        a_down = GRAVITY_MPS2 * (1.0 - float(msg.thrust) / self.params.hover_thrust)
        accel = np.array([c * a_fwd - s * a_right, s * a_fwd + c * a_right, a_down])
        nan = float("nan")
        yaw_rate = float(msg.body_yaw_rate) if not mask & 4 else nan
        self._offboard = _OffboardTarget(np.full(3, nan), np.full(3, nan), yaw, yaw_rate, accel)
        self._scheduled = None  # a position target after this one is a new command
        self._last_valid_setpoint_s = now_s
        self.counters["setpoints_valid"] += 1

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

        # The sim's control latency models padland's pipeline: it applies to padland's gateway
        # (the lockstep peer), which stamps each setpoint with its frame's sim time. Another
        # client's time_boot_ms is its own clock: its setpoints act on receipt, as in PX4.
        from_pipeline = (msg.get_srcSystem(), msg.get_srcComponent()) == self.lockstep_peer
        if self.params.control_latency_s > 0 and from_pipeline:
            # Under the sim's control latency, a repeat of the newest setpoint (same stamp and
            # fields: the gateway's stream while no new one came) only keeps offboard alive.
            # Rotated again at reception (as PX4 does) and queued behind the newer commands, it
            # would act in their place, at a time that depends on when the wall-clock repeat
            # arrived: a lockstep run would not repeat (measured: 0.001 deg at touchdown).
            # One older than the newest (the gateway never sends one) does not supersede it.
            fields = (frame, mask, float(msg.x), float(msg.y), float(msg.z), float(msg.vx),
                      float(msg.vy), float(msg.vz), float(msg.yaw), float(msg.yaw_rate))
            if self._scheduled is not None and (
                    self._scheduled == (int(msg.time_boot_ms), fields)
                    or int(msg.time_boot_ms) < self._scheduled[0]):
                self._last_valid_setpoint_s = now_s
                self.counters["setpoints_valid"] += 1
                self.counters["setpoints_repeated"] += 1
                return
            self._scheduled = (int(msg.time_boot_ms), fields)
        vel = used((msg.vx, msg.vy, msg.vz), 1 << 3)
        pos = used((msg.x, msg.y, msg.z), 1)
        state, nav = self.dynamics.state, self.nav_position_ned_m()
        if frame == mavlink.MAV_FRAME_BODY_NED:
            # Rotate by the yaw at reception (PX4 does the same); positions are offsets.
            c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
            rot = np.array([[c, -s], [s, c]])
            if np.isfinite(vel[:2]).any():
                vel[:2] = rot @ np.nan_to_num(vel[:2], nan=0.0)
            if np.isfinite(pos[:2]).any():
                pos[:2] = nav[:2] + rot @ np.nan_to_num(pos[:2], nan=0.0)
            pos[2] = pos[2] + nav[2]  # NaN stays NaN
        yaw = float(msg.yaw) if not mask & IGNORE_YAW else nan
        yaw_rate = float(msg.yaw_rate) if not mask & IGNORE_YAW_RATE else nan
        self._schedule_setpoint(_OffboardTarget(vel, pos, yaw, yaw_rate),
                                int(msg.time_boot_ms) if from_pipeline else None, now_s)
        self._last_valid_setpoint_s = now_s
        self.counters["setpoints_valid"] += 1

    def _schedule_setpoint(self, target: _OffboardTarget, time_boot_ms: int | None,
                           now_s: float) -> None:
        """Make ``target`` act at max(stamp + latency, now, the previous one's time).

        ``time_boot_ms`` None (not padland's pipeline): at once. The pipeline's pending ones
        are still in its modelled latency, not yet sent: they act when due, after it.
        """
        latency = self.params.control_latency_s
        if time_boot_ms is None or (latency <= 0 and not self._pending):
            self._offboard = target
            return
        act_s = max(time_boot_ms / 1000.0 + latency, now_s)
        if self._pending:
            act_s = max(act_s, self._pending[-1][0])
        self._pending.append((act_s, target))
        self._apply_due_setpoints(now_s)

    def _apply_due_setpoints(self, now_s: float) -> None:
        while self._pending and self._pending[0][0] <= now_s + DUE_SLACK_S:
            self._offboard = self._pending.pop(0)[1]

    def _ack(self, msg: Any, command: int, result: int) -> Any:
        return self.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                           msg.get_srcComponent())

    def _on_command(self, msg: Any, command: int, params: tuple[float, ...],
                    now_s: float, link: LinkStreams) -> list[Any]:
        self.counters["commands"] += 1
        extra: list[Any] = []
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._cmd_arm(params, now_s)
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = self._cmd_takeoff(params[6])
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result = self._cmd_land()
        elif command == MAV_CMD_NAV_PRECLAND_PX4:
            result = self._cmd_set_mode((1.0, MAIN_AUTO, SUB_PRECLAND), now_s)
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self._cmd_set_mode((1.0, MAIN_AUTO, SUB_RTL), now_s)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            # The MAVLink receiver ACKs first (always ACCEPTED), then commander its verdict.
            verdict = self._cmd_set_mode(params, now_s)
            return [self._ack(msg, command, mavlink.MAV_RESULT_ACCEPTED),
                    self._ack(msg, command, verdict)]
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = link.set_interval(_int_or(params[0], -1), params[1], self.time_s)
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

    def _arming_refusal(self, now_s: float) -> str | None:
        """Why commander would refuse to arm now, or None."""
        if not self.estimator_ready:
            return "Preflight Fail: heading estimate not stable"
        if self.mode == OFFBOARD and not self.offboard_stream_fresh(now_s):
            return "Arming denied: Resolve system health failures first"
        if self.mode in MANUAL_MODES and not self.manual_control_live(now_s):
            return "Arming denied: manual control lost"
        if self.mode == MISSION and not self.missions.plans[0]:
            return "Arming denied: no valid mission"
        if self.mode in (LAND, RTL, PRECLAND):
            return "Arming denied: not available in this mode"
        return None

    def _cmd_arm(self, params: tuple[float, ...], now_s: float) -> int:
        p1, p2 = params[0], params[1]
        if not math.isfinite(p1):
            return mavlink.MAV_RESULT_ACCEPTED  # PX4 SIH: NaN p1 is ACCEPTED and does nothing
        force = math.isfinite(p2) and round(p2) == FORCE_MAGIC
        want_armed = round(p1) == 1
        state = self.dynamics.state
        if want_armed == state.armed:
            return mavlink.MAV_RESULT_ACCEPTED  # already so (e.g. a retry whose ACK was lost)
        if not want_armed and not state.on_ground and not force:
            self.say(2, "Disarming denied: not landed")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if want_armed and not force and (why := self._arming_refusal(now_s)) is not None:
            self.say(2, why)
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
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
        self._failsafe_from_offboard = False
        if self.mode != LAND:
            self._hold_here()
            self.mode = LAND
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, params: tuple[float, ...], now_s: float) -> int:
        """Commander's verdict on a mode change (the receiver's first ACK is separate)."""
        base, main, sub = params[0], params[1], params[2]
        if not (math.isfinite(base) and int(base) & CUSTOM_MODE_ENABLED and math.isfinite(main)):
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # PX4 SIH: base 0 -> rejected
        wanted = (int(main), _int_or(sub, 0) if int(main) == MAIN_AUTO else 0)
        if flight_mode(*wanted) is FlightMode.UNKNOWN:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        self._failsafe_from_offboard = False  # the user chose: no automatic return
        if wanted == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        armed = self.armed
        if not armed:
            # Disarmed, commander takes any mode (PX4 SIH); arming then checks it.
            self._enter(wanted)
            return mavlink.MAV_RESULT_ACCEPTED
        if wanted == OFFBOARD and not self.offboard_stream_fresh(now_s):
            self.say(4, "Switching to Offboard is currently not available")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if wanted in MANUAL_MODES and (wanted != POSCTL or not self.manual_control_live(now_s)):
            self.say(4, f"Switching to {flight_mode(*wanted).value} is currently not available")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if wanted == MISSION and not self.missions.plans[0]:
            self.say(4, "Switching to Mission is currently not available")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if wanted == LAND:
            return self._cmd_land()
        if wanted == TAKEOFF:
            return self._cmd_takeoff(float("nan"))
        if wanted == MISSION:
            self._enter(LOITER)  # the stand-in flies no missions: it holds
            self.mode = MISSION
            return mavlink.MAV_RESULT_ACCEPTED
        self._enter(wanted)
        return mavlink.MAV_RESULT_ACCEPTED

    # -- outgoing -------------------------------------------------------------------------
    def due(self, now_s: float) -> list[Any]:
        """The default link's periodic messages due at ``now_s`` (each at most once)."""
        return self.streams.due(now_s, self.build, self.texts)

    def build(self, msg_id: int, now_s: float) -> Any | None:
        """One message by id at ``now_s``, or None if the stand-in cannot produce it now."""
        return self._build(msg_id, now_s)

    def heartbeat(self) -> Any:
        """The HEARTBEAT PX4 sends in the current state."""
        armed = self.armed
        base_mode = CUSTOM_MODE_ENABLED | (SAFETY_ARMED if armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
        if armed and self._failsafe_from_offboard:
            status = mavlink.MAV_STATE_CRITICAL  # PX4 SIH in the offboard-loss failsafe
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                         base_mode, custom_mode(*self.mode), status)

    def _build(self, msg_id: int, now_s: float) -> Any | None:
        """Build one message by id, or None if the stand-in cannot produce it."""
        p, state = self.params, self.dynamics.state
        boot_ms = int(round(now_s * 1000)) % 2**32
        pos, vel, yaw = state.position_ned_m, state.velocity_ned_mps, state.yaw_rad
        if self.estimator is not None and msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                                     mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            pos, vel = self.estimator.report(now_s, state)  # what the EKF says, late and noisy
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return self.mav.local_position_ned_encode(boot_ms, *map(float, pos), *map(float, vel))
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return self.mav.attitude_encode(boot_ms, state.roll_rad, state.pitch_rad,
                                            wrap_pi(yaw), state.roll_rate_radps,
                                            state.pitch_rate_radps, state.yaw_rate_radps)
        if msg_id == mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR and self.rangefinder is not None:
            return distance_sensor(self.mav, boot_ms, self.rangefinder.read(state))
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
            health = SENSORS if self.estimator_ready else SENSORS & ~(
                mavlink.MAV_SYS_STATUS_PREARM_CHECK | mavlink.MAV_SYS_STATUS_AHRS)
            return self.mav.sys_status_encode(SENSORS, SENSORS, health, 250, 16200, 1200, 90,
                                              0, 0, 0, 0, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            roll, pitch = state.roll_rad, state.pitch_rad
            return self.mav.attitude_quaternion_encode(
                boot_ms, *quaternion_wxyz(roll, pitch, wrap_pi(yaw)), 0.0, 0.0,
                state.yaw_rate_radps, [0.0] * 4)
        if msg_id == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            roll, pitch = state.roll_rad, state.pitch_rad
            nan21 = [float("nan")] + [0.0] * 20
            return self.mav.odometry_encode(
                int(round(now_s * 1e6)), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                *map(float, pos), quaternion_wxyz(roll, pitch, wrap_pi(yaw)),
                *self._body_velocity(vel), 0.0, 0.0, state.yaw_rate_radps, nan21, nan21, 0,
                mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)
        if msg_id == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            # As PX4 SIH reports its simulated battery: 16.2 V, 100 %.
            return self.mav.battery_status_encode(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                [16200] + [65535] * 9, -1, -1, -1, 100, 0, mavlink.MAV_BATTERY_CHARGE_STATE_OK,
                [0] * 4, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_ALTITUDE:
            h = float(self.dynamics.params.ground_z_m - pos[2])
            amsl = p.home_alt_amsl_m + h
            return self.mav.altitude_encode(int(round(now_s * 1e6)), amsl, amsl, h, h, h,
                                            float("nan"))
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            if not self.estimator_ready:
                return None  # PX4 sets home once its estimator has a global position
            return self.mav.home_position_encode(
                int(round(p.home_lat_deg * 1e7)), int(round(p.home_lon_deg * 1e7)),
                int(round(p.home_alt_amsl_m * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                0.0, 0.0, 0.0, int(round(now_s * 1e6)))
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            version = (1 << 24) | (14 << 16) | (0 << 8) | 255  # 1.14.0 official release
            return self.mav.autopilot_version_encode(PX4_CAPABILITIES, version, version, 0, 0,
                                                     [0] * 8,
                                                     [0] * 8, [0] * 8, 0, 0, 1)
        return None

    def _body_velocity(self, vel_ned: np.ndarray) -> tuple[float, float, float]:
        """Velocity in the body FRD frame (yaw only: the tilt is small) [m/s]."""
        c, s = math.cos(self.dynamics.state.yaw_rad), math.sin(self.dynamics.state.yaw_rad)
        return (float(c * vel_ned[0] + s * vel_ned[1]), float(-s * vel_ned[0] + c * vel_ned[1]),
                float(vel_ned[2]))

    def _latlon_deg(self, pos_ned: np.ndarray) -> tuple[float, float]:
        p = self.params
        lat = p.home_lat_deg + math.degrees(float(pos_ned[0]) / EARTH_RADIUS_M)
        lon = p.home_lon_deg + math.degrees(
            float(pos_ned[1]) / (EARTH_RADIUS_M * math.cos(math.radians(p.home_lat_deg))))
        return lat, lon


def _int_or(value: float, default: int) -> int:
    """``int(value)`` for finite floats, else ``default`` (NaN params are normal)."""
    return int(value) if math.isfinite(value) else default


def distance_sensor(mav: Any, boot_ms: int, reading: Any) -> Any:
    """DISTANCE_SENSOR (132) of a downward laser rangefinder ``reading`` (sensors.RangeReading)."""
    cm = int(round(reading.distance_m * 100))
    return mav.distance_sensor_encode(
        boot_ms, int(round(reading.min_m * 100)), int(round(reading.max_m * 100)),
        min(max(cm, 0), 65534), mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
        mavlink.MAV_SENSOR_ROTATION_PITCH_270,
        min(int(round((reading.noise_m * 100) ** 2)), 254),  # variance [cm^2]; 255 = unknown
        signal_quality=100 if reading.valid else 1)
