"""The companion-lost end: when the pipeline upstream goes silent, hand over to the autopilot.

Pure: the shell reports each controller setpoint (:meth:`CompanionWatch.on_setpoint`) and
calls :meth:`CompanionWatch.step` every loop with the bus clock and whether the vehicle is in
OFFBOARD under the mission; it sends the commands returned. The gateway's zero-velocity hold
masks a short loss (a restarting service); a loss longer than ``timeout_s`` is no longer
masked: the vehicle is handed to the autopilot, which ends the flight itself.

Actions (``action``):
- ``land``: PX4 Hold (DO_SET_MODE AUTO.LOITER) for ``hold_s``, then NAV_LAND where it is.
- ``rtl``: NAV_RETURN_TO_LAUNCH (PX4 climbs to RTL_RETURN_ALT, flies home and lands).

"Fresh" is a setpoint derived from a newer frame than any before (a larger ``stamp_ns``): a
controller repeating itself on old data does not count. Times are the bus clock (sim time in
simulation), like the mission's timeouts.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from services.gateway import px4_protocol as px4

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
NS_PER_S = 1e9
ACTIONS = ("land", "rtl")


class WatchState(StrEnum):
    """Where the companion-lost watch stands."""

    WATCHING = "watching"  # the pipeline is (or may become) live
    HOLDING = "holding"  # lost: autopilot Hold, NAV_LAND after hold_s (action land)
    HANDED_OVER = "handed_over"  # the autopilot ends the flight (NAV_LAND or RTL sent)


@dataclass(frozen=True)
class Handover:
    """A command for the autopilot, and the log line that says why."""

    command: int
    params: px4.Params
    reason: str


def hold_params() -> px4.Params:
    """MAV_CMD_DO_SET_MODE to AUTO.LOITER (PX4's Hold): p1 custom, p2 AUTO, p3 LOITER."""
    return (float(px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(px4.Px4MainMode.AUTO),
            float(px4.Px4AutoSubMode.LOITER), 0.0, 0.0, 0.0, 0.0)


class CompanionWatch:
    """Decides when the companion pipeline is lost and what the autopilot is told.

    Args:
        timeout_s: bus-clock time without a fresh setpoint, in OFFBOARD, before the handover.
        action: ``land`` (hold, then land here) or ``rtl``.
        hold_s: how long the ``land`` action holds before NAV_LAND.

    Raises:
        ValueError: for an unknown action or a non-positive time.
    """

    def __init__(self, timeout_s: float = 10.0, action: str = "land", hold_s: float = 2.0) -> None:
        if action not in ACTIONS or not timeout_s > 0.0 or hold_s < 0.0:
            raise ValueError(f"need action in {ACTIONS}, timeout_s > 0, hold_s >= 0; got "
                             f"{action!r}, {timeout_s!r}, {hold_s!r}")
        self.timeout_s = timeout_s
        self.action = action
        self.hold_s = hold_s
        self.state = WatchState.WATCHING
        self._newest_stamp_ns = -1
        self._fresh_at_s: float | None = None  # bus time of the last fresh setpoint
        self._holding_since_s = 0.0

    def on_setpoint(self, stamp_ns: int, now_s: float) -> None:
        """A controller setpoint arrived at bus time ``now_s``."""
        if stamp_ns > self._newest_stamp_ns:
            self._newest_stamp_ns = stamp_ns
            self._fresh_at_s = now_s

    def silent_s(self, now_s: float) -> float:
        """Bus time since the last fresh setpoint (0 before OFFBOARD started the count)."""
        return 0.0 if self._fresh_at_s is None else now_s - self._fresh_at_s

    def step(self, now_s: float, in_offboard: bool) -> list[Handover]:
        """Advance; returns the commands to send now."""
        if self.state is WatchState.WATCHING:
            if not in_offboard:
                self._fresh_at_s = None  # the count starts when OFFBOARD does
                return []
            if self._fresh_at_s is None:
                self._fresh_at_s = now_s
            silent_s = self.silent_s(now_s)
            if silent_s <= self.timeout_s:
                return []
            why = f"nothing fresh from the pipeline for {silent_s:.1f} s (> {self.timeout_s:g} s)"
            if self.action == "rtl":
                self.state = WatchState.HANDED_OVER
                return [Handover(MAV_CMD_NAV_RETURN_TO_LAUNCH, (0.0,) * 7,
                                 f"companion lost: {why}: autopilot RTL")]
            self.state = WatchState.HOLDING
            self._holding_since_s = now_s
            return [Handover(px4.MAV_CMD_DO_SET_MODE, hold_params(),
                             f"companion lost: {why}: autopilot Hold, land in {self.hold_s:g} s")]
        if self.state is WatchState.HOLDING and now_s - self._holding_since_s >= self.hold_s:
            self.state = WatchState.HANDED_OVER
            return [Handover(px4.MAV_CMD_NAV_LAND, px4.land_params(),
                             "companion lost: autopilot lands where it is")]
        return []
