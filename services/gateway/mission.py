"""The gateway's mission sequence as a state machine over :class:`schemas.GatewayPhase`.

Pure: the shell reports what the autopilot says (``observe_*``) and how commands ended
(:meth:`Mission.on_command_outcome`), calls :meth:`Mission.step` every loop with the time, and
sends the commands it returns (through a :class:`~.px4_protocol.CommandSender`). The time is the
bus clock: the timeouts judge the vehicle, so in simulation they count sim time.

With ``auto_mission`` (PX4 semantics)::

    CONNECTING --autopilot heartbeat--> READY --home position--> ARMING (ARM)
    ARMING --heartbeat armed--> TAKEOFF (NAV_TAKEOFF to home AMSL + start altitude)
    TAKEOFF --AUTO.LOITER at start altitude--> (DO_SET_MODE OFFBOARD) --mode OFFBOARD--> OFFBOARD
    OFFBOARD --land setpoint--> LANDING (NAV_LAND) --on ground and disarmed--> LANDED
    OFFBOARD --rtl setpoint--> LANDING (NAV_RETURN_TO_LAUNCH) --on ground and disarmed--> LANDED
    OFFBOARD --on ground and disarmed (the controller's touchdown in OFFBOARD)--> LANDED

Started (or restarted) with the vehicle armed in the air, the gateway resumes: READY -->
OFFBOARD if PX4 is still in OFFBOARD, else READY --> TAKEOFF (DO_SET_MODE OFFBOARD at once;
a takeoff under way is let finish) --mode OFFBOARD--> OFFBOARD.

A command that ends DENIED/FAILED/UNSUPPORTED/TIMED_OUT..., a timeout, a disarm in the air or
the autopilot leaving OFFBOARD for anything but AUTO.LAND ends in FAILED (the shell keeps
streaming hold setpoints; a pilot takes over). Without ``auto_mission`` the gateway never arms
or takes off: READY --pilot selects OFFBOARD--> OFFBOARD, and leaving OFFBOARD returns to READY.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas import FlightMode, GatewayPhase, LandedState
from services.gateway import px4_protocol as px4

TERMINAL = (GatewayPhase.LANDED, GatewayPhase.FAILED)


AIRBORNE = (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING)


@dataclass(frozen=True)
class MissionConfig:
    """Mission parameters (built from the gateway settings)."""

    auto_mission: bool = True
    start_altitude_m: float = 4.0  # [m] above home
    takeoff_tolerance_m: float = 0.5  # [m] below the start altitude still counts as reached
    # [s] from the ARM command until the heartbeat says armed; refusals (TEMPORARILY_REJECTED
    # while PX4 starts up: pre-arm checks, EKF not ready) are retried all that time.
    arm_timeout_s: float = 60.0
    takeoff_timeout_s: float = 30.0  # [s] from NAV_TAKEOFF until AUTO.LOITER at altitude
    offboard_timeout_s: float = 10.0  # [s] from DO_SET_MODE until the heartbeat says OFFBOARD
    landing_timeout_s: float = 120.0  # [s] from NAV_LAND (or RTL) until on ground and disarmed
    # Precision landing by the autopilot on LANDING_TARGET (PX4 AUTO.PRECLAND) instead of
    # OFFBOARD: after takeoff, once a target was sent, COMMAND_LONG 23 and straight to LANDING.
    landing_target: bool = False
    # A restarted gateway: resumes a vehicle that is armed, never arms it for a new flight.
    resume_only: bool = False


@dataclass(frozen=True)
class CommandRequest:
    """A command the mission wants sent."""

    command: int
    params: px4.Params
    retry_window_s: float | None = None  # retry TEMPORARILY_REJECTED this long (arming)


@dataclass(frozen=True)
class Transition:
    """A phase change (or, with ``old == new``, a notable event) and why."""

    old: GatewayPhase
    new: GatewayPhase
    reason: str


class Mission:
    """The mission sequence; see the module docstring.

    Attributes:
        phase: the current phase.
    """

    def __init__(self, config: MissionConfig) -> None:
        self.config = config
        self.phase = GatewayPhase.CONNECTING
        self.heartbeat_seen = False
        self.flight_mode = FlightMode.UNKNOWN
        self.armed = False
        self.landed_state = LandedState.UNDEFINED
        self.height_m: float | None = None
        self.home_altitude_amsl_m: float | None = None
        self._phase_since_s: float | None = None
        self._land_requested = False
        self._rtl_requested = False
        self._resuming = False  # armed in the air at start: OFFBOARD without a takeoff
        self._offboard_requested_s: float | None = None
        self._touchdown = False
        self._flown_in_offboard = False  # airborne seen in OFFBOARD: a touchdown there counts
        self.target_sent = False  # a LANDING_TARGET went to the autopilot (landing_target)
        self._outcomes: dict[int, px4.CommandOutcome] = {}
        self._transitions: list[Transition] = []

    # -- observations ---------------------------------------------------------------------------
    def observe_heartbeat(self, flight_mode: FlightMode, armed: bool) -> None:
        """The autopilot's HEARTBEAT (mode decoded from custom_mode, armed from base_mode)."""
        self.heartbeat_seen = True
        self.flight_mode = flight_mode
        self.armed = armed

    def observe_home(self, altitude_amsl_m: float) -> None:
        """HOME_POSITION's altitude [m AMSL]."""
        self.home_altitude_amsl_m = altitude_amsl_m

    def observe_landed_state(self, landed_state: LandedState) -> None:
        """EXTENDED_SYS_STATE's landed state."""
        self.landed_state = landed_state

    def observe_height(self, height_m: float) -> None:
        """Height above home from LOCAL_POSITION_NED (-z) [m]."""
        self.height_m = height_m

    def on_command_outcome(self, outcome: px4.CommandOutcome) -> None:
        """A command finished (ACK or timed out)."""
        self._outcomes[outcome.command] = outcome

    def request_land(self) -> None:
        """The controller sent a ``land`` setpoint; honoured in OFFBOARD only."""
        if self.phase is GatewayPhase.OFFBOARD:
            self._land_requested = True

    def request_rtl(self) -> None:
        """The controller sent an ``rtl`` setpoint (its final action); honoured in OFFBOARD."""
        if self.phase is GatewayPhase.OFFBOARD:
            self._rtl_requested = True

    def take_transitions(self) -> list[Transition]:
        """Phase changes and events since the last call, for the log."""
        out, self._transitions = self._transitions, []
        return out

    # -- the sequence -----------------------------------------------------------------------------
    def step(self, now_s: float) -> list[CommandRequest]:
        """Advance the sequence; returns the commands to send now."""
        if self._phase_since_s is None:
            self._phase_since_s = now_s
        handler = {
            GatewayPhase.CONNECTING: self._connecting, GatewayPhase.READY: self._ready,
            GatewayPhase.ARMING: self._arming, GatewayPhase.TAKEOFF: self._takeoff,
            GatewayPhase.OFFBOARD: self._offboard, GatewayPhase.LANDING: self._landing,
        }.get(self.phase)
        return handler(now_s) if handler is not None else []

    def _go(self, phase: GatewayPhase, reason: str, now_s: float) -> None:
        self._transitions.append(Transition(self.phase, phase, reason))
        self.phase = phase
        self._phase_since_s = now_s
        if phase is not GatewayPhase.OFFBOARD:
            self._land_requested = self._rtl_requested = False

    def _elapsed(self, now_s: float) -> float:
        return now_s - (self._phase_since_s if self._phase_since_s is not None else now_s)

    def _command(self, command: int, params: px4.Params,
                 retry_window_s: float | None = None) -> CommandRequest:
        self._outcomes.pop(command, None)
        return CommandRequest(command, params, retry_window_s)

    def on_autopilot_reboot(self, now_s: float) -> None:
        """The autopilot's clock restarted: in flight that is a failure, else start over."""
        if self.phase in (GatewayPhase.TAKEOFF, GatewayPhase.OFFBOARD, GatewayPhase.LANDING):
            self._go(GatewayPhase.FAILED, "autopilot rebooted in flight", now_s)
        elif self.phase not in TERMINAL:
            self.heartbeat_seen = False
            self.home_altitude_amsl_m = None
            self._go(GatewayPhase.CONNECTING, "autopilot rebooted: waiting for it again", now_s)

    def _refused(self, command: int) -> px4.CommandOutcome | None:
        outcome = self._outcomes.get(command)
        return outcome if outcome is not None and not outcome.result.ok else None

    def _connecting(self, now_s: float) -> list[CommandRequest]:
        if self.heartbeat_seen:
            self._go(GatewayPhase.READY, "autopilot heartbeat received", now_s)
        return []

    def _ready(self, now_s: float) -> list[CommandRequest]:
        if not self.config.auto_mission:
            if self.flight_mode is FlightMode.OFFBOARD:
                self._go(GatewayPhase.OFFBOARD, "pilot selected OFFBOARD", now_s)
            return []
        landing = self.flight_mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_PRECLAND)
        if self.armed and (landing and self.landed_state is not LandedState.UNDEFINED):
            # Restarted while the autopilot lands (the controller's NAV_LAND, or a failsafe's):
            # follow it to the ground.
            self._go(GatewayPhase.LANDING, f"resumed: the autopilot is landing "
                     f"({self.flight_mode.value})", now_s)
            return []
        if self.armed and self.landed_state in AIRBORNE:
            # Flying already: this gateway was restarted mid-flight (or started late). Take the
            # vehicle back, whatever PX4's offboard-loss failsafe made of it meanwhile; a
            # takeoff under way is let finish.
            if self.flight_mode is FlightMode.OFFBOARD:
                self._go(GatewayPhase.OFFBOARD, "resumed: the autopilot is in OFFBOARD", now_s)
                return []
            self._resuming = self.flight_mode is not FlightMode.AUTO_TAKEOFF
            self._go(GatewayPhase.TAKEOFF, f"armed in the air in {self.flight_mode.value}: "
                     "resuming", now_s)
            return []
        if self.armed and self.landed_state is LandedState.UNDEFINED:
            return []  # in the air or not: EXTENDED_SYS_STATE will say
        if self.config.resume_only and not self.armed:
            if self.landed_state is LandedState.ON_GROUND:
                self._go(GatewayPhase.LANDED, "restarted with the vehicle on the ground and "
                         "disarmed: the flight is over (resume_only: no new takeoff)", now_s)
            return []
        if self.home_altitude_amsl_m is None:
            return []
        if self.armed:
            self._go(GatewayPhase.TAKEOFF, "already armed: taking off", now_s)
            return [self._takeoff_command()]
        self._go(GatewayPhase.ARMING, "home position known: arming", now_s)
        return [self._command(px4.MAV_CMD_COMPONENT_ARM_DISARM, px4.arm_params(True),
                              retry_window_s=self.config.arm_timeout_s)]

    def _takeoff_command(self) -> CommandRequest:
        assert self.home_altitude_amsl_m is not None
        return self._command(px4.MAV_CMD_NAV_TAKEOFF, px4.takeoff_params(
            self.home_altitude_amsl_m + self.config.start_altitude_m))

    def _arming(self, now_s: float) -> list[CommandRequest]:
        if (refused := self._refused(px4.MAV_CMD_COMPONENT_ARM_DISARM)) is not None:
            hint = ("no COMMAND_ACK came back: check the MAVLink link (port, target system)"
                    if refused.result is px4.CommandResult.TIMED_OUT else
                    "check PX4's pre-arm checks (COM_ARM_* parameters, estimator) or raise "
                    "arm_timeout_s")
            self._go(GatewayPhase.FAILED, f"arming refused: {refused.result.name} after "
                     f"{refused.tries} tries{_why(refused)}; {hint}", now_s)
        elif self.armed:
            self._go(GatewayPhase.TAKEOFF, "armed: taking off to "
                     f"{self.config.start_altitude_m:.1f} m", now_s)
            return [self._takeoff_command()]
        elif self._elapsed(now_s) > self.config.arm_timeout_s:
            self._go(GatewayPhase.FAILED, f"not armed {self.config.arm_timeout_s:.0f} s after "
                     "the ARM command", now_s)
        return []

    def _takeoff(self, now_s: float) -> list[CommandRequest]:
        c = self.config
        for command, what in ((px4.MAV_CMD_NAV_TAKEOFF, "takeoff"),
                              (px4.MAV_CMD_DO_SET_MODE, "OFFBOARD")):
            if (refused := self._refused(command)) is not None:
                self._go(GatewayPhase.FAILED, f"{what} refused: {refused.result.name} after "
                         f"{refused.tries} tries{_why(refused)}", now_s)
                return []
        if not self.armed:
            self._go(GatewayPhase.FAILED, "disarmed during takeoff", now_s)
        elif self.flight_mode is FlightMode.OFFBOARD:
            self._offboard_requested_s = None
            self._go(GatewayPhase.OFFBOARD, "autopilot in OFFBOARD: forwarding setpoints", now_s)
        elif self._offboard_requested_s is not None:
            if now_s - self._offboard_requested_s > c.offboard_timeout_s:
                self._go(GatewayPhase.FAILED, f"not in OFFBOARD {c.offboard_timeout_s:.0f} s "
                         "after DO_SET_MODE", now_s)
        elif self.takeoff_reached() and c.landing_target:
            if self.target_sent:
                self._go(GatewayPhase.LANDING, "takeoff done, pad tracked: autopilot precision "
                         "landing on LANDING_TARGET (NAV_PRECLAND)", now_s)
                self._touchdown = False
                return [self._command(px4.MAV_CMD_NAV_PRECLAND, px4.land_params())]
        elif self.takeoff_reached() or self._resuming:
            self._offboard_requested_s = now_s
            self._transitions.append(Transition(self.phase, self.phase, (
                f"resuming at {self.height_m:.2f} m: requesting OFFBOARD" if self._resuming
                else f"takeoff done at {self.height_m:.2f} m: requesting OFFBOARD")))
            return [self._command(px4.MAV_CMD_DO_SET_MODE, px4.offboard_params())]
        elif self._elapsed(now_s) > c.takeoff_timeout_s:
            self._go(GatewayPhase.FAILED, f"takeoff not done after {c.takeoff_timeout_s:.0f} s "
                     f"(mode {self.flight_mode.value}, height {self.height_m})", now_s)
        return []

    def takeoff_reached(self) -> bool:
        """PX4 is back in AUTO.LOITER at (nearly) the start altitude: takeoff complete."""
        return (self.flight_mode is FlightMode.AUTO_LOITER and self.height_m is not None
                and self.height_m >= self.config.start_altitude_m - self.config.takeoff_tolerance_m)

    def _offboard(self, now_s: float) -> list[CommandRequest]:
        if self.landed_state in AIRBORNE:
            self._flown_in_offboard = True
        grounded = self._flown_in_offboard and self.landed_state is LandedState.ON_GROUND
        if grounded and not self.armed:
            # The controller flew the touchdown in OFFBOARD (touchdown=offboard); PX4 stays in
            # OFFBOARD after its land detector's auto-disarm.
            self._go(GatewayPhase.LANDED, "on ground and disarmed in OFFBOARD", now_s)
        elif grounded and not self._touchdown:
            self._touchdown = True
            self._transitions.append(Transition(self.phase, self.phase, "touchdown in "
                                                "OFFBOARD: waiting for the auto-disarm"))
        elif self.flight_mode is FlightMode.AUTO_LAND:
            self._go(GatewayPhase.LANDING, "autopilot switched to AUTO.LAND", now_s)
        elif self.flight_mode is not FlightMode.OFFBOARD:
            if self.config.auto_mission:
                hint = (" (a PX4 failsafe: offboard setpoints lost for COM_OF_LOSS_T, action "
                        "COM_OBL_RC_ACT)" if self.flight_mode in (
                            FlightMode.AUTO_RTL, FlightMode.AUTO_LOITER) else "")
                self._go(GatewayPhase.FAILED, f"autopilot left OFFBOARD for "
                         f"{self.flight_mode.value}{hint}", now_s)
            else:
                self._go(GatewayPhase.READY, f"pilot left OFFBOARD for {self.flight_mode.value}",
                         now_s)
        elif self._rtl_requested:
            self._go(GatewayPhase.LANDING, "controller's final action: return to launch "
                     "(NAV_RETURN_TO_LAUNCH)", now_s)
            self._touchdown = False
            return [self._command(px4.MAV_CMD_NAV_RETURN_TO_LAUNCH, px4.rtl_params())]
        elif self._land_requested:
            self._go(GatewayPhase.LANDING, "controller's landing condition met: NAV_LAND", now_s)
            self._touchdown = False
            return [self._command(px4.MAV_CMD_NAV_LAND, px4.land_params())]
        return []

    def _landing(self, now_s: float) -> list[CommandRequest]:
        refused = (self._refused(px4.MAV_CMD_NAV_LAND) or self._refused(px4.MAV_CMD_NAV_PRECLAND)
                   or self._refused(px4.MAV_CMD_NAV_RETURN_TO_LAUNCH))
        if refused is not None and self.flight_mode not in (
                FlightMode.AUTO_LAND, FlightMode.AUTO_PRECLAND, FlightMode.AUTO_RTL):
            self._go(GatewayPhase.FAILED, f"{refused.name} refused: {refused.result.name} after "
                     f"{refused.tries} tries{_why(refused)}", now_s)
        elif self.landed_state is LandedState.ON_GROUND and not self.armed:
            self._go(GatewayPhase.LANDED, "on ground and disarmed", now_s)
        elif self.landed_state is LandedState.ON_GROUND and not self._touchdown:
            self._touchdown = True
            self._transitions.append(Transition(self.phase, self.phase,
                                                "touchdown: waiting for the auto-disarm"))
        elif self._elapsed(now_s) > self.config.landing_timeout_s:
            self._go(GatewayPhase.FAILED, f"not landed {self.config.landing_timeout_s:.0f} s "
                     "after the landing command", now_s)
        return []


def _why(outcome: px4.CommandOutcome) -> str:
    """`` (PX4: "...")`` when the autopilot said why in a STATUSTEXT, else nothing."""
    return f' (PX4: "{outcome.reason}")' if outcome.reason else ""
