"""PX4 protocol core: modes, setpoint fields, command retries, the stream policy, the filter."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from schemas import FlightMode, Header, LandedState, Setpoint, SetpointMode  # noqa: E402
from services.gateway import px4_protocol as px4  # noqa: E402
from services.gateway.autopilot import AutopilotView  # noqa: E402
from services.gateway.px4_protocol import CommandResult, CommandSender  # noqa: E402
from services.gateway.statustext import StatusTexts  # noqa: E402
from services.gateway.stream import SetpointStream  # noqa: E402

R = CommandResult


def sp(stamp_ns: int, mode: SetpointMode = SetpointMode.TRACK, vx: float = 0.5) -> Setpoint:
    return Setpoint(header=Header(vehicle="t", stamp_ns=stamp_ns), mode=mode, vx_body_mps=vx,
                    vy_body_mps=-0.25, vz_body_mps=0.1, yaw_rate_radps=0.2)


def test_custom_mode_decode_and_encode() -> None:
    assert px4.decode_custom_mode(0x00060000) is FlightMode.OFFBOARD
    assert px4.decode_custom_mode(0x06040000) is FlightMode.AUTO_LAND
    assert px4.decode_custom_mode(0x03040000) is FlightMode.AUTO_LOITER
    assert px4.decode_custom_mode(0x02040000) is FlightMode.AUTO_TAKEOFF
    assert px4.decode_custom_mode(0x00030000) is FlightMode.POSCTL
    assert px4.decode_custom_mode(0x00630000) is FlightMode.UNKNOWN
    assert px4.encode_custom_mode(4, 6) == 0x06040000
    assert px4.encode_custom_mode(px4.Px4MainMode.OFFBOARD) == 0x00060000
    assert px4.decode_landed_state(1) is LandedState.ON_GROUND
    assert px4.decode_landed_state(99) is LandedState.UNDEFINED
    assert px4.is_armed(128 | 1) and not px4.is_armed(1)


def test_setpoint_target_fields_mask_frame_and_time_boot_ms() -> None:
    t = px4.setpoint_target(sp(12_345_678_901))
    assert t.type_mask == 0x05C7 == 1479 and t.coordinate_frame == 8
    assert (t.vx, t.vy, t.vz, t.yaw_rate) == (0.5, -0.25, 0.1, 0.2)
    assert t.time_boot_ms == 12_345
    # wrap at 2**32 ms (49.7 days of stamps)
    assert px4.time_boot_ms((2**32 + 5) * 1_000_000 + 999_999) == 5
    hold = px4.setpoint_target(sp(7_000_000, SetpointMode.HOLD))
    land = px4.setpoint_target(sp(7_000_000, SetpointMode.LAND))
    for z in (hold, land, px4.hold_target(7)):
        assert (z.vx, z.vy, z.vz, z.yaw_rate, z.time_boot_ms) == (0, 0, 0, 0, 7)
        assert z.type_mask == 0x05C7


def test_command_params() -> None:
    assert px4.arm_params()[0] == 1.0 and px4.arm_params(False)[0] == 0.0
    p = px4.takeoff_params(492.5)
    assert p[6] == 492.5 and all(math.isnan(p[i]) for i in (0, 3, 4, 5))
    assert px4.offboard_params()[:2] == (1.0, 6.0)
    assert all(math.isnan(v) for v in px4.land_params())


def test_command_sender_retries_with_confirmation_then_times_out() -> None:
    s = CommandSender(ack_timeout_s=1.0, max_tries=3)
    s.send(400, px4.arm_params(), now_s=0.0)
    first = s.due(0.0)
    assert [(c.command, c.confirmation) for c in first] == [(400, 0)]
    assert s.due(0.5) == []
    assert [c.confirmation for c in s.due(1.0)] == [1]
    assert [c.confirmation for c in s.due(2.1)] == [2]
    assert s.due(2.5) == [] and s.take_finished() == []
    assert s.due(3.2) == []
    (out,) = s.take_finished()
    assert out.result is R.TIMED_OUT and out.tries == 3 and not out.result.ok
    assert (s.sent, s.retried) == (3, 2) and not s.pending(400)


@pytest.mark.parametrize("result", [R.ACCEPTED, R.DENIED, R.FAILED, R.UNSUPPORTED])
def test_command_sender_final_acks(result: CommandResult) -> None:
    s = CommandSender()
    s.send(22, px4.takeoff_params(10.0), 0.0)
    s.due(0.0)
    assert s.on_ack(22, int(result), 0.1) is not None
    (out,) = s.take_finished()
    assert out.result is result and out.tries == 1 and out.result.ok == (result is R.ACCEPTED)
    assert s.due(5.0) == []  # no more retries
    assert s.on_ack(22, 0, 5.1) is None  # late duplicate ignored


def test_command_sender_in_progress_and_temporarily_rejected() -> None:
    s = CommandSender(ack_timeout_s=1.0, max_tries=3)
    s.send(22, px4.takeoff_params(10.0), 0.0)
    s.due(0.0)
    assert s.on_ack(22, int(R.IN_PROGRESS), 0.2) is None
    assert s.due(1.5) == []  # no resend while in progress
    s.on_ack(22, int(R.ACCEPTED), 1.8)
    assert s.take_finished()[0].result is R.ACCEPTED
    s.send(400, px4.arm_params(), 0.0)
    s.due(0.0)
    s.on_ack(400, int(R.TEMPORARILY_REJECTED), 0.1)
    assert [c.confirmation for c in s.due(1.0)] == [1]  # retried
    s.on_ack(400, int(R.TEMPORARILY_REJECTED), 1.1)
    s.due(2.0)
    s.on_ack(400, int(R.TEMPORARILY_REJECTED), 2.1)
    s.due(3.0)
    assert s.take_finished()[0].result is R.TEMPORARILY_REJECTED


def test_stream_repeats_fresh_and_holds_stale_with_old_time_boot_ms() -> None:
    st = SetpointStream(rate_hz=20.0, timeout_s=0.5)
    first = st.due(0.0, clock_now_ns=0)
    assert first is not None and first.hold and first.target.time_boot_ms == 0
    assert st.due(0.01, 0) is None
    target = st.on_setpoint(sp(1_000_000_000), now_s=0.02)
    assert target.time_boot_ms == 1000 and target.vx == 0.5
    assert st.due(0.05, 1_100_000_000) is None  # period restarted by the forward
    rep = st.due(0.07, 1_100_000_000)
    assert rep is not None and not rep.hold and rep.target == target
    stale = st.due(0.2, 1_600_000_000)  # 0.6 s after the stamp by the bus clock
    assert stale is not None and stale.hold
    assert stale.target.time_boot_ms == 1000 and stale.target.vx == 0.0


def test_autopilot_view_filters_components() -> None:
    v = AutopilotView()

    def from_(msg, system: int, component: int):
        msg._header = mav.MAVLink_header(msg.id, srcSystem=system, srcComponent=component)
        return msg

    hb = mav.MAVLink_heartbeat_message(2, 12, 129, 0x00060000, 4, 3)
    assert v.accept(from_(hb, 1, 1)) == "HEARTBEAT"
    assert v.flight_mode is FlightMode.OFFBOARD and v.armed
    camera = mav.MAVLink_heartbeat_message(30, 8, 0, 0, 4, 3)
    assert v.accept(from_(camera, 1, 100)) is None  # another component
    gcs_px4 = mav.MAVLink_heartbeat_message(6, 12, 0, 0, 4, 3)
    assert v.accept(from_(gcs_px4, 255, 1)) is None  # another system
    not_px4 = mav.MAVLink_heartbeat_message(2, 3, 0, 0x00040000, 4, 3)
    assert v.accept(from_(not_px4, 1, 1)) is None and v.flight_mode is FlightMode.OFFBOARD
    pos = mav.MAVLink_local_position_ned_message(1234, 1.0, 2.0, -3.5, 0.1, 0.2, 0.3)
    assert v.accept(from_(pos, 1, 1)) == "LOCAL_POSITION_NED" and v.height_m == 3.5
    ack_other = mav.MAVLink_command_ack_message(400, 0, 0, 0, 1, 190)
    assert v.accept(from_(ack_other, 1, 1)) is None
    ack = mav.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191)
    assert v.accept(from_(ack, 1, 1)) == "COMMAND_ACK"


def test_do_set_mode_is_judged_by_px4s_last_ack() -> None:
    # PX4: the MAVLink receiver's ACCEPTED first, then commander's verdict (PX4 SIH, PX4-SITL.md).
    s = CommandSender(ack_timeout_s=1.0, max_tries=3)
    s.send(176, px4.offboard_params(), 0.0)
    s.due(0.0)
    assert s.on_ack(176, int(R.ACCEPTED), 0.01) is None  # provisional
    assert s.on_ack(176, int(R.TEMPORARILY_REJECTED), 0.02) is None  # the verdict: retry
    assert [c.confirmation for c in s.due(1.0)] == [1]
    s.on_ack(176, int(R.ACCEPTED), 1.01)
    out = s.on_ack(176, int(R.ACCEPTED), 1.02)
    assert out is not None and out.result is R.ACCEPTED and out.tries == 2
    # A lone ACCEPTED (a vehicle that answers once) counts after ack_timeout_s.
    s.send(176, px4.offboard_params(), 5.0)
    s.due(5.0)
    s.on_ack(176, int(R.ACCEPTED), 5.1)
    assert s.due(5.9) == [] and s.take_finished()[-1].command == 176  # the earlier one
    s.due(6.2)
    (late,) = s.take_finished()
    assert late.result is R.ACCEPTED and late.tries == 1
    # Arming answers once: ACCEPTED is final at once.
    s.send(400, px4.arm_params(), 7.0)
    s.due(7.0)
    assert s.on_ack(400, int(R.ACCEPTED), 7.1).result is R.ACCEPTED


def test_arming_refusals_are_retried_for_the_whole_window() -> None:
    s = CommandSender(ack_timeout_s=1.0, max_tries=3)
    s.send(400, px4.arm_params(), 0.0, retry_window_s=10.0)
    t = 0.0
    while t < 9.5:
        assert len(s.due(t)) == 1, t
        s.on_ack(400, int(R.TEMPORARILY_REJECTED), t + 0.01)
        t += 1.0
    assert s.pending(400) and s.take_finished() == []  # 10 tries, more than max_tries
    s.due(10.0)
    (out,) = s.take_finished()
    assert out.result is R.TEMPORARILY_REJECTED and out.tries == 10 and out.queued_s == 0.0
    # A missing ACK is still bounded by max_tries.
    s.send(400, px4.arm_params(), 20.0, retry_window_s=10.0)
    for k in range(4):
        s.due(20.0 + k)
    assert s.take_finished()[0].result is R.TIMED_OUT


def test_stream_never_forwards_a_setpoint_older_than_its_watchdog() -> None:
    st = SetpointStream(rate_hz=20.0, timeout_s=0.5)
    target, fresh = st.accept(sp(1_000_000_000), now_s=0.0, clock_now_ns=1_400_000_000)
    assert fresh and target.vx == 0.5
    target, fresh = st.accept(sp(1_000_000_000), now_s=0.1, clock_now_ns=1_600_000_000)
    assert not fresh and (target.vx, target.vy, target.yaw_rate) == (0.0, 0.0, 0.0)
    assert target.time_boot_ms == 1000  # still answers its frame
    assert st.due(0.2, 1_600_000_000).hold


def test_statustext_chunks_and_refusal_reason() -> None:
    texts = StatusTexts()
    assert texts.add(6, b"Ready for takeoff!\x00\x00", 1.0) is not None
    long_text = "Preflight Fail: " + "x" * 40 + " heading estimate not stable"
    first, rest = long_text[:50], long_text[50:]
    assert texts.add(2, first, 2.0, text_id=7, chunk_seq=0) is None
    done = texts.add(2, rest, 2.01, text_id=7, chunk_seq=1)
    assert done is not None and done.text == long_text
    assert texts.reason_since(1.5) == long_text
    assert texts.reason_since(2.5) is None
    assert texts.add(2, "lost", 3.0, text_id=8, chunk_seq=1) is None  # chunk 0 missing
    assert texts.reason_since(0.0) == long_text  # info texts never count as reasons


@pytest.mark.parametrize("yaw_rad,roll_rad,pitch_rad,axes", [
    (0.0, 0.0, 0.0, ("right", "back")), (1.1, 0.0, 0.0, ("right", "back")),
    (-2.4, 0.0, 0.0, ("forward", "right")), (0.7, 0.09, -0.12, ("right", "back")),
    (-1.9, -0.15, 0.06, ("forward", "right"))])
@pytest.mark.parametrize("lever_arm", [(0.0, 0.0, 0.0), (0.05, -0.03, 0.08)])
def test_landing_target_inverts_the_sim_cameras_projection(yaw_rad: float, roll_rad: float,
                                                            pitch_rad: float, axes, lever_arm
                                                            ) -> None:
    import numpy as np

    from services.controller.tilt import Intrinsics
    from services.gateway.landing_target import landing_target, pad_in_local_ned
    from services.sim.camera_model import Mounting, camera_pose, make_intrinsics, project

    vehicle = np.array([2.0, -1.0, -3.5])
    pad = np.array([[2.6, -1.4, 0.0]])  # on the ground (z = 0), 3.5 m below the camera
    # The sim's renderer geometry is the truth: where the pad appears in its image, seen by a
    # camera on the body, tilted with it, and with the principal point off the centre.
    k = make_intrinsics(640, 480, 2.0).model_copy(update={"cx_px": 331.5, "cy_px": 236.25})
    mounting = Mounting(*axes, lever_arm_frd_m=lever_arm)
    px = project(pad, vehicle, yaw_rad, mounting, k, roll_rad, pitch_rad)[0]
    got = pad_in_local_ned((float(px[0]), float(px[1])),
                           Intrinsics(k.fx_px, k.fy_px, k.cx_px, k.cy_px), axes, 3.5,
                           tuple(vehicle), yaw_rad, roll_rad, pitch_rad, lever_arm)
    assert got[:3] == pytest.approx(tuple(pad[0]), abs=1e-6)
    t = landing_target(12_345_000, got)
    assert (t.frame, t.position_valid, t.time_usec) == (1, 1, 12_345_000)  # PX4: LOCAL_NED only
    _, camera = camera_pose(vehicle, yaw_rad, mounting, roll_rad, pitch_rad)
    assert t.distance == pytest.approx(float(np.linalg.norm(pad[0] - camera)), rel=1e-6)


@pytest.mark.parametrize("lead_s", [0.0, 1 / 0.95])
def test_landing_target_lead_cancels_the_autopilots_velocity_estimate_error(lead_s: float
                                                                             ) -> None:
    """A position loop flying its *estimated* velocity settles ``c / K`` off; the lead removes it.

    The autopilot is a hand model of PX4's: ``v_sp = K (target - p_est)`` with K = MPC_XY_P
    (0.95), which its velocity loop reaches in the estimate, while the estimate runs ``c`` fast:
    the vehicle truly moves at ``v_sp - c``. The pad is seen exactly (its true offset, added to
    the estimated position, as the gateway does). Without the lead the vehicle comes to rest
    ``c / K`` from the pad, that loop's steady state (0.235 m for c = (0.2, -0.1) m/s); with
    ``lead_s = 1 / K`` on it.
    """
    from services.controller.velocity_observer import VelocityObserver
    from services.gateway.landing_target import PadFix, TargetLead

    gain, c = 0.95, (0.2, -0.1)  # MPC_XY_P; the estimate's velocity error (north, east) [m/s]
    lead = TargetLead(lead_s, VelocityObserver(tau_s=0.2, max_mps=0.3))
    pad, true_pos, est_pos, v_est = (0.5, -0.3), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)
    dt_s = 1 / 30  # one tracked frame
    for k in range(30 * 40):
        fix = PadFix(est_pos[0] + pad[0] - true_pos[0], est_pos[1] + pad[1] - true_pos[1], 0.0,
                     0.0, 0.0, 3.0)
        fix = lead.lead(round(k * dt_s * 1e9), fix, est_pos, v_est)
        v_est = (gain * (fix.north_m - est_pos[0]), gain * (fix.east_m - est_pos[1]))
        est_pos = (est_pos[0] + v_est[0] * dt_s, est_pos[1] + v_est[1] * dt_s)
        true_pos = (true_pos[0] + (v_est[0] - c[0]) * dt_s, true_pos[1] + (v_est[1] - c[1]) * dt_s)
    error_m = math.hypot(true_pos[0] - pad[0], true_pos[1] - pad[1])
    if lead_s:
        assert error_m < 0.005
        assert (lead.observer.north_mps, lead.observer.east_mps) == pytest.approx(c, abs=1e-3)
    else:
        assert error_m == pytest.approx(math.hypot(*c) / gain, rel=0.01)
