"""The mission state machine on scripted autopilot observations and command results."""

from __future__ import annotations

from schemas import FlightMode, GatewayPhase, LandedState
from services.gateway import px4_protocol as px4
from services.gateway.mission import Mission, MissionConfig
from services.gateway.px4_protocol import CommandOutcome, CommandResult

P = GatewayPhase
HOME_AMSL_M = 488.0


def ok(cmd: int) -> CommandOutcome:
    return CommandOutcome(cmd, CommandResult.ACCEPTED, 1)


def commands(reqs) -> list[int]:
    return [r.command for r in reqs]


def to_ready(m: Mission, t: float = 0.0) -> None:
    assert m.step(t) == [] and m.phase is P.CONNECTING
    m.observe_heartbeat(FlightMode.AUTO_LOITER, armed=False)
    m.observe_landed_state(LandedState.ON_GROUND)
    m.observe_height(0.0)
    assert m.step(t) == [] and m.phase is P.READY


def test_full_auto_sequence() -> None:
    m = Mission(MissionConfig(start_altitude_m=4.0))
    to_ready(m)
    assert m.step(0.1) == []  # no home yet: keep streaming, do not arm
    m.observe_home(HOME_AMSL_M)
    assert commands(m.step(0.2)) == [px4.MAV_CMD_COMPONENT_ARM_DISARM]
    assert m.phase is P.ARMING
    m.on_command_outcome(ok(px4.MAV_CMD_COMPONENT_ARM_DISARM))
    assert m.step(0.3) == []  # accepted but the heartbeat does not say armed yet
    m.observe_heartbeat(FlightMode.AUTO_LOITER, armed=True)
    (takeoff,) = m.step(0.4)
    assert takeoff.command == px4.MAV_CMD_NAV_TAKEOFF and m.phase is P.TAKEOFF
    assert takeoff.params[6] == HOME_AMSL_M + 4.0  # AMSL
    m.on_command_outcome(ok(px4.MAV_CMD_NAV_TAKEOFF))
    m.observe_heartbeat(FlightMode.AUTO_TAKEOFF, armed=True)
    m.observe_height(2.0)
    assert m.step(2.0) == []
    m.observe_heartbeat(FlightMode.AUTO_LOITER, armed=True)
    assert m.step(3.0) == []  # loiter, but not at altitude
    m.observe_height(3.8)
    (mode,) = m.step(4.0)
    assert mode.command == px4.MAV_CMD_DO_SET_MODE and mode.params[:2] == (1.0, 6.0)
    assert m.step(4.1) == []  # requested once
    m.on_command_outcome(ok(px4.MAV_CMD_DO_SET_MODE))
    m.observe_heartbeat(FlightMode.OFFBOARD, armed=True)
    m.step(4.5)
    assert m.phase is P.OFFBOARD
    m.request_land()
    assert commands(m.step(10.0)) == [px4.MAV_CMD_NAV_LAND] and m.phase is P.LANDING
    m.observe_heartbeat(FlightMode.AUTO_LAND, armed=True)
    m.observe_landed_state(LandedState.ON_GROUND)
    m.step(20.0)
    assert m.phase is P.LANDING  # touchdown, not yet disarmed
    m.observe_heartbeat(FlightMode.AUTO_LAND, armed=False)
    m.step(22.0)
    assert m.phase is P.LANDED
    log = m.take_transitions()
    assert [t.new for t in log if t.new != t.old] == [
        P.READY, P.ARMING, P.TAKEOFF, P.OFFBOARD, P.LANDING, P.LANDED]
    assert any("touchdown" in t.reason for t in log)


def test_denied_arm_fails() -> None:
    m = Mission(MissionConfig())
    to_ready(m)
    m.observe_home(HOME_AMSL_M)
    m.step(0.0)
    m.on_command_outcome(CommandOutcome(px4.MAV_CMD_COMPONENT_ARM_DISARM,
                                        CommandResult.DENIED, 1))
    assert m.step(0.1) == [] and m.phase is P.FAILED
    assert "DENIED" in m.take_transitions()[-1].reason
    assert m.step(100.0) == [] and m.phase is P.FAILED  # terminal


