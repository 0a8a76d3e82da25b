"""Gateway shell: controller setpoints to PX4 over MAVLink, telemetry and mission back."""

from __future__ import annotations

import logging
import os
import threading
import time

# PX4 speaks MAVLink 2; pymavlink picks its wire module from this variable when the dialect is
# set, and a MAVLink 2 parser also reads MAVLink 1. Set before pymavlink is imported.
os.environ.setdefault("MAVLINK20", "1")

import zenoh  # noqa: E402
from pydantic import ValidationError  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from schemas import Setpoint, SetpointMode, SetpointSent, Telemetry, keys  # noqa: E402
from services.gateway import px4_protocol as px4  # noqa: E402
from services.gateway.autopilot import AutopilotView  # noqa: E402
from services.gateway.mission import Mission  # noqa: E402
from services.gateway.settings import GatewaySettings  # noqa: E402
from services.gateway.stream import SetpointStream  # noqa: E402
from services.runtime import (  # noqa: E402
    Bus,
    BusSettings,
    Publisher,
    start_service,
    zenoh_config,
)

NS_PER_S = 1e9
HEARTBEAT_PERIOD_S = 1.0  # [s] companion heartbeat
BUS_WAIT_S = 0.005  # [s] longest wait for a setpoint before polling MAVLink again
MAX_MAVLINK_PER_LOOP = 200  # messages drained per loop before the bus gets a turn
MAX_IO_FAILURES = 5  # consecutive MAVLink read errors tolerated before the gateway stops
log = logging.getLogger("padland.gateway")


def open_link(settings: GatewaySettings) -> mavutil.mavfile:
    """The pymavlink connection (UDP/TCP string or serial device), MAVLink 2, common dialect."""
    ident = dict(source_system=settings.source_system, source_component=settings.source_component,
                 dialect="common", robust_parsing=True)
    serial = settings.serial_device()
    if serial is not None:
        return mavutil.mavlink_connection(serial[0], baud=serial[1], **ident)
    return mavutil.mavlink_connection(settings.mavlink_connection, **ident)


def send_target(link: mavutil.mavfile, s: GatewaySettings, t: px4.PositionTarget) -> None:
    """Write one SET_POSITION_TARGET_LOCAL_NED to the autopilot."""
    link.mav.set_position_target_local_ned_send(
        t.time_boot_ms, s.target_system, s.target_component, t.coordinate_frame, t.type_mask,
        t.x, t.y, t.z, t.vx, t.vy, t.vz, t.afx, t.afy, t.afz, t.yaw, t.yaw_rate)


def run(session: zenoh.Session, bus_settings: BusSettings, settings: GatewaySettings,
        stop: threading.Event) -> int:
    """Bridge until stopped."""
    mission = Mission(settings.mission_config())
    sender = px4.CommandSender(settings.command_ack_timeout_s, settings.command_max_tries)
    stream = SetpointStream(settings.setpoint_rate_hz, settings.setpoint_timeout_s)
    view = AutopilotView(settings.target_system, settings.target_component,
                         settings.source_system, settings.source_component)
    link = open_link(settings)
    try:
        with Bus(session, bus_settings, "gateway", stop) as bus:
            bus.subscribe(keys.SETPOINT, Setpoint, depth=16)
            telemetry = bus.publisher(keys.TELEMETRY, Telemetry)
            sent = bus.publisher(keys.SETPOINT_SENT, SetpointSent)
            bus.announce()
            log.info("MAVLink on %s", settings.mavlink_connection)
            next_heartbeat_s = 0.0
            io_failures = [0]
            while not stop.is_set():
                now_s = time.monotonic()
                if now_s >= next_heartbeat_s:
                    next_heartbeat_s = now_s + HEARTBEAT_PERIOD_S
                    link.mav.heartbeat_send(px4.MAV_TYPE_ONBOARD_CONTROLLER,
                                            px4.MAV_AUTOPILOT_INVALID, 0, 0, px4.MAV_STATE_ACTIVE)
                for msg in receive_all(link, io_failures):
                    kind = view.accept(msg)
                    if msg.get_type() == "BAD_DATA":
                        bus.counters.count("mavlink_bad_data")
                    elif kind == "COMMAND_ACK":
                        sender.on_ack(msg.command, msg.result, now_s)
                    elif kind == "LOCAL_POSITION_NED":
                        publish_telemetry(bus, telemetry, view, mission)
                    elif kind is None:
                        bus.counters.count("mavlink_ignored")
                if view.heartbeat_seen:
                    mission.observe_heartbeat(view.flight_mode, view.armed)
                if view.home_altitude_m is not None:
                    mission.observe_home(view.home_altitude_m)
                mission.observe_landed_state(view.landed_state)
                mission.observe_height(view.height_m)

                # Commands before setpoints: a setpoint answers the sim's frame and lets lockstep
                # advance, so a command sent after it would land one frame later, or not.
                send_commands(bus, link, settings, mission, sender, time.monotonic())
                while (got := bus.receive(timeout_s=0.0)) is not None:
                    forward(bus, sent, link, settings, stream, got.message, now_s, mission,
                            sender)
                due = stream.due(now_s, bus.clock.now_ns())
                if due is not None:
                    send_target(link, settings, due.target)
                    bus.counters.count("holds_streamed" if due.hold else "setpoints_repeated")
                bus.counters.detail.update(phase=mission.phase.value, commands_sent=sender.sent,
                                           commands_retried=sender.retried)
                # Wait for the next setpoint (wakes at once when one arrives).
                if (got := bus.receive(timeout_s=BUS_WAIT_S)) is not None:
                    forward(bus, sent, link, settings, stream, got.message, time.monotonic(),
                            mission, sender)
    finally:
        link.close()
    return 0


