"""The gateway process against a small pymavlink autopilot peer over real UDP, and over Zenoh.

The peer plays the autopilot side only as far as a protocol test needs (heartbeat autopilot 12
compid 1, HOME_POSITION, LOCAL_POSITION_NED, optional ACKs); the sim is the real stand-in.
"""

from __future__ import annotations

import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import zenoh  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from schemas import (  # noqa: E402
    Clock,
    GatewayPhase,
    Header,
    ServiceStatus,
    Setpoint,
    SetpointMode,
    SetpointSent,
    Telemetry,
    keys,
)
from tests.conftest import Router, free_port, put  # noqa: E402

WAIT_S = 20.0


class AutopilotPeer:
    """PX4's side of the link, minimal: sends state, records what the gateway sends."""

    def __init__(self, port: int, ack: bool) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                               source_component=1, dialect="common")
        self.ack = ack
        self.received: list[tuple[float, object]] = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        next_hb = next_pos = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:  # 5 Hz heartbeat + home: faster than PX4, shorter tests
                next_hb = now + 0.2
                self.conn.mav.heartbeat_send(2, 12, 1, 0x03040000, 3)
                self.conn.mav.home_position_send(0, 0, 488_000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            if now >= next_pos:
                next_pos = now + 0.05
                self.conn.mav.local_position_ned_send(int(now * 1000) % 2**32, 0.0, 0.0, -3.5,
                                                      0.0, 0.0, 0.0)
            while (msg := self.conn.recv_match(blocking=False)) is not None:
                if msg.get_type() == "COMMAND_LONG" and self.ack:
                    self.conn.mav.command_ack_send(msg.command, 0, 0, 0, msg.get_srcSystem(),
                                                   msg.get_srcComponent())
                with self._cond:
                    self.received.append((time.monotonic(), msg))
                    self._cond.notify_all()
            self.conn.select(0.005)

    def wait_for(self, predicate, timeout_s: float = WAIT_S):
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not (value := predicate(self.received)):
                if time.monotonic() > deadline:
                    pytest.fail(f"autopilot peer: timed out ({len(self.received)} messages)")
                self._cond.wait(0.05)
            return value

    def of_type(self, kind: str) -> list[tuple[float, object]]:
        with self._cond:
            return [(t, m) for t, m in self.received if m.get_type() == kind]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.conn.close()


@pytest.fixture
def autopilot_port() -> int:
    return free_port(socket.SOCK_DGRAM)


def start_gateway(services, port: int, **env: str):
    return services("gateway", PADLAND_CLOCK="wall",
                    PADLAND_GATEWAY_MAVLINK_CONNECTION=f"udpin:127.0.0.1:{port}", **env)


def targets(received) -> list[tuple[float, object]]:
    return [(t, m) for t, m in received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def test_streams_forwards_and_falls_back_to_hold(
        services, recorders, router: Router, peer: zenoh.Session, autopilot_port: int) -> None:
    sent = recorders.record(keys.SETPOINT_SENT, SetpointSent)
    telemetry = recorders.record(keys.TELEMETRY, Telemetry)
    ap = AutopilotPeer(autopilot_port, ack=True)
    try:
        start_gateway(services, autopilot_port, PADLAND_GATEWAY_AUTO_MISSION="false")
        stream = ap.wait_for(lambda r: (s := targets(r)) and s[-1][0] - s[0][0] >= 1.0 and s)
        intervals = np.diff([t for t, _ in stream])
        assert np.mean(intervals) <= 0.1  # >= 10 Hz
        for _, m in stream:
            assert (m.type_mask, m.coordinate_frame) == (0x05C7, 8)
            assert (m.target_system, m.target_component) == (1, 1)
            assert (m.vx, m.vy, m.vz, m.yaw_rate) == (0, 0, 0, 0)  # hold before any setpoint
        hb = ap.wait_for(lambda r: [m for _, m in r if m.get_type() == "HEARTBEAT"])[0]
        # MAV_TYPE_GCS (6): PX4 sends STATUSTEXT only on links that have seen a GCS heartbeat.
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.autopilot) == (1, 191, 6, 8)
        tel = telemetry.wait_for(lambda m: [t for t in m if t.phase is GatewayPhase.READY])[0]
        assert tel.height_agl_m == pytest.approx(3.5) and not tel.armed

        stamp_ns = time.time_ns()
        sp = Setpoint(header=Header(vehicle=router.vehicle, stamp_ns=stamp_ns,
                                    source_wall_ns=stamp_ns + 3),
                      mode=SetpointMode.TRACK, vx_body_mps=0.75, vy_body_mps=-0.5,
                      yaw_rate_radps=0.1)
        # Publish until the gateway's subscription has it (declared before its token, but the
        # route through the router settles asynchronously).
        record = sent.wait_for(lambda m: [s for s in m if s.header.stamp_ns == stamp_ns] or put(
            peer, router.vehicle, keys.SETPOINT, sp))[0]
        assert record.header.source_wall_ns == stamp_ns + 3 and record.mode is SetpointMode.TRACK
        assert record.send_wall_ns >= stamp_ns
        boot_ms = (stamp_ns // 1_000_000) % 2**32
        fwd = ap.wait_for(lambda r: [m for _, m in targets(r) if m.time_boot_ms == boot_ms])
        assert (fwd[0].vx, fwd[0].vy, fwd[0].yaw_rate) == pytest.approx((0.75, -0.5, 0.1))
        # No newer setpoint: after setpoint_timeout_s (0.5 s wall) a hold with the old stamp.
        hold = ap.wait_for(lambda r: [m for _, m in targets(r)
                                      if m.time_boot_ms == boot_ms and m.vx == 0.0])
        assert (hold[0].vy, hold[0].yaw_rate) == (0.0, 0.0)
    finally:
        ap.close()


def test_arm_is_retried_with_confirmation_when_no_ack(
        services, recorders, router: Router, autopilot_port: int) -> None:
    status = recorders.record(keys.status_key(router.vehicle, "gateway"), ServiceStatus)
    ap = AutopilotPeer(autopilot_port, ack=False)
    try:
        start_gateway(services, autopilot_port, PADLAND_GATEWAY_COMMAND_ACK_TIMEOUT_S="0.3",
                      PADLAND_GATEWAY_COMMAND_MAX_TRIES="3")
        arms = ap.wait_for(lambda r: (a := [m for _, m in r if m.get_type() == "COMMAND_LONG"
                                            and m.command == 400]) and len(a) >= 3 and a)
        assert [m.confirmation for m in arms[:3]] == [0, 1, 2]
        assert all(m.param1 == 1.0 and (m.target_system, m.target_component) == (1, 1)
                   for m in arms)
        final = status.wait_for(lambda m: [s for s in m if s.detail.get("phase") == "failed"])
        assert final[0].detail["commands_retried"] == 2
        assert len([m for _, m in ap.of_type("COMMAND_LONG") if m.command == 400]) == 3
    finally:
        ap.close()


def test_survives_garbage_on_zenoh_and_udp(
        services, recorders, router: Router, peer: zenoh.Session, autopilot_port: int) -> None:
    status = recorders.record(keys.status_key(router.vehicle, "gateway"), ServiceStatus)
    sent = recorders.record(keys.SETPOINT_SENT, SetpointSent)
    ap = AutopilotPeer(autopilot_port, ack=True)
    rng = np.random.default_rng(11)
    try:
        start_gateway(services, autopilot_port, PADLAND_GATEWAY_AUTO_MISSION="false")
        ap.wait_for(lambda r: targets(r))  # link is up
        sp_key = keys.stream_key(router.vehicle, keys.SETPOINT)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
            for _ in range(5):
                peer.put(sp_key, rng.bytes(int(rng.integers(1, 200))))
                junk.sendto(b"\x00\x01garbage" + rng.bytes(40), ("127.0.0.1", autopilot_port))
        status.wait_for(lambda m: m and m[-1].rejected >= 5
                        and m[-1].detail.get("mavlink_bad_data", 0) >= 1)
        stamp_ns = time.time_ns()
        sp = Setpoint(header=Header(vehicle=router.vehicle, stamp_ns=stamp_ns),
                      mode=SetpointMode.TRACK, vx_body_mps=0.3)
        sent.wait_for(lambda m: [s for s in m if s.header.stamp_ns == stamp_ns] or put(
            peer, router.vehicle, keys.SETPOINT, sp))
        boot_ms = (stamp_ns // 1_000_000) % 2**32
        ap.wait_for(lambda r: [m for _, m in targets(r) if m.time_boot_ms == boot_ms])
        n = len(targets(ap.received))
        ap.wait_for(lambda r: len(targets(r)) >= n + 5)  # still streaming
    finally:
        ap.close()


def test_on_the_sim_clock_the_mission_waits_for_its_first_tick(
        services, recorders, router: Router, peer: zenoh.Session, autopilot_port: int) -> None:
    """A gateway (re)started while PX4 already talks hears PX4 before the sim clock's first
    tick; until then its clock reads 0, so it neither commands (its timeouts would run from 0
    and expire at the first tick) nor publishes telemetry stamped 0 (a time jump to the rest)."""
    telemetry = recorders.record(keys.TELEMETRY, Telemetry)
    ap = AutopilotPeer(autopilot_port, ack=True)
    try:
        services("gateway", PADLAND_CLOCK="sim",
                 PADLAND_GATEWAY_MAVLINK_CONNECTION=f"udpin:127.0.0.1:{autopilot_port}")
        # The link is up and the gateway has had 2 s of PX4 (heartbeats, positions) in it.
        ap.wait_for(lambda r: (s := targets(r)) and s[-1][0] - s[0][0] >= 2.0)
        assert ap.of_type("COMMAND_LONG") == [] and telemetry.messages == []
        tick_ns = 7_000_000_000
        put(peer, router.vehicle, keys.SIM_CLOCK,
            Clock(header=Header(vehicle=router.vehicle, stamp_ns=tick_ns)))
        arm = ap.wait_for(lambda r: [m for _, m in r if m.get_type() == "COMMAND_LONG"
                                     and m.command == 400])[0]
        assert arm.param1 == 1.0
        tel = telemetry.wait_for(lambda m: m)[0]
        assert tel.header.stamp_ns == tick_ns  # the tick's time (the clock has not moved on)
    finally:
        ap.close()