def test_timed_out_takeoff_and_timeouts() -> None:
    m = Mission(MissionConfig(arm_timeout_s=5.0))
    to_ready(m)
    m.observe_home(HOME_AMSL_M)
    m.step(0.0)
    m.step(5.1)
    assert m.phase is P.FAILED and "not armed" in m.take_transitions()[-1].reason
    m = Mission(MissionConfig(takeoff_timeout_s=30.0))
    to_ready(m)
    m.observe_home(HOME_AMSL_M)
    m.observe_heartbeat(FlightMode.AUTO_LOITER, armed=True)
    assert commands(m.step(0.0)) == [px4.MAV_CMD_NAV_TAKEOFF]  # already armed
    m.on_command_outcome(CommandOutcome(px4.MAV_CMD_NAV_TAKEOFF, CommandResult.TIMED_OUT, 5))
    m.step(5.0)
    assert m.phase is P.FAILED and "TIMED_OUT" in m.take_transitions()[-1].reason


def test_leaving_offboard() -> None:
    def in_offboard(auto: bool) -> Mission:
        m = Mission(MissionConfig(auto_mission=auto))
        to_ready(m)
        m.observe_heartbeat(FlightMode.OFFBOARD, armed=True)
        m.phase = P.OFFBOARD  # reached as in test_full_auto_sequence
        return m

    m = in_offboard(auto=True)
    m.observe_heartbeat(FlightMode.POSCTL, armed=True)
    m.step(1.0)
    assert m.phase is P.FAILED
    m = in_offboard(auto=True)
    m.observe_heartbeat(FlightMode.AUTO_LAND, armed=True)
    m.step(1.0)
    assert m.phase is P.LANDING  # e.g. a pilot or failsafe chose land: follow it
    m = in_offboard(auto=False)
    m.observe_heartbeat(FlightMode.POSCTL, armed=True)
    m.step(1.0)
    assert m.phase is P.READY


def test_controller_rtl_returns_and_lands_at_home() -> None:
    """The controller's ``rtl`` final action: NAV_RETURN_TO_LAUNCH, then the landing at home."""
    m = Mission(MissionConfig())
    to_ready(m)
    m.request_rtl()  # ignored outside offboard
    m.observe_heartbeat(FlightMode.OFFBOARD, armed=True)
    m.phase = P.OFFBOARD  # reached as in test_full_auto_sequence
    m.observe_landed_state(LandedState.IN_AIR)
    m.request_rtl()
    (rtl,) = m.step(10.0)
    assert rtl.command == px4.MAV_CMD_NAV_RETURN_TO_LAUNCH and m.phase is P.LANDING
    assert m.step(10.1) == []  # once
    m.observe_heartbeat(FlightMode.AUTO_RTL, armed=True)  # climbing, returning: not a failure
    m.step(30.0)
    assert m.phase is P.LANDING
    m.observe_landed_state(LandedState.ON_GROUND)
    m.observe_heartbeat(FlightMode.AUTO_RTL, armed=False)
    m.step(60.0)
    assert m.phase is P.LANDED
    reasons = [t.reason for t in m.take_transitions()]
    assert any("return to launch" in r for r in reasons), reasons
    # Refused while still in OFFBOARD: the sequence fails and says why.
    m = Mission(MissionConfig())
    to_ready(m)
    m.observe_heartbeat(FlightMode.OFFBOARD, armed=True)
    m.phase = P.OFFBOARD
    m.request_rtl()
    m.step(1.0)
    m.on_command_outcome(CommandOutcome(px4.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                        CommandResult.DENIED, 1))
    m.step(1.1)
    assert m.phase is P.FAILED and "NAV_RETURN_TO_LAUNCH refused" in m.take_transitions()[-1].reason


def test_manual_mission_never_arms() -> None:
    m = Mission(MissionConfig(auto_mission=False))
    to_ready(m)
    m.observe_home(HOME_AMSL_M)
    assert all(m.step(t) == [] for t in (1.0, 100.0)) and m.phase is P.READY
    m.request_land()  # ignored outside offboard
    m.observe_heartbeat(FlightMode.OFFBOARD, armed=True)
    assert m.step(101.0) == [] and m.phase is P.OFFBOARD
    m.request_land()
    assert commands(m.step(102.0)) == [px4.MAV_CMD_NAV_LAND]


