"""The PX4 stand-in as a pure object: modes, ACKs, offboard rules, takeoff, land, auto-disarm."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from schemas import FlightMode, LandedState
from services.sim.camera_model import make_intrinsics
from services.sim.dynamics import Dynamics, DynamicsParams, VehicleState
from services.sim.px4 import Px4Params, Px4StandIn, custom_mode
from services.sim.px4_streams import ONBOARD_RATES_HZ, LinkStreams

NAN = math.nan
GCS = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)  # the gateway's identity
VEL_YAWRATE = 0x05C7
YAWRATE_ONLY = 0b111 | 0b111 << 3 | 0b111 << 6 | 1024  # ignores position, velocity, accel, yaw


def _rx(msg):
    """Pack and re-parse a message so it carries the sender's ids, like one off the wire."""
    buf = msg.pack(GCS)
    return mavlink.MAVLink(None).parse_buffer(buf)[0]


def command(cmd: int, *params: float, confirmation: int = 0):
    p = [*params, *([NAN] * (7 - len(params)))]
    return _rx(GCS.command_long_encode(1, 1, cmd, confirmation, *p))


def setpoint(t_ms: int, vx: float = 0.0, vy: float = 0.0, vz: float = 0.0, yaw_rate: float = 0.0,
             mask: int = VEL_YAWRATE, frame: int = mavlink.MAV_FRAME_BODY_NED):
    return _rx(GCS.set_position_target_local_ned_encode(
        t_ms, 1, 1, frame, mask, 0, 0, 0, vx, vy, vz, 0, 0, 0, 0, yaw_rate))


class Flight:
    """A stand-in and a sim clock stepping in 50 ms frames."""

    def __init__(self, params: Px4Params | None = None, yaw_rad: float = 0.0) -> None:
        params = params or Px4Params(estimator_ready_s=0.0)
        self.px4 = Px4StandIn(Dynamics(DynamicsParams(), VehicleState(yaw_rad=yaw_rad)), params)
        self.t_s = 0.0
        self.k = 0

    def send(self, msg) -> list:
        return self.px4.handle(msg, self.t_s)

    def result(self, msg) -> int:
        replies = self.send(msg)
        acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
        assert all(a.command == msg.command for a in acks)
        if msg.command == 176:  # PX4: the receiver's ACCEPTED, then commander's verdict
            assert len(acks) == 2 and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
        else:
            assert len(acks) == 1
        return acks[-1].result

    def run(self, duration_s: float, stream: bool = False, until=None, **sp) -> list:
        """Advance in frames (optionally streaming a setpoint each frame); returns streams."""
        out = []
        end = self.t_s + duration_s
        while self.t_s < end - 1e-9:
            self.k += 1
            self.t_s = self.k * 0.05
            self.px4.advance_to(self.t_s)
            out += self.px4.due(self.t_s)
            if stream:
                self.send(setpoint(int(round(self.t_s * 1000)), **sp))
            if until is not None and until(self):
                break
        return out

    @property
    def z(self) -> float:
        return float(self.px4.dynamics.state.position_ned_m[2])

    def airborne(self, alt_m: float = 3.0) -> None:
        assert self.result(command(400, 1)) == mavlink.MAV_RESULT_ACCEPTED
        assert self.result(command(22, *[NAN] * 6, 488.0 + alt_m)) == mavlink.MAV_RESULT_ACCEPTED
        self.run(20, until=lambda f: f.px4.flight_mode is FlightMode.AUTO_LOITER)


def test_heartbeat_custom_mode_encodings() -> None:
    assert custom_mode(6, 0) == 0x00060000
    assert custom_mode(4, 6) == 0x06040000
    assert custom_mode(4, 3) == 0x03040000
    f = Flight()
    hb = f.px4.heartbeat()
    assert (hb.type, hb.autopilot) == (2, 12)
    assert hb.custom_mode == 0x03040000 and hb.base_mode == 1 and hb.system_status == 3
    f.airborne()
    f.run(0.1, stream=True)
    assert f.result(command(176, 1, 6)) == mavlink.MAV_RESULT_ACCEPTED
    hb = f.px4.heartbeat()
    assert hb.custom_mode == 0x00060000 and hb.base_mode == 1 | 128 and hb.system_status == 4
    f.result(command(21))
    assert f.px4.heartbeat().custom_mode == 0x06040000


