"""What the autopilot has said: filter its MAVLink messages and keep the newest of each.

Pure: takes decoded pymavlink message objects (anything with ``get_type()``,
``get_srcSystem()``, ``get_srcComponent()`` and the MAVLink fields as attributes); no I/O.
Only messages from the autopilot (``target_system``/``target_component``) count, and its
HEARTBEAT only with autopilot MAV_AUTOPILOT_PX4: pymavlink's own ``wait_heartbeat`` would accept
any component's (a camera's, a GCS's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from schemas import FlightMode, LandedState
from services.gateway import px4_protocol as px4


@dataclass
class AutopilotView:
    """The newest autopilot state; :meth:`accept` returns what a message was.

    Attributes mirror the messages: ``flight_mode``/``armed`` (HEARTBEAT), ``home_altitude_m``
    (HOME_POSITION, AMSL), ``time_boot_ms``/``position_ned_m``/``velocity_ned_mps``
    (LOCAL_POSITION_NED), ``roll_rad``/``pitch_rad``/``yaw_rad`` (ATTITUDE), ``landed_state``
    (EXTENDED_SYS_STATE).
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
        self.flight_mode = px4.decode_custom_mode(msg.custom_mode)
        self.armed = px4.is_armed(msg.base_mode)
        return True

    def _on_home_position(self, msg: Any) -> bool:
        self.home_altitude_m = msg.altitude / 1000.0  # [mm] AMSL
        return True

    def _on_local_position_ned(self, msg: Any) -> bool:
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if not all(math.isfinite(v) for v in values):
            return False
        self.time_boot_ms = int(msg.time_boot_ms)
        self.position_ned_m = (float(msg.x), float(msg.y), float(msg.z))
        self.velocity_ned_mps = (float(msg.vx), float(msg.vy), float(msg.vz))
        return True

    def _on_attitude(self, msg: Any) -> bool:
        if not all(math.isfinite(v) for v in (msg.roll, msg.pitch, msg.yaw)):
            return False
        self.roll_rad, self.pitch_rad, self.yaw_rad = float(msg.roll), float(msg.pitch), float(
            msg.yaw)
        return True

    def _on_extended_sys_state(self, msg: Any) -> bool:
        self.landed_state = px4.decode_landed_state(msg.landed_state)
        return True

    def _on_command_ack(self, msg: Any) -> bool:
        # MAVLink 2 extension fields; 0 (or absent, MAVLink 1) means "to whom it may concern".
        ts = getattr(msg, "target_system", 0) or 0
        tc = getattr(msg, "target_component", 0) or 0
        return (ts in (0, self.own_system)) and (tc in (0, self.own_component))

    @property
    def height_m(self) -> float:
        """Height above the local origin (home), -z [m]."""
        return -self.position_ned_m[2]
