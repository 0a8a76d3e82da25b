"""One MAVLink link of the PX4 stand-in: its streams, their rates, and what only that link gets.

Pure: times are sim time [s]; messages are built by the stand-in (``build(msg_id, now_s)``).

PX4 runs one MAVLink instance per link, each with its own stream set and rates
(``src/modules/mavlink/mavlink_main.cpp``, ``Mavlink::configure_streams_to_default``). SITL starts
the offboard-API link (to UDP 14540) in *onboard* mode and the GCS link (to 14550) in *normal*
mode. The rates below are the ones there for the messages the stand-in produces; on the onboard
link they match what PX4 SIH sent here (ATTITUDE ~98/s, GLOBAL_POSITION_INT ~49/s,
LOCAL_POSITION_NED and ODOMETRY ~29/s, EXTENDED_SYS_STATE and SYS_STATUS 5/s, HOME_POSITION and
BATTERY_STATUS 0.5/s, measured over 3 s).

Per link, as PX4:

* MAV_CMD_SET_MESSAGE_INTERVAL changes that link's rate only (the command is handled by the
  receiving instance); interval -1 disables, 0 restores the default; a message PX4 cannot stream
  is answered FAILED (what PX4 SIH answered for an unknown id).
* STATUSTEXT goes only to a link that has seen a HEARTBEAT of type GCS (``Mavlink::
  is_gcs_connected``; verified on SIH: an ONBOARD_CONTROLLER client on 14540 gets none). Texts
  from before that are not replayed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

DUE_SLACK_S = 1e-6  # [s] a stream due within this of now is due now (float sums of periods)
MAV_TYPE_GCS = mavlink.MAV_TYPE_GCS  # 6

_M = mavlink
ONBOARD_RATES_HZ: dict[int, float] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    _M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    _M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}
NORMAL_RATES_HZ: dict[int, float] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    _M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}
# Messages the stand-in can stream when a client asks (SET_MESSAGE_INTERVAL), besides the above.
STREAMABLE = set(ONBOARD_RATES_HZ) | {_M.MAVLINK_MSG_ID_ALTITUDE}


class LinkStreams:
    """The periodic messages and STATUSTEXT policy of one link.

    Args:
        rates_hz: default rate per message id [Hz] (ONBOARD_RATES_HZ, NORMAL_RATES_HZ).
        name: for logs (e.g. ``"offboard"``, ``"gcs"``).
    """

    def __init__(self, rates_hz: dict[int, float], name: str = "link") -> None:
        self.name = name
        self._default_s = {m: 1.0 / r for m, r in rates_hz.items()}
        self.intervals_s: dict[int, float] = dict(self._default_s)
        self._next_due_s: dict[int, float] = dict.fromkeys(self.intervals_s, 0.0)
        self._sent_at_s: dict[int, float] = {}  # msg id -> sim time of its newest message
        self.gcs_seen = False
        self._text_cursor = 0

    def observe(self, msg: Any) -> None:
        """Note what the peer's messages say about it (a GCS HEARTBEAT enables STATUSTEXT)."""
        if msg.get_type() == "HEARTBEAT" and msg.type == MAV_TYPE_GCS:
            self.gcs_seen = True

    def set_interval(self, msg_id: int, interval_us: float, now_s: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL on this link; returns the MAV_RESULT."""
        if msg_id not in STREAMABLE or not math.isfinite(interval_us):
            return mavlink.MAV_RESULT_FAILED
        if interval_us < 0:
            self.intervals_s[msg_id] = math.inf
        elif interval_us == 0:
            self.intervals_s[msg_id] = self._default_s.get(msg_id, math.inf)
        else:
            self.intervals_s[msg_id] = interval_us * 1e-6
        self._next_due_s[msg_id] = min(self._next_due_s.get(msg_id, now_s), now_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def interval_s(self, msg_id: int) -> float:
        """The current interval of ``msg_id`` on this link [s] (inf: not streamed)."""
        return self.intervals_s.get(msg_id, math.inf)

    def due(self, now_s: float, build: Callable[[int, float], Any | None],
            texts: list[Any]) -> list[Any]:
        """The periodic messages due at ``now_s`` (each at most once), then new STATUSTEXTs.

        Args:
            now_s: sim time [s].
            build: builds a message by id at a time (None if it cannot now).
            texts: every STATUSTEXT the autopilot has said so far (append-only).
        """
        out = []
        for msg_id, interval_s in self.intervals_s.items():
            if math.isinf(interval_s) or now_s + DUE_SLACK_S < self._next_due_s[msg_id]:
                continue
            nxt = self._next_due_s[msg_id] + interval_s
            self._next_due_s[msg_id] = nxt if nxt > now_s + DUE_SLACK_S else now_s + interval_s
            built = build(msg_id, now_s)
            if built is not None:
                out.append(built)
                self._sent_at_s[msg_id] = now_s
        if self.gcs_seen:
            out.extend(texts[self._text_cursor:])
        self._text_cursor = len(texts)
        return out


    def sample(self, msg_id: int, now_s: float, build: Callable[[int, float], Any | None],
               again: bool = False) -> list[Any]:
        """``msg_id`` at ``now_s`` outside its stream, unless the stream sent it at this instant.

        A lockstep frame's pose: the client then has the state at the frame's instant whatever
        the stream's phase. ``again`` sends it even so (a client that missed the earlier one).
        """
        if not again and abs(self._sent_at_s.get(msg_id, -math.inf) - now_s) <= DUE_SLACK_S:
            return []
        built = build(msg_id, now_s)
        if built is None:
            return []
        self._sent_at_s[msg_id] = now_s
        return [built]


def quaternion_wxyz(roll_rad: float, pitch_rad: float, yaw_rad: float) -> list[float]:
    """The attitude quaternion [w, x, y, z] of ZYX Euler angles (MAVLink's convention)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def euler_from_quaternion(q: list[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a quaternion [w, x, y, z]."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def timesync_reply(mav: Any, msg: Any, now_s: float) -> list[Any]:
    """PX4's answer to a TIMESYNC request (tc1 == 0): tc1 = its time [ns], ts1 echoed.

    ``src/modules/mavlink/mavlink_timesync.cpp``; PX4 SIH answered ``tc1`` = its boot time in
    ns and the request's ``ts1``. Replies (tc1 != 0) are not answered.
    """
    if msg.tc1 != 0:
        return []
    return [mav.timesync_encode(int(round(now_s * 1e9)), msg.ts1)]


def ping_reply(mav: Any, msg: Any) -> list[Any]:
    """PX4's answer to a PING request (target 0/0): the same time and seq, to the sender.

    ``MavlinkReceiver::handle_message_ping``; PX4 SIH answered exactly so.
    """
    if msg.target_system != 0 or msg.target_component != 0:
        return []
    return [mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())]
