"""The setpoint stream policy: forward new setpoints, repeat the newest, fall back to hold.

Pure: times are passed in. The stream's rate is kept in wall time (PX4 judges the link by its
own clock); freshness is judged by the bus clock (the sim clock in simulation) against the
setpoint's ``stamp_ns``, so a paused lockstep sim does not make its last setpoint stale.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas import Setpoint
from services.gateway.px4_protocol import PositionTarget, hold_target, setpoint_target

NS_PER_S = 1e9


@dataclass(frozen=True)
class StreamSend:
    """One SET_POSITION_TARGET_LOCAL_NED to write, and whether it is the watchdog's hold."""

    target: PositionTarget
    hold: bool


class SetpointStream:
    """Decides what to stream and when.

    Args:
        rate_hz: minimum send rate of the stream [Hz].
        timeout_s: a setpoint older than this (bus clock minus its stamp) is replaced by hold.
    """

    def __init__(self, rate_hz: float, timeout_s: float) -> None:
        if not rate_hz > 0.0 or not timeout_s > 0.0:
            raise ValueError(f"need rate_hz > 0 and timeout_s > 0, got {rate_hz!r}, {timeout_s!r}")
        self.period_s = 1.0 / rate_hz
        self.timeout_s = timeout_s
        self.latest: Setpoint | None = None
        self._next_send_s: float | None = None

    def on_setpoint(self, setpoint: Setpoint, now_s: float) -> PositionTarget:
        """A new controller setpoint: returns the target to send now (it restarts the period).

        Args:
            setpoint: the controller's message.
            now_s: wall (monotonic) time [s].
        """
        self.latest = setpoint
        self._next_send_s = now_s + self.period_s
        return setpoint_target(setpoint)

    def accept(self, setpoint: Setpoint, now_s: float,
               clock_now_ns: int) -> tuple[PositionTarget, bool]:
        """A new controller setpoint: the target to send now, and whether it is fresh.

        The one place the watchdog judges a new setpoint: one older than ``timeout_s`` by the
        bus clock is never forwarded; a zero-velocity hold with its ``time_boot_ms`` goes
        instead (so a lockstep sim still sees its frame answered).
        """
        target = self.on_setpoint(setpoint, now_s)
        if (clock_now_ns - setpoint.header.stamp_ns) / NS_PER_S > self.timeout_s:
            return hold_target(target.time_boot_ms), False
        return target, True

    def fresh(self, clock_now_ns: int) -> bool:
        """Whether the newest setpoint is within ``timeout_s`` of the bus clock."""
        return (self.latest is not None
                and (clock_now_ns - self.latest.header.stamp_ns) / NS_PER_S <= self.timeout_s)

    def due(self, now_s: float, clock_now_ns: int) -> StreamSend | None:
        """The periodic send if one is due at wall time ``now_s``, else None.

        The newest setpoint is repeated while fresh; otherwise a zero-velocity hold is sent. Both
        keep the newest setpoint's ``time_boot_ms`` (0 before any), so neither looks like the
        answer to a newer frame.
        """
        if self._next_send_s is not None and now_s < self._next_send_s:
            return None
        # Keep the phase unless we fell far behind (then restart from now).
        base = self._next_send_s if self._next_send_s is not None else now_s
        self._next_send_s = max(base + self.period_s, now_s)
        if self.latest is not None and self.fresh(clock_now_ns):
            return StreamSend(setpoint_target(self.latest), hold=False)
        old_ms = setpoint_target(self.latest).time_boot_ms if self.latest is not None else 0
        return StreamSend(hold_target(old_ms), hold=True)