def receive_all(link: mavutil.mavfile, failures: list[int]) -> list[object]:
    """The MAVLink messages waiting now (at most MAX_MAVLINK_PER_LOOP), without blocking.

    Raises:
        OSError: after MAX_IO_FAILURES consecutive read errors (device unplugged...).
    """
    out: list[object] = []
    try:
        while len(out) < MAX_MAVLINK_PER_LOOP:
            if (msg := link.recv_match(blocking=False)) is None:
                break
            out.append(msg)
    except OSError as exc:
        failures[0] += 1
        log.warning("MAVLink read failed (%d in a row): %s", failures[0], exc)
        if failures[0] >= MAX_IO_FAILURES:
            raise OSError(f"MAVLink link failed {failures[0]} times in a row; check the "
                          "connection and restart the gateway") from exc
        return out
    failures[0] = 0
    return out


def send_commands(bus: Bus, link: mavutil.mavfile, settings: GatewaySettings, mission: Mission,
                  sender: px4.CommandSender, now_s: float) -> None:
    """Advance the mission and write the commands (new and retried) that are due now."""
    # Mission timeouts judge the vehicle, so they run on the bus clock (sim time in a lockstep
    # sim that may run slower or faster than real time); ACK retries guard the link and stay in
    # wall time.
    for request in mission.step(bus.clock.now_ns() / NS_PER_S):
        sender.send(request.command, request.params, now_s)
    for c in sender.due(now_s):
        link.mav.command_long_send(settings.target_system, settings.target_component,
                                   c.command, c.confirmation, *c.params)
        log.info("sent %s (confirmation %d)", px4.COMMAND_NAMES.get(c.command), c.confirmation)
    for outcome in sender.take_finished():
        log.info("%s: %s after %d tries", outcome.name, outcome.result.name, outcome.tries)
        mission.on_command_outcome(outcome)
    for t in mission.take_transitions():
        log.info("phase %s -> %s: %s", t.old.value, t.new.value, t.reason)


def forward(bus: Bus, sent: Publisher[SetpointSent], link: mavutil.mavfile,
            settings: GatewaySettings, stream: SetpointStream, setpoint: Setpoint, now_s: float,
            mission: Mission, sender: px4.CommandSender) -> None:
    """Send a new controller setpoint at once (any phase: lockstep) and record it.

    A ``land`` setpoint first triggers NAV_LAND, so the autopilot has the command before the
    setpoint that answers the frame it was derived from.
    """
    if setpoint.mode is SetpointMode.LAND:
        mission.request_land()
        send_commands(bus, link, settings, mission, sender, now_s)
    send_target(link, settings, stream.on_setpoint(setpoint, now_s))
    send_wall_ns = time.time_ns()
    sent.put(SetpointSent(header=setpoint.header.model_copy(), mode=setpoint.mode,
                          setpoint_seq=setpoint.header.seq, send_wall_ns=send_wall_ns))
    bus.counters.count("setpoints_forwarded")


def publish_telemetry(bus: Bus, pub: Publisher[Telemetry], view: AutopilotView,
                      mission: Mission) -> None:
    """Telemetry from the newest autopilot state (on each LOCAL_POSITION_NED)."""
    try:
        msg = Telemetry(header=bus.header(bus.clock.now_ns()),
                        time_boot_ms=view.time_boot_ms % 2**32,
                        position_ned_m=view.position_ned_m, velocity_ned_mps=view.velocity_ned_mps,
                        roll_rad=view.roll_rad, pitch_rad=view.pitch_rad, yaw_rad=view.yaw_rad,
                        height_agl_m=view.height_m, armed=view.armed, flight_mode=view.flight_mode,
                        landed_state=view.landed_state, phase=mission.phase)
    except ValidationError as exc:  # out-of-range values from the autopilot: count, skip
        bus.counters.count("telemetry_invalid")
        log.warning("telemetry not published: %s", exc.errors(include_url=False)[0]["msg"])
        return
    pub.put(msg)


def main() -> int:
    """Entry point of ``python -m services.gateway``."""
    settings, bus_settings, log, stop = start_service("gateway", GatewaySettings)
    with zenoh.open(zenoh_config(bus_settings)) as session:
        return run(session, bus_settings, settings, stop)


if __name__ == "__main__":
    raise SystemExit(main())
