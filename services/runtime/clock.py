"""Time as services see it: the wall clock in flight, the simulation clock in simulation.

Every stamp and every freshness check goes through a :class:`Clock`, so a lockstep simulation
can run faster than real time and stay deterministic. Timeouts that guard against a dead peer
(e.g. waiting for a message) stay in wall time.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Protocol

import zenoh

from schemas import Clock as ClockMsg
from schemas import DecodeError, decode, keys

log = logging.getLogger("padland.clock")


class Clock(Protocol):
    """Source of the current time in nanoseconds."""

    def now_ns(self) -> int:
        """The current time [ns]."""
        ...

    def close(self) -> None:
        """Release what the clock holds."""
        ...


class WallClock:
    """System real-time clock (comparable across processes and machines with NTP)."""

    def now_ns(self) -> int:
        """Wall time [ns since the epoch]."""
        return time.time_ns()

    def close(self) -> None:
        """Nothing to release."""


class SimClock:
    """The newest time published by the simulator on ``padland/<vehicle>/sim/clock``.

    Before the first clock message it reads 0. ``cond`` (the bus's condition) is notified on
    each tick so that loops waiting for sim-time deadlines re-check.
    """

    def __init__(self, session: zenoh.Session, vehicle: str,
                 cond: threading.Condition | None = None) -> None:
        self._now_ns = 0
        self._cond = cond
        self._key = keys.stream_key(vehicle, keys.SIM_CLOCK)
        self._sub: Any = session.declare_subscriber(self._key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(self._key, sample.payload.to_bytes(), ClockMsg)
        except DecodeError as exc:
            log.warning("ignored clock tick: %s", exc)
            return
        # Sim time never runs backwards for its readers.
        self._now_ns = max(self._now_ns, msg.header.stamp_ns)
        if self._cond is not None:
            with self._cond:
                self._cond.notify_all()

    def now_ns(self) -> int:
        """Sim time [ns since sim start], 0 before the first tick."""
        return self._now_ns

    def close(self) -> None:
        """Undeclare the clock subscriber."""
        self._sub.undeclare()
