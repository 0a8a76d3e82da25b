"""The bus as every service sees it: typed publish/subscribe over one Zenoh session.

A service declares its subscriptions, then pulls decoded messages in one flat loop::

    with Bus(session, bus_settings, "tracker", stop) as bus:
        observations = bus.subscribe(keys.OBSERVATION, Observation)
        states = bus.publisher(keys.TRACK_STATE, TrackState)
        bus.announce()                      # liveliness token: "ready"
        while (received := bus.receive()) is not None:
            ...

Each subscription has a bounded slot: depth 1 keeps only the newest message (frames), a larger
depth is a FIFO that drops its oldest entry when full. Every payload is decoded and checked on
arrival, before it may take a slot, so garbage, a replay or a foreign publisher never displaces
a valid message (see :mod:`services.runtime.guard` for the checks). Each reject is counted per
key and reason (``detail["rejected:<service>/<topic>:<reason>"]``) and logged at most once per
key every ``REJECT_LOG_PERIOD_S``; it never reaches the service.
"""

from __future__ import annotations

import collections
import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import zenoh

from schemas import DecodeError, Header, Message, ServiceStatus, decode, encode, keys
from services.runtime.clock import Clock, SimClock, WallClock
from services.runtime.guard import InputGuard, decode_reason, reject_counter
from services.runtime.settings import BusSettings

M = TypeVar("M", bound=Message)
log = logging.getLogger("padland.bus")

REJECT_LOG_PERIOD_S = 5.0  # [s] at most one reject log line per key in this period


