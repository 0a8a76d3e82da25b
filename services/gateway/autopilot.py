"""What the autopilot has said: filter its MAVLink messages and keep the newest of each.

Pure: takes decoded pymavlink message objects (anything with ``get_type()``,
``get_srcSystem()``, ``get_srcComponent()`` and the MAVLink fields as attributes); no I/O.
Only messages from the autopilot (``target_system``/``target_component``) count, and its
HEARTBEAT only with autopilot MAV_AUTOPILOT_PX4: pymavlink's own ``wait_heartbeat`` would accept
any component's (a camera's, a GCS's).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from schemas import FlightMode, LandedState
from services.gateway import px4_protocol as px4

MAV_SENSOR_ROTATION_PITCH_270 = 25  # DISTANCE_SENSOR.orientation of a downward sensor
RANGEFINDER_TIMEOUT_MS = 500  # [ms] older readings (autopilot time) are not published
HISTORY_LEN = 300  # LOCAL_POSITION_NED kept (10 s at PX4's 30 Hz)
REBOOT_BACKSTEP_MS = 2000  # [ms] a LOCAL_POSITION_NED this much older than the last: reboot


class Pose(NamedTuple):
    """The autopilot's estimates at one of its times.

    Local NED position [m], attitude [rad] and local NED velocity [m/s].
    """

    position_ned_m: tuple[float, float, float]
    yaw_rad: float
    roll_rad: float
    pitch_rad: float
    velocity_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class AutopilotView:
    """The newest autopilot state; :meth:`accept` returns what a message was.

    Attributes mirror the messages: ``flight_mode``/``armed`` (HEARTBEAT), ``home_altitude_m``
    (HOME_POSITION, AMSL), ``time_boot_ms``/``position_ned_m``/``velocity_ned_mps``
    (LOCAL_POSITION_NED), ``roll_rad``/``pitch_rad``/``yaw_rad`` (ATTITUDE), ``landed_state``
    (EXTENDED_SYS_STATE), ``rangefinder_m``/``rangefinder_boot_ms`` (the newest downward
    DISTANCE_SENSOR inside its own min/max range; see :attr:`fresh_rangefinder_m`).
    """

    target_system: int = 1
    target_component: int = px4.MAV_COMP_ID_AUTOPILOT1
    own_system: int = 1
    own_component: int = px4.MAV_COMP_ID_ONBOARD_COMPUTER
    heartbeat_seen: bool = False
    flight_mode: FlightMode = FlightMode.UNKNOWN
    armed: bool = False
    home_altitude_m: float | None = None
    time_boot_ms: int = 0
    position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    landed_state: LandedState = LandedState.UNDEFINED
    rangefinder_m: float | None = None
    rangefinder_boot_ms: int = 0
    home_z_m: float = 0.0  # HOME_POSITION.z: the local NED z of home [m]
    system_status: int = 0  # HEARTBEAT MAV_STATE (5 CRITICAL: PX4 in a failsafe)
    reboots: int = 0  # time_boot_ms went back by more than REBOOT_BACKSTEP_MS
    lockstep_answered: bool = False  # padland's sim answered the lockstep handshake
    lockstep_granted: bool = False  # ... with 1: it will wait for our setpoints
    # (time_boot_ms, position, yaw, roll, pitch, velocity) of recent LOCAL_POSITION_NED, for
    # poses at a frame's time.
    history: deque = field(default_factory=lambda: deque(maxlen=HISTORY_LEN))

    def accept(self, msg: Any) -> str | None:
        """Take one message; returns its type name if it was the autopilot's and used.

        Returns None for bad data, other systems/components, a HEARTBEAT that is not PX4's,
        an ACK addressed to someone else, non-finite values, and message types not used.
        """
        kind = msg.get_type()
        if kind == "BAD_DATA" or (msg.get_srcSystem(), msg.get_srcComponent()) != (
                self.target_system, self.target_component):
            return None
        handler = getattr(self, f"_on_{kind.lower()}", None)
        return kind if handler is not None and handler(msg) else None

    def _on_heartbeat(self, msg: Any) -> bool:
        if msg.autopilot != px4.MAV_AUTOPILOT_PX4:
            return False
        self.heartbeat_seen = True
        self.system_status = int(msg.system_status)
        self.flight_mode = px4.decode_custom_mode(msg.custom_mode)
        self.armed = px4.is_armed(msg.base_mode)
        return True

    def _on_home_position(self, msg: Any) -> bool:
        self.home_altitude_m = msg.altitude / 1000.0  # [mm] AMSL
        if math.isfinite(msg.z):
            self.home_z_m = float(msg.z)  # PX4's local z at rest is not 0 (SIH: -0.6..0.56 m)
        return True

    def _on_local_position_ned(self, msg: Any) -> bool:
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if not all(math.isfinite(v) for v in values):
            return False
        if int(msg.time_boot_ms) + REBOOT_BACKSTEP_MS < self.time_boot_ms:
            self.reboots += 1  # the autopilot's clock restarted: it rebooted
            self.lockstep_answered = False
        self.time_boot_ms = int(msg.time_boot_ms)
        self.position_ned_m = (float(msg.x), float(msg.y), float(msg.z))
        self.velocity_ned_mps = (float(msg.vx), float(msg.vy), float(msg.vz))
        self.history.append((self.time_boot_ms, self.position_ned_m, self.yaw_rad,
                             self.roll_rad, self.pitch_rad, self.velocity_ned_mps))
        return True

    def _on_attitude(self, msg: Any) -> bool:
        if not all(math.isfinite(v) for v in (msg.roll, msg.pitch, msg.yaw)):
            return False
        self.roll_rad, self.pitch_rad, self.yaw_rad = float(msg.roll), float(msg.pitch), float(
            msg.yaw)
        return True

    def _on_distance_sensor(self, msg: Any) -> bool:
        if msg.orientation != MAV_SENSOR_ROTATION_PITCH_270:  # only a downward one
            return False
        in_range = msg.min_distance <= msg.current_distance <= msg.max_distance
        self.rangefinder_m = msg.current_distance / 100.0 if in_range else None  # [cm]
        self.rangefinder_boot_ms = int(msg.time_boot_ms)
        return True

    @property
    def fresh_rangefinder_m(self) -> float | None:
        """The rangefinder reading [m], None if absent or stale.

        Stale: older than the newest LOCAL_POSITION_NED by more than RANGEFINDER_TIMEOUT_MS
        (autopilot time).
        """
        age_ms = self.time_boot_ms - self.rangefinder_boot_ms
        if self.rangefinder_m is None or not 0 <= age_ms <= RANGEFINDER_TIMEOUT_MS:
            return None
        return self.rangefinder_m

    def _on_extended_sys_state(self, msg: Any) -> bool:
        self.landed_state = px4.decode_landed_state(msg.landed_state)
        return True

    def _on_statustext(self, msg: Any) -> bool:
        return True  # the shell keeps the text (services.gateway.statustext)

    def _on_named_value_int(self, msg: Any) -> bool:
        name = msg.name.encode() if isinstance(msg.name, str) else bytes(msg.name)
        if name.rstrip(b"\0") != px4.LOCKSTEP_NAME:
            return False
        self.lockstep_answered = True
        self.lockstep_granted = msg.value == 1
        return True

    def _on_command_ack(self, msg: Any) -> bool:
        # MAVLink 2 extension fields; 0 (or absent, MAVLink 1) means "to whom it may concern".
        ts = getattr(msg, "target_system", 0) or 0
        tc = getattr(msg, "target_component", 0) or 0
        return (ts in (0, self.own_system)) and (tc in (0, self.own_component))

    def pose_at(self, time_boot_ms: int) -> Pose:
        """The pose at the autopilot time ``time_boot_ms``.

        The newest LOCAL_POSITION_NED not after it, with the attitude received before it (a
        frame's pose, not the one at its late arrival); the newest of all if none is that old.
        """
        for t_ms, pos, yaw, roll, pitch, vel in reversed(self.history):
            if t_ms <= time_boot_ms:
                return Pose(pos, yaw, roll, pitch, vel)
        return Pose(self.position_ned_m, self.yaw_rad, self.roll_rad, self.pitch_rad,
                    self.velocity_ned_mps)

    @property
    def height_m(self) -> float:
        """Height above home: HOME_POSITION's local z minus z [m] (PX4's z at rest is not 0)."""
        return self.home_z_m - self.position_ned_m[2]