def _airborne(m: Mission) -> None:
    to_ready(m)
    m.observe_home(HOME_AMSL_M)
    (arm,) = m.step(0.2)
    assert arm.retry_window_s == m.config.arm_timeout_s  # refusals retried all that time
    m.observe_heartbeat(FlightMode.AUTO_LOITER, armed=True)
    m.step(0.4)
    m.observe_landed_state(LandedState.IN_AIR)
    m.observe_height(3.9)


def test_landing_target_mode_starts_px4_precision_land_after_takeoff() -> None:
    m = Mission(MissionConfig(start_altitude_m=4.0, landing_target=True))
    _airborne(m)
    assert m.step(5.0) == [] and m.phase is P.TAKEOFF  # no LANDING_TARGET sent yet
    m.target_sent = True
    (precland,) = m.step(5.1)
    assert precland.command == px4.MAV_CMD_NAV_PRECLAND == 23 and m.phase is P.LANDING
    m.observe_heartbeat(FlightMode.AUTO_PRECLAND, armed=True)
    m.on_command_outcome(CommandOutcome(23, CommandResult.TEMPORARILY_REJECTED, 1))
    assert m.step(6.0) == [] and m.phase is P.LANDING  # PX4 is in AUTO.PRECLAND anyway
    m.observe_landed_state(LandedState.ON_GROUND)
    m.observe_heartbeat(FlightMode.AUTO_PRECLAND, armed=False)
    m.step(20.0)
    assert m.phase is P.LANDED


def test_reboot_fails_in_flight_and_restarts_on_the_ground() -> None:
    m = Mission(MissionConfig())
    _airborne(m)
    assert m.phase is P.TAKEOFF
    m.on_autopilot_reboot(1.0)
    assert m.phase is P.FAILED and "rebooted" in m.take_transitions()[-1].reason
    m = Mission(MissionConfig())
    to_ready(m)
    m.on_autopilot_reboot(1.0)
    assert m.phase is P.CONNECTING and m.home_altitude_amsl_m is None
    to_ready(m, 2.0)


def test_refusal_reason_from_statustext_is_in_the_failure() -> None:
    m = Mission(MissionConfig())
    to_ready(m)
    m.observe_home(HOME_AMSL_M)
    m.step(0.2)
    m.on_command_outcome(CommandOutcome(400, CommandResult.TEMPORARILY_REJECTED, 58,
                                        reason="Preflight Fail: heading estimate not stable"))
    m.step(0.3)
    reason = m.take_transitions()[-1].reason
    assert m.phase is P.FAILED and "heading estimate not stable" in reason and "COM_ARM" in reason