@dataclass
class Counters:
    """What a service has done on the bus; published as :class:`ServiceStatus`."""

    received: int = 0
    published: int = 0
    rejected: int = 0
    dropped: int = 0
    last_stamp_ns: int | None = None
    detail: dict[str, float | int | str] = field(default_factory=dict)

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to the service-specific counter ``detail[name]`` (created at 0)."""
        self.detail[name] = int(self.detail.get(name, 0)) + n


@dataclass(frozen=True)
class Received(Generic[M]):
    """One decoded message and the subscription it came from."""

    subscription: Subscription[M]
    message: M


class Subscription(Generic[M]):
    """A typed, bounded inbox slot for one key. Created by :meth:`Bus.subscribe`."""

    def __init__(self, bus: Bus, key: str, cls: type[M], depth: int) -> None:
        self.key = key
        self.cls = cls
        self._bus = bus
        self._inbox: collections.deque[M] = collections.deque(maxlen=depth)
        self._zenoh_sub: Any = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Runs on a Zenoh thread. Decoding (once, here) and checking before the slot means a
        # bad payload never pushes a good message out of a newest-only slot.
        bus = self._bus
        try:
            msg = decode(self.key, sample.payload.to_bytes(), self.cls)
        except DecodeError as exc:
            bus._reject(self.key, decode_reason(exc), str(exc))
            return
        header: Header = msg.header  # type: ignore[attr-defined]
        with bus._cond:
            reason = bus._guard.check(self.key, header, bus.clock.now_ns(), time.monotonic())
            if reason is None:
                if len(self._inbox) == self._inbox.maxlen:
                    bus.counters.dropped += 1
                self._inbox.append(msg)
                bus._cond.notify()
        if reason is not None:
            bus._reject(self.key, reason, f"{self.key}: seq {header.seq} of session "
                                          f"{header.session_id}, vehicle {header.vehicle!r}, "
                                          f"stamp {header.stamp_ns} ns")


class Publisher(Generic[M]):
    """A typed publisher that fills in ``header.seq`` and ``header.publish_wall_ns``."""

    def __init__(self, bus: Bus, key: str, cls: type[M], express: bool) -> None:
        self.key = key
        self.cls = cls
        self._bus = bus
        self._seq = 0
        congestion = (zenoh.CongestionControl.BLOCK
                      if bus.settings.zenoh_congestion_control == "block"
                      else zenoh.CongestionControl.DROP)
        self._pub = bus.session.declare_publisher(key, express=express,
                                                  congestion_control=congestion)

    def put(self, msg: M) -> None:
        """Encode and publish ``msg`` (its header's seq and publish time are set here).

        Raises:
            TypeError: if ``msg`` is not of the publisher's type.
        """
        if not isinstance(msg, self.cls):
            raise TypeError(f"{self.key} publishes {self.cls.__name__}, got {type(msg).__name__}")
        header: Header = msg.header  # type: ignore[attr-defined]
        header.session_id = self._bus.session_id
        header.seq = self._seq
        header.publish_wall_ns = time.time_ns()
        self._seq += 1
        self._pub.put(encode(msg))
        self._bus.counters.published += 1

    def undeclare(self) -> None:
        """Release the Zenoh publisher."""
        self._pub.undeclare()


class Bus:
    """One service's view of Zenoh: subscriptions, publishers, liveliness, status and clock.

    Use as a context manager: leaving it undeclares every subscriber, publisher and token (a
    callback subscriber left open would hang the process at exit). The Zenoh session itself
    belongs to the caller. ``clock`` overrides the clock ``settings.clock`` would choose.
    ``session_id`` is this bus's random publisher session, stamped on everything it publishes.
    """

    def __init__(
        self, session: zenoh.Session, settings: BusSettings, service: str,
        stop: threading.Event | None = None, clock: Clock | None = None,
    ) -> None:
        keys.key(settings.vehicle, service, keys.STATUS_TOPIC)  # validates both ids
        self.session = session
        self.settings = settings
        self.vehicle = settings.vehicle
        self.service = service
        self.stop = stop or threading.Event()
        self.counters = Counters()
        self._cond = threading.Condition()
        self._subs: list[Subscription[Any]] = []
        self._pubs: list[Publisher[Any]] = []
        self._token: Any = None
        self._last_reject_log: dict[str, float] = {}
        self._unlogged: dict[str, dict[str, int]] = {}
        self._rr = 0  # round-robin start index so one busy key cannot starve the others
        self.session_id = secrets.randbits(63) or 1
        self._status_seq = 0
        self._guard = InputGuard(self.vehicle, settings.max_time_jump_s,
                                 settings.session_takeover_s)
        self._status_pub = session.declare_publisher(keys.status_key(self.vehicle, service))
        # A given clock wins (the sim is its own clock source); else the settings choose.
        self.clock: Clock = clock or (
            SimClock(session, self.vehicle, self._cond, self._guard, self._reject,
                     settings.max_time_jump_s, settings.session_takeover_s)
            if settings.clock == "sim" else WallClock())
        self._status_thread = threading.Thread(target=self._status_loop, daemon=True,
                                               name=f"{service}-status")
        self._closed = False

    # -- declaration ----------------------------------------------------------------------
    def subscribe(self, stream: tuple[str, str], cls: type[M], depth: int = 16) -> Subscription[M]:
        """Subscribe to a data stream (e.g. ``keys.FRAME``) of this vehicle.

        Args:
            stream: (service, topic) pair from :mod:`schemas.keys`.
            cls: message type expected on it.
            depth: 1 keeps only the newest message; N > 1 is a FIFO of N (oldest dropped).
        """
        return self.subscribe_key(keys.stream_key(self.vehicle, stream), cls, depth)

    def subscribe_key(self, key: str, cls: type[M], depth: int = 16) -> Subscription[M]:
        """Subscribe to an explicit key expression (see :meth:`subscribe`)."""
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        sub: Subscription[M] = Subscription(self, key, cls, depth)
        sub._zenoh_sub = self.session.declare_subscriber(key, sub._on_sample)
        self._subs.append(sub)
        return sub

    def publisher(self, stream: tuple[str, str], cls: type[M], express: bool = True
                  ) -> Publisher[M]:
        """Declare a typed publisher on a data stream of this vehicle."""
        pub: Publisher[M] = Publisher(self, keys.stream_key(self.vehicle, stream), cls, express)
        self._pubs.append(pub)
        return pub

    def announce(self) -> None:
        """Declare the liveliness token ``padland/<vehicle>/<service>/alive`` (ready)."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(
                keys.alive_key(self.vehicle, self.service))
            self._status_thread.start()
            log.info("%s ready", self.service)

    def header(self, stamp_ns: int, source_wall_ns: int = 0) -> Header:
        """A header for a new message of this vehicle (seq and publish time set on put)."""
        return Header(vehicle=self.vehicle, stamp_ns=stamp_ns, source_wall_ns=source_wall_ns)

    # -- receiving --------------------------------------------------------------------------
    def receive(self, timeout_s: float | None = None,
                until: Callable[[], bool] | None = None) -> Received[Any] | None:
        """Wait for the next message on any subscription and return it decoded.

        Blocks until a message decodes, ``timeout_s`` passes (wall time), ``until()`` is true
        (checked on every notification of the bus's condition, e.g. a sim clock tick) or the
        service is asked to stop. Payloads that fail to decode are counted and skipped.

        Returns:
            The message, or None on timeout or stop (check ``bus.stop.is_set()``).
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.stop.is_set():
            with self._cond:
                picked = self._pop_next()
                if picked is None:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if (remaining is not None and remaining <= 0) or (until is not None
                                                                      and until()):
                        return None
                    # Wake at least every 0.2 s so a stop request set without notify is seen.
                    self._cond.wait(0.2 if remaining is None else min(remaining, 0.2))
                    continue
            sub, msg = picked
            return Received(sub, msg)
        return None

    def _pop_next(self) -> tuple[Subscription[Any], Message] | None:
        # Called with the condition held.
        n = len(self._subs)
        for i in range(n):
            sub = self._subs[(self._rr + i) % n]
            if sub._inbox:
                self._rr = (self._rr + i + 1) % n
                msg = sub._inbox.popleft()
                self.counters.received += 1
                self.counters.last_stamp_ns = msg.header.stamp_ns  # type: ignore[attr-defined]
                return sub, msg
        return None

    def _reject(self, key: str, reason: str, text: str) -> None:
        """Count a rejected payload on ``key`` and log it, at most once per key and period."""
        with self._cond:
            self.counters.rejected += 1
            self.counters.count(reject_counter(key, reason))
            pending = self._unlogged.setdefault(key, {})
            pending[reason] = pending.get(reason, 0) + 1
            now = time.monotonic()
            if now - self._last_reject_log.get(key, -1e9) < REJECT_LOG_PERIOD_S:
                return
            self._last_reject_log[key] = now
            counts = ", ".join(f"{r} {n}" for r, n in sorted(pending.items()))
            pending.clear()
        log.warning("rejected on %s (%s; next report in %.0f s at most); latest: %s", key,
                    counts, REJECT_LOG_PERIOD_S, text)

    def wake(self) -> None:
        """Wake a :meth:`receive` waiting in another thread (e.g. after setting ``stop``)."""
        with self._cond:
            self._cond.notify_all()

    # -- status -----------------------------------------------------------------------------
    def status(self) -> ServiceStatus:
        """The current counters as a message."""
        c = self.counters
        return ServiceStatus(
            header=self.header(self.clock.now_ns()), service=self.service, received=c.received,
            published=c.published, rejected=c.rejected, dropped=c.dropped,
            last_stamp_ns=c.last_stamp_ns, detail=dict(c.detail))

    def publish_status(self) -> None:
        """Publish the counters on ``padland/<vehicle>/<service>/status`` now."""
        with self._cond:
            msg = self.status()
            msg.header.session_id = self.session_id
            msg.header.seq = self._status_seq
            self._status_seq += 1
        msg.header.publish_wall_ns = time.time_ns()
        self._status_pub.put(encode(msg))

    def _status_loop(self) -> None:
        while not self.stop.wait(self.settings.status_period_s):
            self.publish_status()

    # -- lifecycle --------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare everything this bus declared; idempotent."""
        if self._closed:
            return
        self._closed = True
        self.stop.set()
        self.wake()
        if self._status_thread.is_alive():
            self._status_thread.join(timeout=2.0)
        c = self.counters
        log.info("%s counters: received=%d published=%d rejected=%d dropped=%d", self.service,
                 c.received, c.published, c.rejected, c.dropped)
        try:
            self.publish_status()
        except zenoh.ZError as exc:  # session already closing: the log line above has it all
            log.debug("final status not published: %s", exc)
        for sub in self._subs:
            sub._zenoh_sub.undeclare()
        for pub in self._pubs:
            pub.undeclare()
        if self._token is not None:
            self._token.undeclare()
        self.clock.close()
        self._status_pub.undeclare()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
