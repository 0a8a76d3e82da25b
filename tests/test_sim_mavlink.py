"""The PX4 stand-in over real MAVLink/UDP, driven by plain pymavlink like a gateway would."""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections.abc import Iterator

import pytest

from services.sim.dynamics import Dynamics
from services.sim.mavlink_link import MavlinkLink
from services.sim.px4 import Px4StandIn
from tests.conftest import free_port

NAN = math.nan
WAIT_S = 20.0  # [s] wall, generous for slow machines
FRAME_S = 0.05  # [s] sim time per loop round


class StandInThread:
    """The stand-in and its link, stepping sim time by one frame per round (<= 5x real time)."""

    def __init__(self, port: int) -> None:
        self.px4 = Px4StandIn(Dynamics())
        self.link = MavlinkLink(f"udpout:127.0.0.1:{port}")
        self.stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t_s = 0.0
        try:
            while not self.stop.is_set():
                self.px4.advance_to(t_s)
                self.link.send(self.px4.due(t_s))
                for msg in self.link.poll(0.01):
                    self.link.send(self.px4.handle(msg, t_s))
                t_s += FRAME_S
        except BaseException as exc:  # reported by the test, not swallowed
            self.error = exc
            raise


@pytest.fixture
def mav_pair(monkeypatch) -> Iterator[tuple[object, StandInThread]]:
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil

    port = free_port(socket.SOCK_DGRAM)
    client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1,
                                        source_component=191, dialect="common")
    sim = StandInThread(port)
    sim.thread.start()
    try:
        yield client, sim
    finally:
        sim.stop.set()
        sim.thread.join(timeout=5)
        sim.link.close()
        client.close()
        assert sim.error is None


def wait_msg(client, predicate, stream_setpoints: bool = False, timeout_s: float = WAIT_S):
    """Receive until predicate(msg) holds; optionally stream hold setpoints meanwhile (50 Hz)."""
    deadline = time.monotonic() + timeout_s
    next_sp = 0.0
    while time.monotonic() < deadline:
        if stream_setpoints and time.monotonic() >= next_sp:
            client.mav.set_position_target_local_ned_send(
                0, 1, 1, 8, 0x05C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            next_sp = time.monotonic() + 0.02
        msg = client.recv_match(blocking=True, timeout=0.02)
        if msg is not None and predicate(msg):
            return msg
    pytest.fail("timed out waiting for a MAVLink message")


def from_px4(msg) -> bool:
    return msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1


def command(client, cmd: int, *params: float, stream: bool = False) -> int:
    p = [*params, *([NAN] * (7 - len(params)))]
    client.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = wait_msg(client, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd,
                   stream_setpoints=stream)
    return ack.result


def test_gateway_style_mission_over_udp(mav_pair) -> None:
    client, sim = mav_pair
    hb = wait_msg(client, lambda m: m.get_type() == "HEARTBEAT" and from_px4(m)
                  and m.autopilot == 12)
    assert hb.type == 2 and hb.custom_mode == 0x03040000
    home = wait_msg(client, lambda m: m.get_type() == "HOME_POSITION")
    assert home.altitude == 488000

    # Garbage and a corrupted packet on the sim's port are dropped and counted.
    sim_addr = next(iter(client.clients))  # where the sim sends from
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good = client.mav.command_long_encode(1, 1, 400, 0, 1, *[NAN] * 6).pack(client.mav)
    raw.sendto(os.urandom(64), sim_addr)
    raw.sendto(bytes(good[:-1]) + bytes([good[-1] ^ 0xFF]), sim_addr)  # bad CRC: not an arm
    raw.close()

    assert command(client, 400, 1) == 0  # ARM accepted
    assert sim.px4.armed
    assert sim.link.bad_data >= 1
    assert command(client, 22, *[NAN] * 6, 488.0 + 2.5) == 0
    wait_msg(client, lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -2.4)
    wait_msg(client, lambda m: m.get_type() == "HEARTBEAT" and from_px4(m)
             and m.custom_mode == 0x03040000)

    wait_msg(client, lambda m: m.get_type() == "LOCAL_POSITION_NED", stream_setpoints=True)
    assert command(client, 176, 1, 6, stream=True) == 0  # OFFBOARD accepted while streaming
    wait_msg(client, lambda m: m.get_type() == "HEARTBEAT" and from_px4(m)
             and m.custom_mode == 0x00060000, stream_setpoints=True)

    assert command(client, 21, stream=True) == 0
    wait_msg(client, lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == 1,
             stream_setpoints=True)
    hb = wait_msg(client, lambda m: m.get_type() == "HEARTBEAT" and from_px4(m)
                  and not m.base_mode & 128, stream_setpoints=True)
    assert hb.custom_mode == 0x06040000 and hb.system_status == 3
    assert sim.link.received > 10 and sim.link.sent > 50


def test_a_datagram_packed_with_commands_is_drained_in_bounded_polls() -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from services.sim import mavlink_link

    port = free_port(socket.SOCK_DGRAM)
    link = MavlinkLink(f"udpin:127.0.0.1:{port}")
    try:
        sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        n = 500  # 500 COMMAND_LONG (41 bytes each) in one 20.5 kB datagram
        packed = b"".join(sender.command_long_encode(1, 1, 12345, 0, i, 0, 0, 0, 0, 0, 0)
                          .pack(sender) for i in range(n))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            raw.sendto(packed, ("127.0.0.1", port))
        limit = mavlink_link.MAX_MESSAGES_PER_POLL
        got = link.poll(WAIT_S)
        assert len(got) == limit and link.pending  # the limit counts messages, not datagrams
        while link.pending:
            batch = link.poll(0.0)
            assert 0 < len(batch) <= limit
            got += batch
        assert [m.param1 for m in got] == list(range(n))  # all of them, in order, none lost
        assert link.bad_data == 0
    finally:
        link.close()
