"""Gateway service: the companion computer's MAVLink link to PX4 (offboard velocity control).

Reads:
    ``padland/<vehicle>/controller/setpoint`` (:class:`schemas.Setpoint`), FIFO of 16.
Writes:
    ``padland/<vehicle>/gateway/telemetry`` (:class:`schemas.Telemetry`), one per
    LOCAL_POSITION_NED from the autopilot (stamp = bus clock at reception, phase = mission phase).
    ``padland/<vehicle>/gateway/sent`` (:class:`schemas.SetpointSent`), one per forwarded setpoint
    (the setpoint's header; ``send_wall_ns`` right after the MAVLink write).
    ``padland/<vehicle>/gateway/status`` (:class:`schemas.ServiceStatus`); detail counters
    setpoints_forwarded, setpoints_repeated, holds_streamed, commands_sent, commands_retried,
    mavlink_bad_data, mavlink_ignored (other senders, unused types, non-finite values), phase.
MAVLink (sysid 1, compid 191, HEARTBEAT MAV_TYPE_ONBOARD_CONTROLLER/MAV_AUTOPILOT_INVALID at 1 Hz):
    sends SET_POSITION_TARGET_LOCAL_NED (BODY_NED, mask 0x05C7; every new setpoint at once, the
    newest again at ``setpoint_rate_hz``, zero-velocity hold when none is fresher than
    ``setpoint_timeout_s`` by the bus clock; repeats and holds keep the old time_boot_ms) and
    COMMAND_LONG (arm, takeoff, offboard, land; retried with confirmation + 1); reads only the
    autopilot's (autopilot 12, compid 1) HEARTBEAT, HOME_POSITION, LOCAL_POSITION_NED, ATTITUDE,
    EXTENDED_SYS_STATE, COMMAND_ACK.

Settings (env ``PADLAND_GATEWAY_``, YAML section ``gateway``; see :mod:`.settings`):
    mavlink_connection "udpin:0.0.0.0:14540", baud 921600, source_system 1,
    source_component 191, target_system 1, target_component 1, start_altitude_m 4.0,
    setpoint_rate_hz 20 (>= 10), setpoint_timeout_s 0.5, command_ack_timeout_s 1.0,
    command_max_tries 5, arm_timeout_s 10, takeoff_timeout_s 30, offboard_timeout_s 10,
    landing_timeout_s 120, takeoff_tolerance_m 0.5, auto_mission True.

Core: :mod:`.px4_protocol` (constants, modes, setpoint fields,
:class:`~.px4_protocol.CommandSender`), :mod:`.mission` (:class:`~.mission.Mission`),
:mod:`.stream` (:class:`~.stream.SetpointStream`) and :mod:`.autopilot`
(:class:`~.autopilot.AutopilotView`: which MAVLink messages count).
"""
