"""Gateway shell: controller setpoints to PX4 over MAVLink, telemetry and mission back."""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

# PX4 speaks MAVLink 2; pymavlink picks its wire module from this variable when the dialect is
# set, and a MAVLink 2 parser also reads MAVLink 1. Set before pymavlink is imported.
os.environ.setdefault("MAVLINK20", "1")

import zenoh  # noqa: E402
from pydantic import ValidationError  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from schemas import (  # noqa: E402
    CameraIntrinsics,
    FlightMode,
    GatewayPhase,
    Setpoint,
    SetpointMode,
    SetpointSent,
    Telemetry,
    TrackState,
    TrackStatus,
    keys,
)
from services.controller.tilt import Intrinsics  # noqa: E402
from services.controller.velocity_observer import VelocityObserver  # noqa: E402
from services.gateway import px4_protocol as px4  # noqa: E402
from services.gateway.autopilot import AutopilotView  # noqa: E402
from services.gateway.companion_lost import CompanionWatch  # noqa: E402
from services.gateway.landing_target import (  # noqa: E402
    TargetLead,
    landing_target,
    pad_in_local_ned,
)
from services.gateway.mission import Mission  # noqa: E402
from services.gateway.settings import GatewaySettings  # noqa: E402
from services.gateway.statustext import StatusTexts  # noqa: E402
from services.gateway.stream import SetpointStream  # noqa: E402
from services.runtime import (  # noqa: E402
    Bus,
    BusSettings,
    Publisher,
    open_session,
    start_service,
)

NS_PER_S = 1e9
HEARTBEAT_PERIOD_S = 1.0  # [s] companion heartbeat
BUS_WAIT_S = 0.005  # [s] longest wait for a setpoint before polling MAVLink again
MAX_MAVLINK_PER_LOOP = 200  # messages drained per loop before the bus gets a turn
EXIT_CONFIG_ERROR = 2  # the MAVLink connection cannot be opened (port taken, no device)
MAX_IO_FAILURES = 5  # consecutive MAVLink read errors tolerated before the gateway stops
LOCKSTEP_ASKS = 5  # handshakes sent (one per heartbeat) before concluding it is a real PX4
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


