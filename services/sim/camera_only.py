"""The sim as a camera for a real PX4 SIH: frames and ground truth from the vehicle's true pose.

Shell (I/O): reads HIL_STATE_QUATERNION from PX4 SIH's display link (``hil_state_connection``,
UDP 19410 + instance), renders a frame whenever PX4's clock passes the next camera period, and
publishes it with ground truth and the sim clock, all stamped with PX4's own clock (so the
gateway's setpoints and LANDING_TARGET carry times PX4 understands). It speaks no MAVLink to the
gateway: the gateway flies the real PX4 on its offboard link (14540 + instance). PX4's lockstep
(PX4_SIM_SPEED_FACTOR) paces everything; this loop only follows.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from schemas import Clock, Frame, GroundTruth, keys
from services.runtime import Bus, BusSettings
from services.sim.mavlink_link import MavlinkLink
from services.sim.px4_sih_pose import HilStatePose
from services.sim.settings import SimSettings
from services.sim.world import World

log = logging.getLogger("padland.sim")
POLL_S = 0.05  # [s] wall: longest wait for PX4's state before re-checking stop


class PX4Time:
    """The sim clock in camera-only mode: PX4's clock, as the newest true state said."""

    ticked = True  # the clock source: its time is the time

    def __init__(self) -> None:
        self.ns = 0

    def now_ns(self) -> int:
        """PX4's time [ns]."""
        return self.ns

    def close(self) -> None:
        """Nothing to release."""


def run_camera_only(session: zenoh.Session, bus_settings: BusSettings, settings: SimSettings,
                    world: World, hil: MavlinkLink, stop: threading.Event) -> int:
    """Render PX4 SIH's vehicle until stopped; returns the exit status."""
    clock = PX4Time()
    poses = HilStatePose()
    with Bus(session, bus_settings, "sim", stop, clock=clock) as bus:
        clocks = bus.publisher(keys.SIM_CLOCK, Clock)
        frames = bus.publisher(keys.FRAME, Frame)
        truths = bus.publisher(keys.GROUND_TRUTH, GroundTruth)
        detail = bus.counters.detail
        detail.update(frames=0, hil_states=0, lockstep_engaged=0, lockstep_timeouts=0)
        bus.announce()
        log.info("camera-only: rendering PX4 SIH's true state from %s", hil.connection)
        period_ns = settings.period_ms * 1_000_000
        next_frame_ns: int | None = None
        state = world.state
        while not stop.is_set():
            for msg in hil.poll(POLL_S):
                pose = poses.update(msg)
                if pose is None:
                    continue
                detail["hil_states"] += 1
                state.position_ned_m[:] = pose.position_ned_m
                state.velocity_ned_mps[:] = pose.velocity_ned_mps
                # The whole attitude: a body-fixed camera tilts with PX4's vehicle (rendered
                # level, the controller's tilt compensation would add the error it removes).
                state.yaw_rad = pose.yaw_rad
                state.roll_rad, state.pitch_rad = pose.roll_rad, pose.pitch_rad
                state.on_ground = bool(pose.position_ned_m[2] > -0.05)
                clock.ns = pose.time_ns
                if next_frame_ns is None:
                    next_frame_ns = (pose.time_ns // period_ns + 1) * period_ns
                if pose.time_ns < next_frame_ns:
                    continue
                t_ns = next_frame_ns
                next_frame_ns = (pose.time_ns // period_ns + 1) * period_ns
                clocks.put(Clock(header=bus.header(t_ns)))
                image = world.render()
                wall_ns = time.time_ns()  # as it is published, after its render
                frames.put(Frame.from_image(bus.header(t_ns, wall_ns), image,
                                            world.renderer.intrinsics, settings.jpeg_quality))
                truths.put(world.ground_truth(bus.header(t_ns, wall_ns)))
                detail["frames"] += 1
    return 0
