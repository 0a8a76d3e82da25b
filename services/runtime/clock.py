"""Time as services see it: the wall clock in flight, the simulation clock in simulation.

Every stamp and every freshness check goes through a :class:`Clock`, so a lockstep simulation
can run faster than real time and stay deterministic. Timeouts that guard against a dead peer
(e.g. waiting for a message) stay in wall time.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import zenoh

from schemas import Clock as ClockMsg
from schemas import DecodeError, decode, keys
from services.runtime.guard import ClockGuard, InputGuard, decode_reason

log = logging.getLogger("padland.clock")

# [ns] a frame's stamp lies at most this far after the sim's tick of its instant (the sim's stamp
# jitter is bounded to 3 sigma, 3 ms by default); less than a camera period up to 60 FPS.
LOCKSTEP_STAMP_SLACK_NS = 10_000_000


def lockstep_instant_ns(clock_ns: int, stamp_ns: int) -> int | None:
    """The sim instant of a message stamped like its frame, ``stamp_ns``; None before its tick.

    In lockstep the sim's clock is paused at the frame, whose stamp may lie after it (jitter):
    the instant is the earlier of the two, once the frame's own tick has come. The tick is sent
    before the frame, but on another key and callback: a service may see the frame (or what
    was derived from it) while its clock still reads the frame before's instant.
    """
    if clock_ns < stamp_ns - LOCKSTEP_STAMP_SLACK_NS:
        return None
    return min(stamp_ns, clock_ns)


def lockstep_behind(newest_ns: int | None, clock_ns: int, stamp_ns: int) -> bool:
    """Whether a stream has not reached the lockstep instant of a frame stamped ``stamp_ns``.

    ``newest_ns`` is the stream's newest stamp (None: none yet); also true while the frame's
    tick has not come. A lockstep service waits for it, so that a run repeats.
    """
    needed_ns = lockstep_instant_ns(clock_ns, stamp_ns)
    return needed_ns is None or newest_ns is None or newest_ns < needed_ns


class Clock(Protocol):
    """Source of the current time in nanoseconds.

    ``ticked``: whether it reads a time at all (a sim clock reads 0 until its first tick).
    """

    ticked: bool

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

    ticked = True  # the wall clock always reads the time

    def close(self) -> None:
        """Nothing to release."""


class SimClock:
    """The newest time published by the simulator on ``padland/<vehicle>/sim/clock``.

    Before the first clock message it reads 0. Ticks pass ``guard`` (vehicle, pinned session,
    sequence) and a :class:`~services.runtime.guard.ClockGuard` (forward only, by at most
    ``max_step_s``), so one tick of 2**62 ns cannot freeze the service's time. Rejected ticks go
    to ``on_reject(key, reason, text)`` (counted and rate-limited by the bus). ``cond`` (the
    bus's condition) guards the checks and is notified on each tick so that loops waiting for
    sim-time deadlines re-check.
    """

    def __init__(self, session: zenoh.Session, vehicle: str,
                 cond: threading.Condition | None = None, guard: InputGuard | None = None,
                 on_reject: Callable[[str, str, str], None] | None = None,
                 max_step_s: float = 5.0, resync_s: float = 2.0) -> None:
        self._cond = cond or threading.Condition()
        self._guard = guard
        self._clock = ClockGuard(max_step_s, resync_s)
        self._on_reject = on_reject or (lambda key, reason, text: log.warning(
            "ignored clock tick (%s): %s", reason, text))
        self._key = keys.stream_key(vehicle, keys.SIM_CLOCK)
        self._sub: Any = session.declare_subscriber(self._key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(self._key, sample.payload.to_bytes(), ClockMsg)
        except DecodeError as exc:
            self._on_reject(self._key, decode_reason(exc), str(exc))
            return
        stamp_ns = msg.header.stamp_ns
        with self._cond:
            now_s = time.monotonic()
            reason = (self._guard.check(self._key, msg.header, None, now_s)
                      if self._guard is not None else None) or self._clock.check(stamp_ns, now_s)
            if reason is None:
                self._cond.notify_all()
        if reason is not None:
            self._on_reject(self._key, reason, f"tick at {stamp_ns} ns, clock at "
                                               f"{self._clock.now_ns} ns")

    def now_ns(self) -> int:
        """Sim time [ns since sim start], 0 before the first tick."""
        return self._clock.now_ns

    @property
    def ticked(self) -> bool:
        """Whether a tick has been accepted: before it, the time reads 0, not the sim's."""
        return self._clock.ticked

    def close(self) -> None:
        """Undeclare the clock subscriber."""
        self._sub.undeclare()
