"""PX4's mission protocol (mission, geofence, rally) for the stand-in: a plan store, empty at boot.

Pure: pymavlink messages in, replies out. The stand-in flies no mission; it keeps what a ground
station uploads so the ground station's sync (download after connect, upload, clear) completes
as against PX4.

PX4 behaviour followed (``src/modules/mavlink/mavlink_mission.cpp``; the empty-plan answers
checked against PX4 SIH here):

* MISSION_REQUEST_LIST(mission_type) -> MISSION_COUNT(count, mission_type) addressed to the
  requester; PX4 SIH answers count 0 for mission, fence and rally at boot.
* MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT; a sequence outside the plan -> MISSION_ACK
  MAV_MISSION_INVALID_SEQUENCE.
* Upload: MISSION_COUNT(n) -> MISSION_REQUEST_INT(0) ... each MISSION_ITEM_INT(seq) ->
  MISSION_REQUEST_INT(seq + 1), after the last MISSION_ACK ACCEPTED; n = 0 clears and ACKs.
  An item out of sequence is asked for again.
* MISSION_CLEAR_ALL(mission_type) -> MISSION_ACK ACCEPTED.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

MAV_MISSION_ACCEPTED = 0
MAV_MISSION_INVALID_SEQUENCE = 13
MISSION_TYPES = (0, 1, 2)  # MAV_MISSION_TYPE_MISSION, _FENCE, _RALLY
MAV_MISSION_TYPE_ALL = 255  # MISSION_CLEAR_ALL only


@dataclass
class _Upload:
    count: int
    items: list[Any] = field(default_factory=list)


class MissionStore:
    """Plans by mission type; :meth:`handle` answers the mission protocol.

    Args:
        mav: the ``MAVLink`` instance used as a message factory.
    """

    def __init__(self, mav: Any) -> None:
        self.mav = mav
        self.plans: dict[int, list[Any]] = {t: [] for t in MISSION_TYPES}
        self._uploads: dict[tuple[int, int, int], _Upload] = {}

    def _ack(self, msg: Any, mission_type: int, result: int) -> Any:
        return self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                           mission_type)

    def _request(self, msg: Any, seq: int, mission_type: int) -> Any:
        return self.mav.mission_request_int_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                   seq, mission_type)

    def handle(self, msg: Any) -> list[Any] | None:
        """Answer a mission-protocol message; None if ``msg`` is not one."""
        kind = msg.get_type()
        mission_type = int(getattr(msg, "mission_type", 0) or 0)
        if kind == "MISSION_CLEAR_ALL" and mission_type == MAV_MISSION_TYPE_ALL:
            self.plans = {t: [] for t in MISSION_TYPES}
            return [self._ack(msg, mission_type, MAV_MISSION_ACCEPTED)]
        if kind.startswith("MISSION_") and mission_type not in MISSION_TYPES:
            return [self._ack(msg, mission_type, 5)]  # MAV_MISSION_UNSUPPORTED
        peer = (msg.get_srcSystem(), msg.get_srcComponent(), mission_type)
        if kind == "MISSION_REQUEST_LIST":
            return [self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                  len(self.plans[mission_type]), mission_type)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            plan = self.plans[mission_type]
            if not 0 <= msg.seq < len(plan):
                return [self._ack(msg, mission_type, MAV_MISSION_INVALID_SEQUENCE)]
            item = plan[msg.seq]
            return [self.mav.mission_item_int_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), msg.seq, item.frame, item.command,
                int(msg.seq == 0), item.autocontinue, item.param1, item.param2, item.param3,
                item.param4, item.x, item.y, item.z, mission_type)]
        if kind == "MISSION_COUNT":
            if msg.count == 0:
                self.plans[mission_type] = []
                self._uploads.pop(peer, None)
                return [self._ack(msg, mission_type, MAV_MISSION_ACCEPTED)]
            self._uploads[peer] = _Upload(int(msg.count))
            return [self._request(msg, 0, mission_type)]
        if kind == "MISSION_ITEM_INT":
            upload = self._uploads.get(peer)
            if upload is None:
                return []
            if msg.seq != len(upload.items):
                return [self._request(msg, len(upload.items), mission_type)]
            upload.items.append(msg)
            if len(upload.items) < upload.count:
                return [self._request(msg, len(upload.items), mission_type)]
            self.plans[mission_type] = upload.items
            del self._uploads[peer]
            return [self._ack(msg, mission_type, MAV_MISSION_ACCEPTED)]
        if kind == "MISSION_CLEAR_ALL":
            self.plans[mission_type] = []
            return [self._ack(msg, mission_type, MAV_MISSION_ACCEPTED)]
        if kind == "MISSION_ACK":
            return []
        return None