@dataclass
class GatewayLoop:
    """One pass of the gateway's loop over its cores and links, in the order that matters.

    The shell calls :meth:`iterate` repeatedly and :meth:`forward` for each new setpoint;
    ``padland eval landing`` drives the same object in-process (a link object with ``mav`` and
    ``recv_match``, a bus with ``clock``, ``header`` and ``counters``), so both run one sequence.
    ``wall_s`` is the time source of the link-side timing (heartbeats, ACK retries, the stream
    rate): monotonic wall time in the service.
    """

    settings: GatewaySettings
    bus: Any
    link: Any
    telemetry: Any
    sent: Any
    mission: Mission
    sender: px4.CommandSender
    stream: SetpointStream
    view: AutopilotView
    watch: CompanionWatch
    wall_s: Callable[[], float] = time.monotonic
    texts: StatusTexts = field(default_factory=StatusTexts)
    next_heartbeat_s: float = 0.0
    io_failures: list[int] = field(default_factory=lambda: [0])
    lockstep_asks: int = 0
    lockstep_logged: bool = False
    next_ask_s: float = 0.0
    reboots: int = 0
    target_lead: TargetLead | None = None  # landing_target_lead_s > 0

    @classmethod
    def build(cls, settings: GatewaySettings, bus: Any, link: Any, telemetry: Any, sent: Any,
              wall_s: Callable[[], float] = time.monotonic) -> GatewayLoop:
        """The loop with fresh cores configured from ``settings``."""
        lead = None
        if settings.landing_target_lead_s > 0:
            lead = TargetLead(settings.landing_target_lead_s, VelocityObserver(
                settings.landing_target_lead_tau_s, settings.landing_target_lead_max_mps))
        return cls(settings, bus, link, telemetry, sent, Mission(settings.mission_config()),
                   px4.CommandSender(settings.command_ack_timeout_s, settings.command_max_tries),
                   SetpointStream(settings.setpoint_rate_hz, settings.setpoint_timeout_s),
                   AutopilotView(settings.target_system, settings.target_component,
                                 settings.source_system, settings.source_component),
                   CompanionWatch(settings.companion_lost_timeout_s,
                                  settings.companion_lost_action, settings.companion_lost_hold_s),
                   wall_s, target_lead=lead)

    def iterate(self, pending: Callable[[], Setpoint | TrackState | None]) -> None:
        """Heartbeat, MAVLink in, mission, pending inputs (``pending()`` until None), stream."""
        bus, link, view, mission, settings = self.bus, self.link, self.view, self.mission, \
            self.settings
        now_s = self.wall_s()
        if now_s >= self.next_heartbeat_s:
            self.next_heartbeat_s = now_s + HEARTBEAT_PERIOD_S
            hb_type = (px4.MAV_TYPE_GCS if settings.heartbeat_type == "gcs"
                       else px4.MAV_TYPE_ONBOARD_CONTROLLER)
            link.mav.heartbeat_send(hb_type, px4.MAV_AUTOPILOT_INVALID, 0, 0,
                                    px4.MAV_STATE_ACTIVE)
        for msg in receive_all(link, self.io_failures):
            kind = view.accept(msg)
            if msg.get_type() == "BAD_DATA":
                bus.counters.count("mavlink_bad_data")
            elif kind == "COMMAND_ACK":
                outcome = self.sender.on_ack(msg.command, msg.result, now_s)
                if outcome is not None and not outcome.result.ok:
                    log.warning("%s: %s", outcome.name, outcome.result.name)
            elif kind == "LOCAL_POSITION_NED":
                # The mission first sees everything that came before this state, so the phase
                # it carries does not depend on how the reads happened to batch the messages.
                self._update_mission()
                if bus.clock.ticked:  # stamped 0 before, a time jump to all
                    publish_telemetry(bus, self.telemetry, view, mission)
            elif kind == "STATUSTEXT":
                said = self.texts.add(msg.severity, msg.text, now_s, getattr(msg, "id", 0) or 0,
                                      getattr(msg, "chunk_seq", 0) or 0)
                if said is not None:
                    log.info("PX4 says (severity %d): %s", said.severity, said.text)
            elif kind is None:
                bus.counters.count("mavlink_ignored")
        self._lockstep_handshake(now_s)
        # Commands before setpoints: a setpoint answers the sim's frame and lets lockstep
        # advance, so a command sent after it would land one frame later, or not.
        self._update_mission()
        watch_companion(bus, self.watch, self.stream, mission, view, self.sender, self.wall_s())
        while (got := pending()) is not None:
            self.take(got, now_s)
        due = self.stream.due(now_s, bus.clock.now_ns())
        if due is not None:
            send_target(link, self.settings, due.target)
            bus.counters.count("holds_streamed" if due.hold else "setpoints_repeated")
        bus.counters.detail.update(phase=mission.phase.value, commands_sent=self.sender.sent,
                                   commands_retried=self.sender.retried)

    def _update_mission(self) -> None:
        """The mission observes the autopilot view, steps, and its due commands are sent.

        Not before the sim clock's first tick: the mission's timeouts run on that clock, which
        reads 0 until then. A gateway restarted in flight hears PX4 at once and the clock a
        moment later: its DO_SET_MODE sent at 0 s would have been 10 s late at the first tick
        (10 s), and the mission failed (measured, real time).
        """
        bus, view, mission = self.bus, self.view, self.mission
        if not bus.clock.ticked:
            return
        if view.reboots != self.reboots:
            self.reboots = view.reboots
            self.lockstep_asks, self.lockstep_logged, self.next_ask_s = 0, False, 0.0
            log.warning("the autopilot rebooted (its time_boot_ms went back)")
            mission.on_autopilot_reboot(bus.clock.now_ns() / NS_PER_S)
        if view.heartbeat_seen:
            mission.observe_heartbeat(view.flight_mode, view.armed)
        if view.home_altitude_m is not None:
            mission.observe_home(view.home_altitude_m)
        mission.observe_landed_state(view.landed_state)
        mission.observe_height(view.height_m)
        send_commands(bus, self.link, self.settings, mission, self.sender, self.wall_s(),
                      self.texts)

    def _lockstep_handshake(self, now_s: float) -> None:
        """Ask padland's sim for lockstep once the autopilot is heard.

        Then once a second until it answers (a real PX4 never does: LOCKSTEP_ASKS in all).
        """
        view = self.view
        if (self.settings.sim_lockstep and view.heartbeat_seen and not view.lockstep_answered
                and self.lockstep_asks < LOCKSTEP_ASKS and now_s >= self.next_ask_s):
            self.lockstep_asks += 1
            self.next_ask_s = now_s + HEARTBEAT_PERIOD_S
            self.link.mav.named_value_int_send(view.time_boot_ms % 2**32, px4.LOCKSTEP_NAME, 1)
        if view.lockstep_answered and not self.lockstep_logged:
            self.lockstep_logged = True
            log.info("padland sim answered the lockstep handshake: %s",
                     "it waits for this gateway's setpoint each frame"
                     if view.lockstep_granted else "it runs in real time")

    def take(self, got: Setpoint | TrackState, now_s: float) -> None:
        """One input from the bus: a setpoint to forward, or a track for LANDING_TARGET."""
        if isinstance(got, TrackState):
            send_landing_target(self.bus, self.link, self.view, self.mission, self.settings, got,
                                self.target_lead)
        else:
            self.forward(got, now_s)

    def forward(self, setpoint: Setpoint, now_s: float) -> None:
        """Send a new controller setpoint at once (see :func:`forward`)."""
        forward(self.bus, self.sent, self.link, self.settings, self.stream, setpoint, now_s,
                self.mission, self.sender)


