"""The sim's MAVLink endpoint: a thin wrapper around a pymavlink connection (MAVLink 2, common).

I/O only, no behaviour: :meth:`MavlinkLink.poll` drains what arrived (optionally waiting for it
with ``select``), :meth:`MavlinkLink.send` packs and writes messages built by the PX4 stand-in.
Datagrams that do not parse (bad CRC, garbage) are counted in ``bad_data`` and dropped.
"""

from __future__ import annotations

import logging
import os
import select
import time
from collections import deque
from typing import Any

log = logging.getLogger("padland.sim.mavlink")

MAX_MESSAGES_PER_POLL = 200  # messages (not datagrams) per drain, so a flood cannot stall the loop
MAX_SEND_ERRORS = 50  # consecutive send failures tolerated before giving up


def wait_readable(links: list[MavlinkLink], timeout_s: float) -> None:
    """Wait up to ``timeout_s`` until any of ``links`` has data (or one has no file descriptor)."""
    fds = [fd for lk in links if (fd := lk._fd()) is not None]
    if len(fds) < len(links):
        time.sleep(min(timeout_s, 0.01))
        return
    select.select(fds, [], [], max(timeout_s, 0.0))


class LinkError(ConnectionError):
    """The MAVLink connection could not be opened or keeps failing; check ``mavlink_connection``."""


class MavlinkLink:
    """A MAVLink 2 connection speaking as ``source_system``/``source_component``.

    Args:
        connection: a pymavlink connection string: ``udpout:HOST:PORT`` (send to a client that
            listens there, like PX4 SITL does towards 14540), ``udpin:HOST:PORT``, ``tcp:...``,
            or a serial device ``/dev/ttyUSB0,921600``.
        source_system: our system id (1, the autopilot).
        source_component: our component id (1, the autopilot).

    Raises:
        LinkError: if the connection cannot be opened.
    """

    def __init__(self, connection: str, source_system: int = 1, source_component: int = 1) -> None:
        os.environ["MAVLINK20"] = "1"  # pymavlink picks the wire protocol from the environment
        from pymavlink import mavutil

        device, baud = connection, 115200
        if "," in connection and not connection.startswith(("udp", "tcp")):
            device, baud_text = connection.rsplit(",", 1)
            baud = int(baud_text)
        try:
            self._conn = mavutil.mavlink_connection(
                device, baud=baud, source_system=source_system,
                source_component=source_component, dialect="common")
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open MAVLink connection {connection!r}: {exc}") from exc
        if self._conn.WIRE_PROTOCOL_VERSION != "2.0":
            raise LinkError(f"pymavlink opened {connection!r} as MAVLink "
                            f"{self._conn.WIRE_PROTOCOL_VERSION}, need 2.0")
        self.connection = connection
        self._datagrams = hasattr(self._conn, "port") and device.startswith("udp")
        self._backlog: deque[Any] = deque()  # parsed but beyond the last poll's limit
        self.received = 0
        self.sent = 0
        self.bad_data = 0
        self._send_errors = 0

    def _fd(self) -> int | None:
        return getattr(self._conn, "fd", None)

    def _readable(self, timeout_s: float) -> bool:
        fd = self._fd()
        if fd is None:
            time.sleep(min(timeout_s, 0.01))
            return True
        ready, _, _ = select.select([fd], [], [], max(timeout_s, 0.0))
        return bool(ready)

    def _drain(self) -> list[Any]:
        if self._datagrams:
            return self._drain_datagrams()
        out: list[Any] = []
        for _ in range(MAX_MESSAGES_PER_POLL):
            try:
                msg = self._conn.recv_msg()
            except OSError as exc:  # e.g. ECONNREFUSED reported for an earlier datagram
                log.debug("receive error ignored: %s", exc)
                msg = None
            if msg is None:
                if not self._readable(0.0):
                    break
                continue
            self._count(msg, out)
        return out

    def _drain_datagrams(self) -> list[Any]:
        # MAVLink over UDP never splits a message across datagrams: parse each datagram on its
        # own, so a truncated or garbage datagram cannot eat the start of the next one.
        # The limit counts messages: one datagram may pack hundreds. What a datagram holds beyond
        # the limit waits in the backlog for the next poll.
        out: list[Any] = []
        while self._backlog and len(out) < MAX_MESSAGES_PER_POLL:
            out.append(self._backlog.popleft())
        mav = self._conn.mav
        while len(out) < MAX_MESSAGES_PER_POLL:
            try:
                data = self._conn.recv()  # records the sender for udpin replies
            except OSError as exc:
                log.debug("receive error ignored: %s", exc)
                break
            if not data:
                break
            mav.buf, mav.buf_index = bytearray(), 0
            parsed: list[Any] = []
            for msg in mav.parse_buffer(data) or []:
                self._count(msg, parsed)
            if mav.buf_len() > 0:
                self.bad_data += 1  # a truncated message at the end of the datagram
            mav.buf, mav.buf_index = bytearray(), 0
            room = MAX_MESSAGES_PER_POLL - len(out)
            out.extend(parsed[:room])
            self._backlog.extend(parsed[room:])
        return out

    @property
    def pending(self) -> bool:
        """Whether messages already received wait for the next :meth:`poll`."""
        return bool(self._backlog)

    def _count(self, msg: Any, out: list[Any]) -> None:
        if msg.get_type() == "BAD_DATA":
            self.bad_data += 1
        else:
            self.received += 1
            out.append(msg)

    def poll(self, timeout_s: float = 0.0) -> list[Any]:
        """Return every message received so far, waiting up to ``timeout_s`` if there is none.

        Args:
            timeout_s: wall time to wait for a first message [s]; 0 never blocks.

        Returns:
            Parsed pymavlink messages in arrival order (BAD_DATA excluded), possibly empty.
        """
        out = self._drain()
        if not out and timeout_s > 0 and not self._backlog and self._readable(timeout_s):
            out = self._drain()
        return out

    def send(self, messages: list[Any]) -> None:
        """Pack and write messages (built with any MAVLink 2 ``common`` factory).

        Raises:
            LinkError: after MAX_SEND_ERRORS consecutive write failures.
        """
        for msg in messages:
            try:
                self._conn.mav.send(msg)
            except OSError as exc:
                self._send_errors += 1
                if self._send_errors >= MAX_SEND_ERRORS:
                    raise LinkError(f"{self._send_errors} consecutive MAVLink send failures on "
                                    f"{self.connection!r}") from exc
                log.warning("MAVLink send failed (%d in a row): %s", self._send_errors, exc)
                continue
            self._send_errors = 0
            self.sent += 1

    def close(self) -> None:
        """Close the connection."""
        self._conn.close()

    def __enter__(self) -> MavlinkLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
