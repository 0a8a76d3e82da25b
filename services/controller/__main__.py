"""Controller shell: track state + telemetry in, one setpoint per state out."""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Any

import zenoh

from schemas import GatewayPhase, Header, Setpoint, Telemetry, TrackState, keys
from services.controller.landing import (
    LandingController,
    LandingInputs,
    SetpointCommand,
    TrackInput,
    VehicleInput,
)
from services.controller.settings import ControllerSettings
from services.controller.tilt import Intrinsics
from services.runtime import (
    Bus,
    BusSettings,
    Received,
    lockstep_behind,
    lockstep_instant_ns,
    open_session,
    start_service,
)

NS_PER_S = 1e9
log = logging.getLogger("padland.controller")


def track_input(state: TrackState) -> TrackInput:
    """The core's view of a track state (X[0:5] of eq. 5, the image size, the intrinsics)."""
    x, k = state.x, state.intrinsics
    intrinsics = None if k is None else Intrinsics(k.fx_px, k.fy_px, k.cx_px, k.cy_px)
    return TrackInput(state.header.stamp_ns, state.status, x[0], x[1], x[2], x[3], x[4],
                      state.image_width_px, state.image_height_px, intrinsics)


def vehicle_input(telemetry: Telemetry | None) -> VehicleInput | None:
    """The core's view of the newest telemetry."""
    if telemetry is None:
        return None
    t = telemetry
    return VehicleInput(t.header.stamp_ns, t.height_agl_m, t.phase is GatewayPhase.OFFBOARD,
                        roll_rad=t.roll_rad, pitch_rad=t.pitch_rad, yaw_rad=t.yaw_rad,
                        north_m=t.position_ned_m[0], east_m=t.position_ned_m[1],
                        rangefinder_m=t.rangefinder_m, north_mps=t.velocity_ned_mps[0],
                        east_mps=t.velocity_ned_mps[1])


def run(session: zenoh.Session, bus_settings: BusSettings, settings: ControllerSettings,
        stop: threading.Event) -> int:
    """Control until stopped."""
    controller = LandingController(settings.landing_config())
    with Bus(session, bus_settings, "controller", stop) as bus:
        states = bus.subscribe(keys.TRACK_STATE, TrackState, depth=16)
        # Every telemetry message, not the newest only: each attitude goes into the tilt
        # compensation's history, and which ones a newest-only inbox kept would depend on
        # timing (a lockstep run with a body-fixed camera differed by 0.001 deg).
        bus.subscribe(keys.TELEMETRY, Telemetry, depth=16)
        setpoints = bus.publisher(keys.SETPOINT, Setpoint)
        bus.announce()
        telemetry: Telemetry | None = None
        telemetry_heard = True  # False after a wait for telemetry timed out, until it comes
        prev_stamp_ns: int | None = None
        last_logged: tuple[str, str] = ("", "")
        queued: collections.deque[TrackState] = collections.deque()

        def take(received: Received[Any]) -> None:
            nonlocal telemetry, telemetry_heard
            if received.subscription is states:
                queued.append(received.message)
            else:
                telemetry, telemetry_heard = received.message, True
                controller.add_attitude(telemetry.header.stamp_ns, telemetry.roll_rad,
                                        telemetry.pitch_rad)

        while queued or (got := bus.receive()) is not None:
            if not queued:
                take(got)
                if not queued:
                    continue
                # Telemetry that has arrived too is taken before the state is used: the bus
                # hands out subscriptions in turn, so it could otherwise be read after it. In
                # lockstep (telemetry_wait_s > 0) the telemetry of the frame's instant is
                # waited for: it comes on another path (sim, MAVLink, gateway) and would
                # otherwise race the frame's (camera, detector, tracker), and the run would not
                # repeat. That instant is the sim's clock, paused at the frame (a jittered
                # frame stamp may lie after it), or the frame's stamp if earlier, once the
                # frame's tick has come (services.runtime.lockstep_instant_ns).
                deadline = time.monotonic() + settings.telemetry_wait_s
                while True:
                    clock_ns, stamp_ns = bus.clock.now_ns(), queued[0].header.stamp_ns
                    needed_ns = lockstep_instant_ns(clock_ns, stamp_ns)  # None before its tick
                    waiting = settings.telemetry_wait_s > 0 and telemetry_heard and lockstep_behind(
                        None if telemetry is None else telemetry.header.stamp_ns, clock_ns,
                        stamp_ns)
                    left = deadline - time.monotonic() if waiting else 0.0
                    if (more := bus.receive(timeout_s=max(left, 0.0), until=(
                            lambda s=stamp_ns: lockstep_instant_ns(bus.clock.now_ns(), s)
                            is not None) if waiting and needed_ns is None else None)) is None:
                        if waiting and not bus.stop.is_set() and time.monotonic() < deadline:
                            continue  # the tick came: wait for the telemetry of that instant
                        if waiting and not bus.stop.is_set():
                            telemetry_heard = False
                            bus.counters.count("telemetry_wait_timeouts")
                            log.warning("no telemetry of the instant %.3f s within %.1f s: "
                                        "going on with %s", (stamp_ns if needed_ns is None
                                                             else needed_ns) / NS_PER_S,
                                        settings.telemetry_wait_s,
                                        "none" if telemetry is None else
                                        f"{telemetry.header.stamp_ns / NS_PER_S:.3f} s")
                        break
                    take(more)
            state: TrackState = queued.popleft()
            stamp_ns = state.header.stamp_ns
            dt_s = 0.0 if prev_stamp_ns is None else (stamp_ns - prev_stamp_ns) / NS_PER_S
            prev_stamp_ns = stamp_ns
            cmd = controller.update(dt_s, LandingInputs(bus.clock.now_ns(), track_input(state),
                                                        vehicle_input(telemetry)))
            setpoints.put(to_setpoint(bus.header(stamp_ns, state.header.source_wall_ns), cmd))
            bus.counters.count(f"mode_{cmd.mode.value}")
            bus.counters.detail["phase"] = cmd.phase.value
            bus.counters.detail["retries"] = cmd.retries
            bus.counters.detail["inputs_clamped"] = controller.clamped
            if (cmd.phase.value, cmd.phase_reason) != last_logged:
                last_logged = (cmd.phase.value, cmd.phase_reason)
                log.info("phase %s: %s (%s: %s)", cmd.phase.value, cmd.phase_reason,
                         cmd.mode.value, cmd.reason)
    return 0


def to_setpoint(header: Header, cmd: SetpointCommand) -> Setpoint:
    """The bus message for a controller command."""
    return Setpoint(header=header, mode=cmd.mode, vx_body_mps=cmd.vx_body_mps,
                    vy_body_mps=cmd.vy_body_mps, vz_body_mps=cmd.vz_body_mps,
                    yaw_rate_radps=cmd.yaw_rate_radps, height_target_m=cmd.height_target_m,
                    reason=cmd.reason[:200], phase=cmd.phase,
                    phase_reason=cmd.phase_reason[:200], height_m=cmd.height_m,
                    height_source=cmd.height_source, retries=cmd.retries,
                    track_status=cmd.track_status)


def main() -> int:
    """Entry point of ``python -m services.controller``."""
    settings, bus_settings, log, stop = start_service("controller", ControllerSettings)
    with open_session(bus_settings) as session:
        return run(session, bus_settings, settings, stop)


if __name__ == "__main__":
    raise SystemExit(main())