def run(session: zenoh.Session, bus_settings: BusSettings, settings: GatewaySettings,
        stop: threading.Event) -> int:
    """Bridge until stopped."""
    if bus_settings.restarts > 0 and not settings.resume_only:
        log.info("restart %d: resume only (an armed vehicle is taken back, none is armed)",
                 bus_settings.restarts)
        settings = settings.model_copy(update={"resume_only": True})
    try:
        link = open_link(settings)
    except OSError as exc:  # port taken, device missing or busy: one line, no traceback
        print(f"gateway: cannot open MAVLink connection {settings.mavlink_connection!r}: {exc}",
              file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        with Bus(session, bus_settings, "gateway", stop) as bus:
            bus.subscribe(keys.SETPOINT, Setpoint, depth=16)
            if settings.landing_mode == "landing_target":
                bus.subscribe(keys.TRACK_STATE, TrackState, depth=4)
            loop = GatewayLoop.build(settings, bus, link, bus.publisher(keys.TELEMETRY, Telemetry),
                                     bus.publisher(keys.SETPOINT_SENT, SetpointSent))
            bus.announce()
            log.info("MAVLink on %s", settings.mavlink_connection)

            woken: list[Setpoint | TrackState] = []

            def pending() -> Setpoint | TrackState | None:
                if woken:
                    return woken.pop()
                got = bus.receive(timeout_s=0.0)
                return None if got is None else got.message

            while not stop.is_set():
                # A setpoint that wakes the loop goes out only after the MAVLink that came
                # before it is read and the commands it makes due are sent: in lockstep the
                # setpoint releases the sim's next frame, so a command written after it would
                # reach the sim a frame later, or not, depending on timing.
                loop.iterate(pending)
                if (got := bus.receive(timeout_s=BUS_WAIT_S)) is not None:
                    woken.append(got.message)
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
                  sender: px4.CommandSender, now_s: float,
                  texts: StatusTexts | None = None) -> None:
    """Advance the mission and write the commands (new and retried) that are due now.

    A refused command's outcome carries PX4's newest warning STATUSTEXT since it was first sent.
    """
    # Mission timeouts judge the vehicle, so they run on the bus clock (sim time in a lockstep
    # sim that may run slower or faster than real time); ACK retries guard the link and stay in
    # wall time.
    for request in mission.step(bus.clock.now_ns() / NS_PER_S):
        sender.send(request.command, request.params, now_s, request.retry_window_s)
    for c in sender.due(now_s):
        link.mav.command_long_send(settings.target_system, settings.target_component,
                                   c.command, c.confirmation, *c.params)
        log.info("sent %s (confirmation %d)", px4.COMMAND_NAMES.get(c.command), c.confirmation)
    for outcome in sender.take_finished():
        if not outcome.result.ok and texts is not None:
            reason = texts.reason_since(outcome.queued_s)
            outcome = replace(outcome, reason=reason or "")
        log.info("%s: %s after %d tries%s", outcome.name, outcome.result.name, outcome.tries,
                 f' (PX4: "{outcome.reason}")' if outcome.reason else "")
        mission.on_command_outcome(outcome)
    for t in mission.take_transitions():
        log.info("phase %s -> %s: %s", t.old.value, t.new.value, t.reason)
        bus.counters.detail["phase_reason"] = t.reason[:200]  # padland up's failure reason


