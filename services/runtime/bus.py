"""The bus as every service sees it: typed publish/subscribe over one Zenoh session.

A service declares its subscriptions, then pulls decoded messages in one flat loop::

    with Bus(session, bus_settings, "tracker", stop) as bus:
        observations = bus.subscribe(keys.OBSERVATION, Observation)
        states = bus.publisher(keys.TRACK_STATE, TrackState)
        bus.announce()                      # liveliness token: "ready"
        while (received := bus.receive()) is not None:
            ...

Each subscription has a bounded slot: depth 1 keeps only the newest message (frames), a larger
depth is a FIFO that drops its oldest entry when full. Dropped and rejected payloads are counted;
a payload that fails to decode is logged (rate-limited) and never reaches the service.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import zenoh

from schemas import DecodeError, Header, Message, ServiceStatus, decode, encode, keys
from services.runtime.clock import Clock, SimClock, WallClock
from services.runtime.settings import BusSettings

M = TypeVar("M", bound=Message)
log = logging.getLogger("padland.bus")

REJECT_LOG_PERIOD_S = 5.0  # [s] at most one decode-error log line per key in this period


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
        self._raw: collections.deque[bytes] = collections.deque(maxlen=depth)
        self._zenoh_sub: Any = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Runs on a Zenoh thread: only store the bytes; decoding happens in the service thread
        # so that frames overwritten before use are never decoded.
        payload = sample.payload.to_bytes()
        with self._bus._cond:
            if len(self._raw) == self._raw.maxlen:
                self._bus.counters.dropped += 1
            self._raw.append(payload)
            self._bus._cond.notify()


class Publisher(Generic[M]):
    """A typed publisher that fills in ``header.seq`` and ``header.publish_wall_ns``."""

    def __init__(self, bus: Bus, key: str, cls: type[M], express: bool) -> None:
        self.key = key
        self.cls = cls
        self._bus = bus
        self._seq = 0
        self._pub = bus.session.declare_publisher(key, express=express)

    def put(self, msg: M) -> None:
        """Encode and publish ``msg`` (its header's seq and publish time are set here).

        Raises:
            TypeError: if ``msg`` is not of the publisher's type.
        """
        if not isinstance(msg, self.cls):
            raise TypeError(f"{self.key} publishes {self.cls.__name__}, got {type(msg).__name__}")
        header: Header = msg.header  # type: ignore[attr-defined]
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
        self._rr = 0  # round-robin start index so one busy key cannot starve the others
        self._status_pub = session.declare_publisher(keys.status_key(self.vehicle, service))
        # A given clock wins (the sim is its own clock source); else the settings choose.
        self.clock: Clock = clock or (SimClock(session, self.vehicle, self._cond)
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
    def receive(self, timeout_s: float | None = None) -> Received[Any] | None:
        """Wait for the next message on any subscription and return it decoded.

        Blocks until a message decodes, ``timeout_s`` passes (wall time) or the service is asked
        to stop. Payloads that fail to decode are counted and skipped.

        Returns:
            The message, or None on timeout or stop (check ``bus.stop.is_set()``).
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.stop.is_set():
            with self._cond:
                picked = self._pop_next()
                if picked is None:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return None
                    # Wake at least every 0.2 s so a stop request set without notify is seen.
                    self._cond.wait(0.2 if remaining is None else min(remaining, 0.2))
                    continue
            sub, payload = picked
            msg = self._decode(sub, payload)
            if msg is not None:
                return Received(sub, msg)
        return None

    def _pop_next(self) -> tuple[Subscription[Any], bytes] | None:
        n = len(self._subs)
        for i in range(n):
            sub = self._subs[(self._rr + i) % n]
            if sub._raw:
                self._rr = (self._rr + i + 1) % n
                return sub, sub._raw.popleft()
        return None

    def _decode(self, sub: Subscription[M], payload: bytes) -> M | None:
        try:
            msg = decode(sub.key, payload, sub.cls)
        except DecodeError as exc:
            self.counters.rejected += 1
            now = time.monotonic()
            if now - self._last_reject_log.get(sub.key, -1e9) >= REJECT_LOG_PERIOD_S:
                self._last_reject_log[sub.key] = now
                log.warning("rejected payload (%d so far): %s", self.counters.rejected, exc)
            return None
        self.counters.received += 1
        stamp = getattr(getattr(msg, "header", None), "stamp_ns", None)
        if stamp is not None:
            self.counters.last_stamp_ns = stamp
        return msg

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
        msg = self.status()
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