@pytest.mark.parametrize("cmd", [400, 22, 21, 176, 511, 512, 520, 31000, 12345, 246])
def test_every_command_gets_one_ack_even_with_nan_params(cmd: int) -> None:
    f = Flight()
    replies = f.send(command(cmd))  # all params NaN
    acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
    assert len(acks) == (2 if cmd == 176 else 1)  # DO_SET_MODE: receiver's + commander's
    assert acks[0].command == cmd
    assert (acks[0].target_system, acks[0].target_component) == (1, 191)
    if cmd in (31000, 12345, 246):
        assert acks[0].result == mavlink.MAV_RESULT_UNSUPPORTED
    acks[0].pack(f.px4.mav)  # every reply is a packable message


def test_commands_for_other_systems_are_ignored() -> None:
    f = Flight()
    assert f.send(_rx(GCS.command_long_encode(7, 1, 400, 0, 1, *[NAN] * 6))) == []
    assert not f.px4.armed


def test_arm_rules_and_repeated_commands() -> None:
    f = Flight()
    assert f.result(command(400, 1)) == mavlink.MAV_RESULT_ACCEPTED
    # A retry (confirmation 1) after a lost ACK: already armed, ACCEPTED again.
    assert f.result(command(400, 1, confirmation=1)) == mavlink.MAV_RESULT_ACCEPTED
    assert f.px4.armed
    f.result(command(22, *[NAN] * 6, 491.0))
    f.run(20, until=lambda f: f.px4.flight_mode is FlightMode.AUTO_LOITER)
    # No disarm in the air: commander's TRANSITION_DENIED is TEMPORARILY_REJECTED.
    assert f.result(command(400, 0)) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert f.px4.armed
    assert f.result(command(400, 0, 21196)) == mavlink.MAV_RESULT_ACCEPTED  # forced
    assert not f.px4.armed
    f.run(2.0)
    assert f.px4.dynamics.state.on_ground  # it fell


def test_offboard_needs_a_fresh_setpoint_stream() -> None:
    f = Flight()
    f.airborne()
    assert f.result(command(176, 1, 6)) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    f.send(setpoint(int(f.t_s * 1000)))
    f.run(1.2)  # the only setpoint is now older than COM_OF_LOSS_T
    assert f.result(command(176, 1, 6)) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    f.run(0.3, stream=True)
    assert f.result(command(176, 1, 6)) == mavlink.MAV_RESULT_ACCEPTED
    assert f.px4.flight_mode is FlightMode.OFFBOARD
    assert f.result(command(176, 1, 6, confirmation=1)) == mavlink.MAV_RESULT_ACCEPTED
    # Custom mode flag missing: PX4 SIH answered ACCEPTED then TEMPORARILY_REJECTED.
    assert f.result(command(176, 0, 6)) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def test_yaw_rate_only_and_unsupported_frame_setpoints_do_not_count() -> None:
    f = Flight()
    f.airborne()
    f.run(0.5, stream=True, mask=YAWRATE_ONLY, yaw_rate=0.3)
    f.run(0.5, stream=True, frame=mavlink.MAV_FRAME_GLOBAL)
    assert f.result(command(176, 1, 6)) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert f.px4.counters["setpoints_dropped"] == 20
    assert f.px4.last_setpoint_time_boot_ms == int(round(f.t_s * 1000))  # still recorded


def test_offboard_follows_body_velocity_then_fails_over_to_rtl_and_back() -> None:
    f = Flight(yaw_rad=math.pi / 2)  # facing east
    f.airborne()
    f.run(0.2, stream=True)
    assert f.result(command(176, 1, 6)) == mavlink.MAV_RESULT_ACCEPTED
    f.run(3.0, stream=True, vx=1.0)
    v = f.px4.dynamics.state.velocity_ned_mps
    assert v[1] == pytest.approx(1.0, abs=0.05) and abs(v[0]) < 0.05  # forward = east
    assert f.px4.flight_mode is FlightMode.OFFBOARD
    f.run(0.95)
    assert f.px4.flight_mode is FlightMode.OFFBOARD
    f.run(0.2)
    # COM_OBL_RC_ACT 0 without RC: AUTO.RTL, climbing, system_status CRITICAL (PX4 SIH).
    assert f.px4.flight_mode is FlightMode.AUTO_RTL
    assert f.px4.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL
    z0 = f.z
    f.run(2.0)
    assert f.z < z0 - 2.0  # climbing toward RTL_RETURN_ALT
    f.run(0.1, stream=True)  # setpoints are back: PX4 returns to OFFBOARD by itself
    assert f.px4.flight_mode is FlightMode.OFFBOARD


