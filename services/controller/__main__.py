"""Controller shell: track state + telemetry in, one setpoint per state out."""

from __future__ import annotations

import logging
import threading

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
from services.runtime import (
    Bus,
    BusSettings,
    start_service,
    zenoh_config,
)

NS_PER_S = 1e9
log = logging.getLogger("padland.controller")


def track_input(state: TrackState) -> TrackInput:
    """The core's view of a track state (X[0:5] of eq. 5 and the image size)."""
    x = state.x
    return TrackInput(state.header.stamp_ns, state.status, x[0], x[1], x[2], x[3], x[4],
                      state.image_width_px, state.image_height_px)


def vehicle_input(telemetry: Telemetry | None) -> VehicleInput | None:
    """The core's view of the newest telemetry."""
    if telemetry is None:
        return None
    return VehicleInput(telemetry.header.stamp_ns, telemetry.height_agl_m,
                        telemetry.phase is GatewayPhase.OFFBOARD)


def run(session: zenoh.Session, bus_settings: BusSettings, settings: ControllerSettings,
        stop: threading.Event) -> int:
    """Control until stopped."""
    controller = LandingController(settings.landing_config())
    with Bus(session, bus_settings, "controller", stop) as bus:
        states = bus.subscribe(keys.TRACK_STATE, TrackState, depth=16)
        bus.subscribe(keys.TELEMETRY, Telemetry, depth=1)
        setpoints = bus.publisher(keys.SETPOINT, Setpoint)
        bus.announce()
        telemetry: Telemetry | None = None
        prev_stamp_ns: int | None = None
        last_logged: tuple[str, str] = ("", "")
        while (got := bus.receive()) is not None:
            if got.subscription is not states:
                telemetry = got.message
                continue
            state: TrackState = got.message
            stamp_ns = state.header.stamp_ns
            dt_s = 0.0 if prev_stamp_ns is None else (stamp_ns - prev_stamp_ns) / NS_PER_S
            prev_stamp_ns = stamp_ns
            cmd = controller.update(dt_s, LandingInputs(bus.clock.now_ns(), track_input(state),
                                                        vehicle_input(telemetry)))
            setpoints.put(to_setpoint(bus.header(stamp_ns, state.header.source_wall_ns), cmd))
            bus.counters.count(f"mode_{cmd.mode.value}")
            bus.counters.detail["state"] = controller.state.value
            if (cmd.mode.value, controller.state.value) != last_logged:
                last_logged = (cmd.mode.value, controller.state.value)
                log.info("%s (%s): %s", cmd.mode.value, controller.state.value, cmd.reason)
    return 0


def to_setpoint(header: Header, cmd: SetpointCommand) -> Setpoint:
    """The bus message for a controller command."""
    return Setpoint(header=header, mode=cmd.mode, vx_body_mps=cmd.vx_body_mps,
                    vy_body_mps=cmd.vy_body_mps, vz_body_mps=cmd.vz_body_mps,
                    yaw_rate_radps=cmd.yaw_rate_radps, height_target_m=cmd.height_target_m,
                    reason=cmd.reason[:200])


def main() -> int:
    """Entry point of ``python -m services.controller``."""
    settings, bus_settings, log, stop = start_service("controller", ControllerSettings)
    with zenoh.open(zenoh_config(bus_settings)) as session:
        return run(session, bus_settings, settings, stop)


if __name__ == "__main__":
    raise SystemExit(main())