def watch_companion(bus: Bus, watch: CompanionWatch, stream: SetpointStream, mission: Mission,
                    view: AutopilotView, sender: px4.CommandSender, wall_now_s: float) -> None:
    """The companion-lost end: hand the vehicle to the autopilot if the pipeline went silent."""
    now_s = bus.clock.now_ns() / NS_PER_S
    if stream.latest is not None:
        watch.on_setpoint(stream.latest.header.stamp_ns, now_s)
    in_offboard = (mission.phase is GatewayPhase.OFFBOARD
                   and view.flight_mode is FlightMode.OFFBOARD)
    for handover in watch.step(now_s, in_offboard):
        log.warning("%s", handover.reason)
        bus.counters.count("companion_lost_commands")
        bus.counters.detail["companion"] = watch.state.value
        sender.send(handover.command, handover.params, wall_now_s)


def forward(bus: Bus, sent: Publisher[SetpointSent], link: mavutil.mavfile,
            settings: GatewaySettings, stream: SetpointStream, setpoint: Setpoint, now_s: float,
            mission: Mission, sender: px4.CommandSender) -> None:
    """Send a new controller setpoint at once (any phase: lockstep) and record it.

    A ``land`` (``rtl``) setpoint first triggers NAV_LAND (NAV_RETURN_TO_LAUNCH), so the
    autopilot has the command before the setpoint that answers the frame it was derived from.
    """
    if setpoint.mode in (SetpointMode.LAND, SetpointMode.RTL):
        if setpoint.mode is SetpointMode.LAND:
            mission.request_land()
        else:
            mission.request_rtl()
        send_commands(bus, link, settings, mission, sender, now_s)
    target, fresh = stream.accept(setpoint, now_s, bus.clock.now_ns())
    send_target(link, settings, target)
    if not fresh:
        bus.counters.count("setpoints_stale")  # older than the watchdog: sent as hold
        return
    send_wall_ns = time.time_ns()
    sent.put(SetpointSent(header=setpoint.header.model_copy(), mode=setpoint.mode,
                          setpoint_seq=setpoint.header.seq, send_wall_ns=send_wall_ns))
    bus.counters.count("setpoints_forwarded")


