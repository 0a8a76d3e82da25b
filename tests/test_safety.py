"""A crashed service never makes the vehicle fly on old data.

The whole pipeline flies the sim over Zenoh and MAVLink; mid-descent the controller is killed.
The gateway's watchdog must replace its last (descending) setpoint with a zero-velocity hold:
the vehicle stops, stays in OFFBOARD and does not come down.
"""

from __future__ import annotations

import signal
import socket

from schemas import FlightMode, GroundTruth, keys
from tests.conftest import free_port

DESCENT_SEEN_MPS = 0.15  # [m/s] down: the controller is descending
STOPPED_MPS = 0.03  # [m/s] |v| below this counts as stopped
STOPPED_FRAMES = 20  # consecutive frames (1 s of sim time at 20 Hz)


def test_killed_controller_means_hold_not_descent(services, router, recorders) -> None:
    truth = recorders.record(keys.GROUND_TRUTH, GroundTruth)
    udp = free_port(socket.SOCK_DGRAM)
    clock = {"PADLAND_CLOCK": "sim"}
    for name in ("detector", "tracker"):
        services(name, **clock)
    controller = services("controller", **clock)
    services("gateway", PADLAND_GATEWAY_MAVLINK_CONNECTION=f"udpin:127.0.0.1:{udp}", **clock)
    # A short lockstep timeout: once the controller is dead no frame gets an answer.
    services("sim", PADLAND_SIM_MAVLINK_CONNECTION=f"udpout:127.0.0.1:{udp}",
             PADLAND_SIM_LOCKSTEP_TIMEOUT_S="0.05")

    def descending(msgs: list[GroundTruth]) -> GroundTruth | None:
        last = msgs[-1] if msgs else None
        ok = (last is not None and last.flight_mode is FlightMode.OFFBOARD
              and last.vehicle_velocity_ned_mps[2] > DESCENT_SEEN_MPS)
        return last if ok else None

    before = truth.wait_for(descending, timeout_s=120)
    controller.proc.send_signal(signal.SIGKILL)
    killed_at = len(truth.messages)

    def stopped(msgs: list[GroundTruth]) -> list[GroundTruth] | None:
        tail = msgs[killed_at:][-STOPPED_FRAMES:]
        ok = len(tail) == STOPPED_FRAMES and all(
            max(abs(v) for v in gt.vehicle_velocity_ned_mps) < STOPPED_MPS for gt in tail)
        return tail if ok else None

    tail = truth.wait_for(stopped, timeout_s=60)
    assert all(gt.flight_mode is FlightMode.OFFBOARD and not gt.on_ground for gt in tail)
    # It stopped within a few frames' worth of descent: watchdog (0.5 s) + the velocity lag.
    assert before.height_agl_m - tail[-1].height_agl_m < 0.5
    assert tail[-1].height_agl_m > 1.0
