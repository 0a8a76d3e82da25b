"""The controller process over real Zenoh: one setpoint per state with its stamps, hold, garbage."""

from __future__ import annotations

import time

import numpy as np
import zenoh

from schemas import (
    FlightMode,
    GatewayPhase,
    Header,
    LandedState,
    ServiceStatus,
    Setpoint,
    SetpointMode,
    Telemetry,
    TrackState,
    TrackStatus,
    keys,
)
from tests.conftest import Router, put

# Wall clock in these tests; generous freshness so a slow machine does not turn states stale.
ENV = {"PADLAND_CLOCK": "wall", "PADLAND_CONTROLLER_STATE_TIMEOUT_S": "30",
       "PADLAND_CONTROLLER_TELEMETRY_TIMEOUT_S": "30"}


def state(vehicle: str, stamp_ns: int, dx_px: float, status: TrackStatus) -> TrackState:
    x = [320.0 + dx_px, 240.0, 80.0, 80.0, 0.1] + [0.0] * 5
    return TrackState(header=Header(vehicle=vehicle, stamp_ns=stamp_ns,
                                    source_wall_ns=stamp_ns + 17),
                      status=status, x=x, covariance=np.eye(10).ravel().tolist(),
                      last_valid_age_s=0.0, image_width_px=640, image_height_px=480)


def telemetry(vehicle: str, phase: GatewayPhase = GatewayPhase.OFFBOARD) -> Telemetry:
    return Telemetry(header=Header(vehicle=vehicle, stamp_ns=time.time_ns()), time_boot_ms=1,
                     position_ned_m=(0.0, 0.0, -3.0), velocity_ned_mps=(0.0, 0.0, 0.0),
                     roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, height_agl_m=3.0, armed=True,
                     flight_mode=FlightMode.OFFBOARD, landed_state=LandedState.IN_AIR,
                     phase=phase)


def start(services, recorders, router: Router, peer: zenoh.Session):
    setpoints = recorders.record(keys.SETPOINT, Setpoint)
    status = recorders.record(keys.status_key(router.vehicle, "controller"), ServiceStatus)
    services("controller", **ENV)
    put(peer, router.vehicle, keys.TELEMETRY, telemetry(router.vehicle))
    status.wait_for(lambda m: m and m[-1].received >= 1)  # telemetry is in
    return setpoints, status


def test_one_setpoint_per_state_with_its_stamps_and_hold_when_lost(
        services, recorders, router: Router, peer: zenoh.Session) -> None:
    setpoints, _ = start(services, recorders, router, peer)
    t0 = time.time_ns()
    stamps = [t0 + k * 50_000_000 for k in range(6)]
    for k, stamp in enumerate(stamps):
        status = TrackStatus.LOST if k == len(stamps) - 1 else TrackStatus.TRACKING
        put(peer, router.vehicle, keys.TRACK_STATE, state(router.vehicle, stamp, 50.0, status))
    got = setpoints.wait_count(len(stamps))
    assert [s.header.stamp_ns for s in got] == stamps
    assert [s.header.source_wall_ns for s in got] == [s + 17 for s in stamps]
    for sp in got[:-1]:
        assert sp.mode in (SetpointMode.TRACK, SetpointMode.DESCEND)
        assert sp.vy_body_mps > 0.0  # pad right of centre -> fly right
    assert got[-1].mode is SetpointMode.HOLD and "lost" in got[-1].reason
    assert (got[-1].vx_body_mps, got[-1].vy_body_mps, got[-1].vz_body_mps) == (0.0, 0.0, 0.0)
    # Not in offboard: hold with the reason, still one per state.
    put(peer, router.vehicle, keys.TELEMETRY, telemetry(router.vehicle, GatewayPhase.TAKEOFF))
    later = setpoints.wait_for(lambda m: [s for s in m if "not in offboard" in s.reason] or put(
        peer, router.vehicle, keys.TRACK_STATE,
        state(router.vehicle, time.time_ns(), 50.0, TrackStatus.TRACKING)))
    assert later[0].mode is SetpointMode.HOLD