def send_landing_target(bus: Bus, link: mavutil.mavfile, view: AutopilotView, mission: Mission,
                        settings: GatewaySettings, track: TrackState,
                        lead: TargetLead | None = None) -> None:
    """The tracked pad as LANDING_TARGET (local NED position, the frame's capture time).

    Moved by ``lead`` when there is one.
    """
    if track.status is not TrackStatus.TRACKING or not view.heartbeat_seen:
        if lead is not None:
            lead.gap()
        return
    # The frame's stamp is the sim's clock, which is PX4's (time_boot_ms): the pose at the frame.
    pose = view.pose_at(track.header.stamp_ns // 1_000_000)
    # The rangefinder when it reads: PX4's z drifts with its baro (on SIH up to 1 m against the
    # true height, while the rangefinder agreed within 5 cm), and home's z with it.
    height = view.fresh_rangefinder_m or view.home_z_m - pose.position_ned_m[2]
    if height <= 0:
        return
    k = track.intrinsics or CameraIntrinsics.from_hfov(
        track.image_width_px, track.image_height_px, settings.camera_hfov_rad)
    fix = pad_in_local_ned((track.x[0], track.x[1]),
                           Intrinsics(k.fx_px, k.fy_px, k.cx_px, k.cy_px),
                           (settings.image_x_axis, settings.image_y_axis), height,
                           pose.position_ned_m, pose.yaw_rad,
                           *((pose.roll_rad, pose.pitch_rad) if settings.tilt_compensation
                             else (0.0, 0.0)), settings.camera_position_frd_m)
    if fix is None:
        return
    if lead is not None:
        fix = lead.lead(track.header.stamp_ns, fix, pose.position_ned_m[:2],
                        pose.velocity_ned_mps[:2])
    t = landing_target(track.header.stamp_ns // 1000, fix)
    link.mav.landing_target_send(t.time_usec, 0, t.frame, t.angle_x, t.angle_y, t.distance,
                                 0.0, 0.0, t.x, t.y, t.z, [1.0, 0.0, 0.0, 0.0], t.type,
                                 t.position_valid)
    mission.target_sent = True
    bus.counters.count("landing_targets_sent")


def publish_telemetry(bus: Bus, pub: Publisher[Telemetry], view: AutopilotView,
                      mission: Mission) -> None:
    """Telemetry from the newest autopilot state (on each LOCAL_POSITION_NED).

    Stamped with the state's own time when the autopilot is padland's sim (it answered the
    lockstep handshake), whose clock is the bus clock by construction: then the controller can
    match attitude and frame exactly, and a lockstep run repeats. Otherwise with the time of
    receipt on the bus clock (a real PX4's boot clock is not the bus clock).
    """
    stamp_ns = (view.time_boot_ms * 1_000_000 if view.lockstep_answered
                else bus.clock.now_ns())
    try:
        msg = Telemetry(header=bus.header(stamp_ns),
                        time_boot_ms=view.time_boot_ms % 2**32,
                        position_ned_m=view.position_ned_m, velocity_ned_mps=view.velocity_ned_mps,
                        roll_rad=view.roll_rad, pitch_rad=view.pitch_rad, yaw_rad=view.yaw_rad,
                        height_agl_m=view.height_m, armed=view.armed, flight_mode=view.flight_mode,
                        landed_state=view.landed_state, phase=mission.phase,
                        rangefinder_m=view.fresh_rangefinder_m)
    except ValidationError as exc:  # out-of-range values from the autopilot: count, skip
        bus.counters.count("telemetry_invalid")
        log.warning("telemetry not published: %s", exc.errors(include_url=False)[0]["msg"])
        return
    pub.put(msg)


def main() -> int:
    """Entry point of ``python -m services.gateway``."""
    settings, bus_settings, log, stop = start_service("gateway", GatewaySettings)
    with open_session(bus_settings) as session:
        return run(session, bus_settings, settings, stop)


if __name__ == "__main__":
    raise SystemExit(main())
