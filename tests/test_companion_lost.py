"""The companion-lost end: a silent pipeline is no longer masked; the autopilot ends the flight."""

from __future__ import annotations

import math
import socket

import pytest

from schemas import FlightMode, GroundTruth, Header, ServiceStatus, Setpoint, SetpointMode, keys
from services.gateway import px4_protocol as px4
from services.gateway.companion_lost import (
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    CompanionWatch,
    WatchState,
)
from tests.conftest import free_port, put

NS = 1_000_000_000


def test_fresh_setpoints_keep_it_watching_and_silence_hands_over_after_the_timeout() -> None:
    watch = CompanionWatch(timeout_s=10.0, action="land", hold_s=2.0)
    assert watch.step(0.0, in_offboard=False) == []  # not in OFFBOARD: never counts
    assert watch.step(100.0, in_offboard=False) == []
    watch.on_setpoint(1 * NS, 100.0)
    for t in (101.0, 105.0, 110.0):  # 10 s after the last fresh one: still within the limit
        assert watch.step(t, in_offboard=True) == []
    watch.on_setpoint(1 * NS, 110.0)  # the same stamp again: old data, not fresh
    (hold,) = watch.step(110.5, in_offboard=True)
    assert hold.command == px4.MAV_CMD_DO_SET_MODE and hold.params[1:3] == (4.0, 3.0)  # AUTO.LOITER
    assert "10.5 s" in hold.reason and watch.state is WatchState.HOLDING
    assert watch.step(112.4, in_offboard=False) == []  # holding 1.9 s of the 2 s
    (land,) = watch.step(112.5, in_offboard=False)
    assert land.command == px4.MAV_CMD_NAV_LAND and watch.state is WatchState.HANDED_OVER
    assert watch.step(200.0, in_offboard=True) == []  # once handed over, for good


def test_rtl_action_and_bad_configuration() -> None:
    watch = CompanionWatch(timeout_s=1.0, action="rtl")
    watch.step(0.0, in_offboard=True)  # OFFBOARD without any setpoint starts the count
    (rtl,) = watch.step(1.01, in_offboard=True)
    assert rtl.command == MAV_CMD_NAV_RETURN_TO_LAUNCH
    with pytest.raises(ValueError, match="action"):
        CompanionWatch(action="loiter")


def test_silent_pipeline_ends_in_autopilot_hold_then_land(services, recorders) -> None:
    """Gateway and sim alone: OFFBOARD with nothing upstream, then the configured action."""
    truth = recorders.record(keys.GROUND_TRUTH, GroundTruth)
    udp = free_port(socket.SOCK_DGRAM)
    gateway = services("gateway", PADLAND_GATEWAY_MAVLINK_CONNECTION=f"udpin:127.0.0.1:{udp}",
                       PADLAND_CLOCK="sim", PADLAND_GATEWAY_COMPANION_LOST_TIMEOUT_S="2",
                       PADLAND_GATEWAY_COMPANION_LOST_HOLD_S="1")
    services("sim", PADLAND_SIM_MAVLINK_CONNECTION=f"udpout:127.0.0.1:{udp}",
             PADLAND_SIM_LOCKSTEP="false")

    def first(mode: FlightMode, after: int = 0):
        return lambda msgs: next((i for i, gt in enumerate(msgs) if i >= after
                                  and gt.flight_mode is mode), None)

    i_off = truth.wait_for(first(FlightMode.OFFBOARD), timeout_s=120)
    i_hold = truth.wait_for(first(FlightMode.AUTO_LOITER, i_off), timeout_s=60)
    i_land = truth.wait_for(first(FlightMode.AUTO_LAND, i_hold), timeout_s=60)
    down = truth.wait_for(lambda m: next((gt for gt in m[i_land:] if gt.on_ground
                                          and not gt.armed), None), timeout_s=120)
    t = [gt.header.stamp_ns / NS for gt in truth.messages]
    # Handed over after the configured 2 s of silence (+ a loop and a heartbeat of lag), and
    # held for the configured 1 s before the landing.
    assert 2.0 <= t[i_hold] - t[i_off] <= 3.5
    assert 1.0 <= t[i_land] - t[i_hold] <= 2.5
    # Until the autopilot's land, the vehicle held its height: no blind descent.
    heights = [gt.height_agl_m for gt in truth.messages[i_off:i_land]]
    assert max(heights) - min(heights) < 0.3
    assert down.on_ground
    code, out = gateway.stop()
    assert code == 0 and "companion lost: nothing fresh from the pipeline" in out


def test_controller_rtl_final_action_returns_home_and_lands(services, recorders, router,
                                                             peer) -> None:
    """Gateway and sim: the controller's ``rtl`` setpoint becomes PX4's return to launch.

    The vehicle is first flown 2 s sideways; then it climbs to RTL_RETURN_ALT, returns over
    home and lands there (the stand-in's RTL, PX4's stages).
    """
    truth = recorders.record(keys.GROUND_TRUTH, GroundTruth)
    status = recorders.record(keys.status_key(router.vehicle, "gateway"), ServiceStatus)
    udp = free_port(socket.SOCK_DGRAM)
    gateway = services("gateway", PADLAND_GATEWAY_MAVLINK_CONNECTION=f"udpin:127.0.0.1:{udp}",
                       PADLAND_CLOCK="sim")
    services("sim", PADLAND_SIM_MAVLINK_CONNECTION=f"udpout:127.0.0.1:{udp}",
             PADLAND_SIM_LOCKSTEP="false", PADLAND_SIM_RTL_RETURN_ALT_M="6",
             PADLAND_SIM_RTL_DESCEND_ALT_M="5")

    def send(mode: SetpointMode, vy: float = 0.0) -> None:
        stamp = truth.messages[-1].header.stamp_ns  # the sim's clock, which the gateway keeps
        put(peer, router.vehicle, keys.SETPOINT,
            Setpoint(header=Header(vehicle=router.vehicle, stamp_ns=stamp), mode=mode,
                     vy_body_mps=vy))

    i_off = truth.wait_for(lambda m: next((i for i, gt in enumerate(m)
                                           if gt.flight_mode is FlightMode.OFFBOARD), None),
                           timeout_s=120)
    t_off = truth.messages[i_off].header.stamp_ns
    truth.wait_for(lambda m: (m[-1].header.stamp_ns - t_off) / NS > 2.0
                   or send(SetpointMode.TRACK, vy=1.0), timeout_s=60)
    away = truth.messages[-1].vehicle_position_ned_m
    assert math.hypot(away[0], away[1]) > 1.0  # it flew away from home
    i_rtl = truth.wait_for(lambda m: next((i for i, gt in enumerate(m) if i > i_off
                                           and gt.flight_mode is FlightMode.AUTO_RTL), None)
                           or send(SetpointMode.RTL), timeout_s=30)
    down = truth.wait_for(lambda m: next((gt for gt in m[i_rtl:] if gt.on_ground
                                          and not gt.armed), None), timeout_s=120)
    heights = [gt.height_agl_m for gt in truth.messages[i_rtl:]]
    assert 5.8 <= max(heights) <= 6.3  # climbed to RTL_RETURN_ALT first
    assert math.hypot(*down.vehicle_position_ned_m[:2]) < 0.3  # landed at home
    # The gateway hears the disarm through the autopilot's (delayed, estimated) telemetry, after
    # the truth shows it: its landed phase, then its log.
    status.wait_for(lambda m: any(s.detail.get("phase") == "landed" for s in m), 30)
    code, out = gateway.stop()
    assert code == 0 and "NAV_RETURN_TO_LAUNCH" in out and "on ground and disarmed" in out