def test_takeoff_climbs_to_the_amsl_target_then_loiters() -> None:
    f = Flight()
    assert f.result(command(22, *[NAN] * 6, 490.0)) == mavlink.MAV_RESULT_DENIED  # disarmed
    f.result(command(400, 1))
    assert f.result(command(22, *[NAN] * 6, 4.0)) == mavlink.MAV_RESULT_DENIED  # relative alt
    assert f.result(command(22, *[NAN] * 6, 492.0)) == mavlink.MAV_RESULT_ACCEPTED
    assert f.px4.flight_mode is FlightMode.AUTO_TAKEOFF
    f.run(1.0)
    assert f.px4.landed_state is LandedState.TAKEOFF
    assert f.px4.dynamics.state.velocity_ned_mps[2] == pytest.approx(-1.5, abs=0.2)
    f.run(20, until=lambda f: f.px4.flight_mode is not FlightMode.AUTO_TAKEOFF)
    assert f.px4.flight_mode is FlightMode.AUTO_LOITER
    assert f.z == pytest.approx(-4.0, abs=0.1)
    assert f.px4.landed_state is LandedState.IN_AIR
    f.run(3.0)
    assert f.z == pytest.approx(-4.0, abs=0.05)
    assert np.linalg.norm(f.px4.dynamics.state.position_ned_m[:2]) < 0.01


def test_default_takeoff_altitude_when_nan() -> None:
    f = Flight()
    f.result(command(400, 1))
    f.result(command(22))
    f.run(20, until=lambda f: f.px4.flight_mode is FlightMode.AUTO_LOITER)
    assert f.z == pytest.approx(-2.5, abs=0.1)


def test_land_descends_touches_down_and_disarms_two_seconds_later() -> None:
    f = Flight()
    f.airborne(3.0)
    xy = f.px4.dynamics.state.position_ned_m[:2].copy()
    assert f.result(command(21)) == mavlink.MAV_RESULT_ACCEPTED
    assert f.px4.flight_mode is FlightMode.AUTO_LAND
    f.run(1.5)
    assert f.px4.landed_state is LandedState.LANDING
    assert f.px4.dynamics.state.velocity_ned_mps[2] == pytest.approx(0.7, abs=0.05)
    f.run(10, until=lambda f: f.px4.dynamics.state.on_ground)
    touchdown_s = f.t_s
    assert f.px4.landed_state is LandedState.ON_GROUND
    assert np.linalg.norm(f.px4.dynamics.state.position_ned_m[:2] - xy) < 0.05
    f.run(1.8)
    assert f.px4.armed
    f.run(5, until=lambda f: not f.px4.armed)
    assert not f.px4.armed
    assert f.t_s - touchdown_s == pytest.approx(2.0, abs=0.11)
    hb = f.px4.heartbeat()
    assert hb.base_mode & 128 == 0 and hb.system_status == 3


def test_streams_rates_stamps_and_contents() -> None:
    f = Flight()
    first = f.px4.due(0.0)
    assert {m.get_type() for m in first} >= {"HEARTBEAT", "HOME_POSITION", "SYS_STATUS",
                                            "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED"}
    out = first + f.run(4.0)
    count = {t: sum(m.get_type() == t for m in out) for t in
             ("HEARTBEAT", "HOME_POSITION", "SYS_STATUS", "EXTENDED_SYS_STATE",
              "LOCAL_POSITION_NED", "ATTITUDE")}
    assert count["HEARTBEAT"] == 5 and count["HOME_POSITION"] == 3
    assert count["SYS_STATUS"] == 21 and count["EXTENDED_SYS_STATE"] == 21
    assert count["LOCAL_POSITION_NED"] == 81  # limited to the 20 Hz frame rate
    for m in out:
        m.pack(f.px4.mav)
    lp = [m for m in out if m.get_type() == "LOCAL_POSITION_NED"]
    assert [m.time_boot_ms for m in lp] == [50 * i for i in range(81)]
    sys_status = next(m for m in out if m.get_type() == "SYS_STATUS")
    gps = mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert sys_status.onboard_control_sensors_present & gps
    assert sys_status.onboard_control_sensors_health & gps
    home = next(m for m in out if m.get_type() == "HOME_POSITION")
    assert home.altitude == 488000
    ext = next(m for m in out if m.get_type() == "EXTENDED_SYS_STATE")
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_a_frame_instant_pose_outside_the_stream() -> None:
    """Lockstep's pose at each frame: sent unless the stream sent one at that very instant."""
    f = Flight()
    lp = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    streams = LinkStreams(ONBOARD_RATES_HZ)

    def poses(msgs: list) -> list[int]:
        return [m.time_boot_ms for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]

    assert poses(streams.due(0.0, f.px4.build, [])) == [0]
    assert streams.sample(lp, 0.0, f.px4.build) == []  # the stream's is that instant's
    assert poses(streams.sample(lp, 0.0, f.px4.build, again=True)) == [0]
    assert poses(streams.due(0.04, f.px4.build, [])) == [40]  # the one due at 33.3 ms
    assert poses(streams.sample(lp, 0.05, f.px4.build)) == [50]  # 30 Hz: none at 50 ms
    # The stream keeps its own phase (every 1/30 s from 0): due at 66.7 ms, not 83.3 ms.
    assert poses(streams.due(0.06, f.px4.build, [])) == []
    assert poses(streams.due(0.067, f.px4.build, [])) == [67]