def test_garbage_on_both_inputs_is_rejected_and_survived(
        services, recorders, router: Router, peer: zenoh.Session) -> None:
    setpoints, status = start(services, recorders, router, peer)
    rng = np.random.default_rng(3)
    expected = 0
    for stream in (keys.TRACK_STATE, keys.TELEMETRY):
        for _ in range(3):  # one at a time: the telemetry slot keeps only the newest payload
            peer.put(keys.stream_key(router.vehicle, stream), rng.bytes(int(rng.integers(1, 300))))
            expected += 1
            status.wait_for(lambda m, n=expected: m and m[-1].rejected >= n)
    stamp = time.time_ns()
    put(peer, router.vehicle, keys.TRACK_STATE,
        state(router.vehicle, stamp, -30.0, TrackStatus.TRACKING))
    got = setpoints.wait_for(lambda m: [s for s in m if s.header.stamp_ns == stamp])
    assert got[0].vy_body_mps < 0.0  # pad left of centre -> fly left: telemetry still used


def test_extreme_telemetry_is_clamped_not_fatal(
        services, recorders, router: Router, peer: zenoh.Session) -> None:
    """Schema-valid but absurd telemetry (1000 km up, far away) is clamped and counted."""
    setpoints, status = start(services, recorders, router, peer)
    wild = telemetry(router.vehicle).model_copy(update={
        "height_agl_m": 1e6, "position_ned_m": (1e300, -1e300, -1e6), "roll_rad": 12.0})
    put(peer, router.vehicle, keys.TELEMETRY, wild)
    status.wait_for(lambda m: m and m[-1].received >= 2)
    stamps = [time.time_ns() + k for k in range(3)]
    for stamp in stamps:
        put(peer, router.vehicle, keys.TRACK_STATE,
            state(router.vehicle, stamp, 40.0, TrackStatus.TRACKING))
    # Any of the three (puts may drop on a full queue when the machine is loaded; the
    # controller's inbox keeps the newest only): each was flown on the wild telemetry.
    got = setpoints.wait_for(lambda m: [s for s in m if s.header.stamp_ns in stamps])
    assert got[0].height_m == 1000.0 and got[0].height_source == "local_frame"
    assert got[0].phase is not None and got[0].track_status is TrackStatus.TRACKING
    final = status.wait_for(lambda m: m and m[-1].detail.get("inputs_clamped", 0) >= 1 and m)
    assert final[-1].detail["phase"] in ("approach", "descend")


def test_lockstep_waits_for_telemetry_as_new_as_the_state(
        services, recorders, router: Router, peer: zenoh.Session) -> None:
    """With telemetry_wait_s the state is flown with the telemetry of its instant, even when
    that telemetry comes after the state (it races the frame's path in a lockstep run)."""
    setpoints = recorders.record(keys.SETPOINT, Setpoint)
    status = recorders.record(keys.status_key(router.vehicle, "controller"), ServiceStatus)
    services("controller", **ENV, PADLAND_CONTROLLER_TELEMETRY_WAIT_S="3")
    t0 = time.time_ns()
    before = telemetry(router.vehicle, GatewayPhase.TAKEOFF)
    before.header.stamp_ns = t0
    put(peer, router.vehicle, keys.TELEMETRY, before)
    status.wait_for(lambda m: m and m[-1].received >= 1)
    t1 = t0 + 50_000_000
    put(peer, router.vehicle, keys.TRACK_STATE, state(router.vehicle, t1, 50.0,
                                                      TrackStatus.TRACKING))
    status.wait_for(lambda m: m and m[-1].received >= 2)  # the state is in, and waits
    assert setpoints.messages == []
    at_t1 = telemetry(router.vehicle)  # OFFBOARD, stamped with the state's instant
    at_t1.header.stamp_ns = t1
    put(peer, router.vehicle, keys.TELEMETRY, at_t1)
    first = setpoints.wait_count(1)[0]
    assert first.header.stamp_ns == t1
    assert first.mode is not SetpointMode.HOLD and "not in offboard" not in first.reason
    # No telemetry that new: one wait (counted), then the newest is used.
    t2 = t1 + 50_000_000
    put(peer, router.vehicle, keys.TRACK_STATE, state(router.vehicle, t2, 50.0,
                                                      TrackStatus.TRACKING))
    second = setpoints.wait_count(2)[1]
    assert second.header.stamp_ns == t2 and second.mode is not SetpointMode.HOLD
    status.wait_for(lambda m: m and "telemetry_wait_timeouts" in m[-1].detail)
    assert status.messages[-1].detail["telemetry_wait_timeouts"] == 1
