"""Checks every decoded input passes before a service sees it (defence in depth). Pure.

Whatever the transport allows, a service treats each message as untrusted. After the codec has
validated the fields, :class:`InputGuard` rejects, per key:

- ``wrong_vehicle``: ``header.vehicle`` is not this service's vehicle;
- ``time_jump``: ``header.stamp_ns`` is further than ``max_time_jump_s`` from the service's own
  clock (ahead or behind), e.g. a stamp of 2**62 ns;
- ``foreign_session``: the key's publisher session is pinned to the first session heard on it;
  another session is refused until the pinned one has been silent for ``session_takeover_s``
  (a restarted publisher takes over after that);
- ``replay``: ``header.seq`` not above the last accepted one of the pinned session;
- ``seq_jump``: ``header.seq`` more than ``max_seq_gap`` above it (a forged far-future seq
  would otherwise lock the real publisher out).

Without authentication (see ``padland up --secure``) a stranger who reads the bus can still copy
a session id and continue its sequence; these checks stop blind injection, replays, stale or
future stamps and garbage, not a reader that impersonates.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas import DecodeError, Header

NS_PER_S = 1_000_000_000
MAX_SEQ_GAP = 100_000  # [messages] largest accepted forward jump of a publisher's sequence

# Reasons a payload is rejected, as counted in ``ServiceStatus.detail``.
MALFORMED = "malformed"  # not a padland envelope: size, msgpack, version, type
INVALID = "invalid"  # the envelope is right, a field fails validation
WRONG_VEHICLE = "wrong_vehicle"
TIME_JUMP = "time_jump"
FOREIGN_SESSION = "foreign_session"
REPLAY = "replay"
SEQ_JUMP = "seq_jump"
REASONS = (MALFORMED, INVALID, WRONG_VEHICLE, TIME_JUMP, FOREIGN_SESSION, REPLAY, SEQ_JUMP)

_ENVELOPE_FIELDS = {"<payload>", "v", "t", "m"}


def decode_reason(exc: DecodeError) -> str:
    """``malformed`` for an envelope-level error, ``invalid`` for a field that failed."""
    return MALFORMED if exc.field in _ENVELOPE_FIELDS else INVALID


def reject_counter(key: str, reason: str) -> str:
    """Name of the per-key, per-reason counter: ``rejected:<service>/<topic>:<reason>``."""
    return f"rejected:{'/'.join(key.split('/')[2:])}:{reason}"


@dataclass
class _Stream:
    session_id: int
    seq: int
    last_accept_s: float


class InputGuard:
    """Per-key session, sequence, vehicle and time checks (not thread-safe: hold a lock).

    Args:
        vehicle: the only vehicle id accepted.
        max_time_jump_s: largest accepted |stamp - now| [s].
        session_takeover_s: silence of the pinned session after which another may take over
            [s, on the ``monotonic_s`` time base passed to :meth:`check`].
        max_seq_gap: largest accepted forward jump of ``seq``.
    """

    def __init__(self, vehicle: str, max_time_jump_s: float, session_takeover_s: float,
                 max_seq_gap: int = MAX_SEQ_GAP) -> None:
        self.vehicle = vehicle
        self.max_time_jump_ns = int(max_time_jump_s * NS_PER_S)
        self.session_takeover_s = session_takeover_s
        self.max_seq_gap = max_seq_gap
        self._streams: dict[str, _Stream] = {}

    def check(self, key: str, header: Header, now_ns: int | None, monotonic_s: float
              ) -> str | None:
        """The reason to reject this header on ``key``, or None (then it is recorded).

        Args:
            key: the key the message arrived on.
            header: its header.
            now_ns: the service's clock [ns]; None skips the time check.
            monotonic_s: a monotonic wall time [s] for the session takeover.
        """
        if header.vehicle != self.vehicle:
            return WRONG_VEHICLE
        if now_ns is not None and abs(header.stamp_ns - now_ns) > self.max_time_jump_ns:
            return TIME_JUMP
        stream = self._streams.get(key)
        if stream is None or (header.session_id != stream.session_id
                              and monotonic_s - stream.last_accept_s > self.session_takeover_s):
            self._streams[key] = _Stream(header.session_id, header.seq, monotonic_s)
            return None
        if header.session_id != stream.session_id:
            return FOREIGN_SESSION
        if header.seq <= stream.seq:
            return REPLAY
        if header.seq - stream.seq > self.max_seq_gap:
            return SEQ_JUMP
        stream.seq = header.seq
        stream.last_accept_s = monotonic_s
        return None


class ClockGuard:
    """The sim clock only moves forward, by bounded steps; it resynchronises after silence.

    A tick is accepted if it is the first, or lies in (now, now + max_step], or if no tick has
    been accepted for ``resync_s`` (the sim restarted, or a stranger's tick had been taken
    first). Anything else is a ``time_jump``; a tick at or behind now is a ``replay``.
    """

    def __init__(self, max_step_s: float, resync_s: float) -> None:
        self.max_step_ns = int(max_step_s * NS_PER_S)
        self.resync_s = resync_s
        self.now_ns = 0
        self._last_accept_s: float | None = None

    @property
    def ticked(self) -> bool:
        """Whether a tick has been accepted."""
        return self._last_accept_s is not None

    def check(self, stamp_ns: int, monotonic_s: float) -> str | None:
        """The reason to reject this tick, or None (then it is the new time)."""
        fresh = (self._last_accept_s is None
                 or monotonic_s - self._last_accept_s > self.resync_s)
        if not fresh:
            if stamp_ns <= self.now_ns:
                return REPLAY
            if stamp_ns - self.now_ns > self.max_step_ns:
                return TIME_JUMP
        self.now_ns = stamp_ns
        self._last_accept_s = monotonic_s
        return None