def test_a_restarted_gateway_resumes_a_vehicle_in_the_air() -> None:
    """Armed in the air at start: no arm, no takeoff; OFFBOARD again from a failsafe's hold or
    return (an autopilot landing is followed instead: see the next test)."""
    def started(mode: FlightMode) -> Mission:
        m = Mission(MissionConfig(start_altitude_m=4.0))
        assert m.step(0.0) == []
        m.observe_heartbeat(mode, armed=True)
        m.observe_height(2.1)  # below the start altitude: PX4's failsafe was landing it
        assert m.step(0.1) == [] and m.phase is P.READY
        assert m.step(0.2) == []  # landed state not known yet: wait, send nothing
        m.observe_landed_state(LandedState.IN_AIR)
        return m

    m = started(FlightMode.OFFBOARD)
    assert m.step(0.3) == [] and m.phase is P.OFFBOARD  # no home needed to go on
    for failsafe in (FlightMode.AUTO_LOITER, FlightMode.AUTO_RTL):  # AUTO.LAND is followed
        m = started(failsafe)
        assert m.step(0.3) == [] and m.phase is P.TAKEOFF
        (mode,) = m.step(0.4)
        assert mode.command == px4.MAV_CMD_DO_SET_MODE and mode.params[:2] == (1.0, 6.0)
        m.on_command_outcome(ok(px4.MAV_CMD_DO_SET_MODE))
        m.observe_heartbeat(FlightMode.OFFBOARD, armed=True)
        m.step(0.6)
        assert m.phase is P.OFFBOARD, failsafe
        assert any("resuming at 2.10 m" in t.reason for t in m.take_transitions())
    # A takeoff under way is let finish before OFFBOARD.
    m = started(FlightMode.AUTO_TAKEOFF)
    m.step(0.3)
    assert m.step(0.4) == [] and m.phase is P.TAKEOFF
    m.observe_heartbeat(FlightMode.AUTO_LOITER, armed=True)
    m.observe_height(3.9)
    (mode,) = m.step(1.0)
    assert mode.command == px4.MAV_CMD_DO_SET_MODE
    # Armed on the ground: the usual takeoff once home is known.
    m = Mission(MissionConfig())
    to_ready(m)
    m.observe_heartbeat(FlightMode.AUTO_LOITER, armed=True)
    assert m.step(0.1) == []
    m.observe_home(HOME_AMSL_M)
    assert commands(m.step(0.2)) == [px4.MAV_CMD_NAV_TAKEOFF]


def test_a_restarted_gateway_follows_a_landing_and_never_takes_off_again() -> None:
    """resume_only (a restarted gateway): the autopilot's landing is followed to LANDED; a
    vehicle found disarmed on the ground ends the mission, it is not armed again."""
    m = Mission(MissionConfig(resume_only=True))
    m.step(0.0)
    m.observe_heartbeat(FlightMode.AUTO_LAND, armed=True)
    m.observe_landed_state(LandedState.LANDING)
    m.observe_home(HOME_AMSL_M)
    assert m.step(0.1) == [] and m.phase is P.READY
    assert m.step(0.2) == [] and m.phase is P.LANDING
    m.observe_landed_state(LandedState.ON_GROUND)
    m.observe_heartbeat(FlightMode.AUTO_LAND, armed=False)
    assert m.step(3.0) == [] and m.phase is P.LANDED
    m = Mission(MissionConfig(resume_only=True))
    to_ready(m)
    m.observe_home(HOME_AMSL_M)
    assert m.step(0.1) == [] and m.phase is P.LANDED  # no ARM
    assert "no new takeoff" in m.take_transitions()[-1].reason
    m = Mission(MissionConfig())  # a first start arms as ever
    to_ready(m)
    m.observe_home(HOME_AMSL_M)
    assert commands(m.step(0.1)) == [px4.MAV_CMD_COMPONENT_ARM_DISARM]


def test_a_touchdown_flown_in_offboard_ends_landed_once_px4_disarms() -> None:
    """PX4 SIH, seen here: OFFBOARD with a 0.5 m/s down setpoint touched down, EXTENDED_SYS_STATE
    said ON_GROUND, and commander auto-disarmed (COM_DISARM_LAND) with the mode still OFFBOARD."""
    m = Mission(MissionConfig())
    to_ready(m)
    m.observe_heartbeat(FlightMode.OFFBOARD, armed=True)
    m.phase = P.OFFBOARD  # reached as in test_full_auto_sequence
    m.observe_landed_state(LandedState.IN_AIR)
    m.step(1.0)
    m.observe_landed_state(LandedState.ON_GROUND)
    m.step(2.0)
    assert m.phase is P.OFFBOARD  # touchdown, still armed
    assert any("touchdown in OFFBOARD" in t.reason for t in m.take_transitions())
    m.observe_heartbeat(FlightMode.OFFBOARD, armed=False)
    m.step(4.0)
    assert m.phase is P.LANDED
    # A pilot selecting OFFBOARD on the ground, disarmed, has not landed anything.
    m = Mission(MissionConfig(auto_mission=False))
    to_ready(m)
    m.observe_heartbeat(FlightMode.OFFBOARD, armed=False)
    m.step(1.0)
    assert m.phase is P.OFFBOARD
    m.step(2.0)
    assert m.phase is P.OFFBOARD