def test_request_message_and_interval() -> None:
    f = Flight()
    f.run(0.5)
    replies = f.send(command(512, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED))
    assert [r.get_type() for r in replies] == ["COMMAND_ACK", "LOCAL_POSITION_NED"]
    assert replies[1].time_boot_ms == 500
    assert f.result(command(511, mavlink.MAVLINK_MSG_ID_SYS_STATUS, -1)) == 0
    assert not any(m.get_type() == "SYS_STATUS" for m in f.run(1.0))
    assert f.result(command(512, 99999)) == mavlink.MAV_RESULT_DENIED


def test_intrinsics_default_matches_gazebo_camera() -> None:
    k = make_intrinsics()
    assert k.fx_px == pytest.approx(320 / math.tan(1.0))


def landing_target(x: float, y: float, z: float, frame: int = mavlink.MAV_FRAME_LOCAL_NED,
                   valid: int = 1):
    return _rx(GCS.landing_target_encode(0, 0, frame, 0.0, 0.0, 0.0, 0.0, 0.0, x, y, z,
                                         [1.0, 0.0, 0.0, 0.0], 0, valid))


def test_precision_land_on_landing_target() -> None:
    f = Flight()
    f.airborne(4.0)
    pad = (1.2, -0.7, 0.0)  # on the ground (z = 0), not under the vehicle
    f.send(landing_target(*pad))
    assert f.result(command(23)) == mavlink.MAV_RESULT_ACCEPTED  # PX4's NAV_PRECLAND
    assert f.px4.flight_mode is FlightMode.AUTO_PRECLAND
    assert f.px4.landed_state is LandedState.LANDING
    states = set()

    def feed(fl: Flight) -> bool:
        fl.send(landing_target(*pad))  # 20 Hz, every frame
        states.add(fl.px4.precland.state)
        return not fl.px4.armed

    f.run(60, until=feed)
    assert not f.px4.armed and f.px4.dynamics.state.on_ground
    xy = f.px4.dynamics.state.position_ned_m[:2]
    assert np.hypot(xy[0] - pad[0], xy[1] - pad[1]) < 0.2  # PLD_HACC_RAD
    assert {"horizontal_approach", "descend_above_target", "final_approach"} <= states


def test_precision_land_searches_then_falls_back_without_a_target() -> None:
    f = Flight(Px4Params(estimator_ready_s=0.0, pld_srch_alt_m=6.0, pld_srch_tout_s=3.0,
                         pld_max_srch=1))
    f.airborne(3.0)
    # A target in a frame PX4 does not take is refused with a STATUSTEXT and never used.
    f.send(landing_target(0.0, 0.0, 0.0, frame=mavlink.MAV_FRAME_BODY_FRD))
    text = f.px4.texts[-1].text
    assert "coordinate frame not supported" in (text.decode() if isinstance(text, bytes)
                                                 else text)
    assert f.result(command(176, 1, 4, 9)) == mavlink.MAV_RESULT_ACCEPTED  # DO_SET_MODE 4/9
    f.run(1.5)
    assert f.px4.precland.state == "search" and f.z < -4.0  # climbing to PLD_SRCH_ALT
    f.run(60, until=lambda fl: not fl.px4.armed)
    assert f.px4.precland.state == "fallback" and not f.px4.armed  # landed where it was


def test_hil_state_quaternion_gives_the_whole_attitude() -> None:
    """The camera-only sim renders PX4's roll and pitch too (a body-fixed camera tilts)."""
    from services.sim.px4_sih_pose import HilStatePose

    roll, pitch, yaw = 0.1, -0.05, 1.0
    # ZYX Euler -> quaternion [w, x, y, z], by hand.
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
    msg = mavlink.MAVLink_hil_state_quaternion_message(
        1_000_000, q, 0, 0, 0, 473_977_420, 85_455_940, 488_000, 10, -20, 5, 0, 0, 0, 0, 0)
    pose = HilStatePose().update(msg)
    assert (pose.roll_rad, pose.pitch_rad, pose.yaw_rad) == pytest.approx((roll, pitch, yaw),
                                                                           abs=1e-9)
    assert pose.velocity_ned_mps == pytest.approx([0.1, -0.2, 0.05])
