"""The input guard's rules, one by one, and the verdict and exit wording of ``padland up``."""

from __future__ import annotations

import signal

from schemas import FlightMode, GroundTruth, Header
from services.launcher.summary import describe_exit, summarise
from services.runtime.guard import (
    FOREIGN_SESSION,
    REPLAY,
    SEQ_JUMP,
    TIME_JUMP,
    WRONG_VEHICLE,
    ClockGuard,
    InputGuard,
    reject_counter,
)

KEY = "padland/uav1/controller/setpoint"
S = 1_000_000_000  # [ns] one second


def _h(seq: int, session_id: int = 1, stamp_ns: int = 100 * S, vehicle: str = "uav1") -> Header:
    return Header(vehicle=vehicle, session_id=session_id, seq=seq, stamp_ns=stamp_ns)


def test_sequence_session_vehicle_and_time_rules() -> None:
    g = InputGuard("uav1", max_time_jump_s=5.0, session_takeover_s=2.0, max_seq_gap=1000)
    now = 100 * S
    assert g.check(KEY, _h(10), now, 0.0) is None  # first heard: pinned
    assert g.check(KEY, _h(11), now, 0.1) is None
    assert g.check(KEY, _h(11), now, 0.2) == REPLAY  # the same message again
    assert g.check(KEY, _h(5), now, 0.2) == REPLAY  # an older one
    assert g.check(KEY, _h(12, session_id=2), now, 0.3) == FOREIGN_SESSION
    assert g.check(KEY, _h(12, vehicle="uav2"), now, 0.3) == WRONG_VEHICLE
    assert g.check(KEY, _h(12, stamp_ns=2**62), now, 0.3) == TIME_JUMP
    assert g.check(KEY, _h(12, stamp_ns=now - 6 * S), now, 0.3) == TIME_JUMP
    assert g.check(KEY, _h(12, stamp_ns=now - 4 * S), now, 0.3) is None  # within 5 s
    assert g.check(KEY, _h(12 + 1001), now, 0.4) == SEQ_JUMP
    # Rejected messages changed nothing: the next in sequence is accepted.
    assert g.check(KEY, _h(13), now, 0.5) is None
    # Another key has its own publisher.
    assert g.check("padland/uav1/gateway/telemetry", _h(0, session_id=7), now, 0.5) is None
    # After 2 s of silence of the pinned session a restarted publisher takes over...
    assert g.check(KEY, _h(0, session_id=3), now, 2.4) == FOREIGN_SESSION
    assert g.check(KEY, _h(0, session_id=3), now, 2.6) is None
    # ...and the old session is then the foreign one.
    assert g.check(KEY, _h(14, session_id=1), now, 2.7) == FOREIGN_SESSION
    assert g.check(KEY, _h(1, session_id=3), None, 2.8) is None  # no clock: no time check


def test_sim_clock_moves_forward_by_bounded_steps_and_resyncs() -> None:
    c = ClockGuard(max_step_s=5.0, resync_s=2.0)
    assert not c.ticked  # it reads 0, which is no sim time yet
    assert c.check(0, 0.0) is None and c.now_ns == 0 and c.ticked
    assert c.check(50_000_000, 0.05) is None
    assert c.check(2**62, 0.06) == TIME_JUMP and c.now_ns == 50_000_000  # not frozen
    assert c.check(50_000_000, 0.07) == REPLAY
    assert c.check(100_000_000, 0.1) is None and c.now_ns == 100_000_000
    # The sim restarts from 0: after 2 s without an accepted tick the clock follows it.
    assert c.check(0, 1.0) == REPLAY
    assert c.check(0, 2.2) is None and c.now_ns == 0


def test_reject_counter_names_key_and_reason() -> None:
    assert reject_counter("padland/uav1/sim/clock", TIME_JUMP) == "rejected:sim/clock:time_jump"


def test_exit_codes_are_spelled_out() -> None:
    assert describe_exit(-signal.SIGKILL) == "killed by SIGKILL"
    assert describe_exit(-signal.SIGSEGV) == "killed by SIGSEGV"
    assert describe_exit(2) == "exited with code 2"
    assert describe_exit(128 + signal.SIGTERM) == "exited with code 143 (SIGTERM)"
    assert describe_exit(None) == "still running"


def _truth(t_s: float, height_m: float, north_m: float, on_ground: bool) -> GroundTruth:
    return GroundTruth(
        header=Header(vehicle="uav1", stamp_ns=int(t_s * S)),
        vehicle_position_ned_m=(north_m, 0.0, -height_m), vehicle_velocity_ned_mps=(0, 0, 0),
        vehicle_yaw_rad=0.0, height_agl_m=height_m, on_ground=on_ground, armed=True,
        flight_mode=FlightMode.OFFBOARD, pad_position_ned_m=(0.0, 0.0, 0.0), pad_yaw_rad=0.0,
        pad_size_m=1.0, pad_in_view=True)


def test_verdict_needs_the_touchdown_on_the_pad() -> None:
    def verdict(north_m: float, **kw: object) -> tuple[bool, bool]:
        truth = [_truth(0, 0.0, 0.0, True), _truth(1, 3.0, 0.0, False),
                 _truth(2, 0.0, north_m, True)]
        s = summarise(truth, [], landed_phase=True, seed=1, wall_time_s=1.0, outcome="landed",
                      **kw)  # type: ignore[arg-type]
        return s.landed, s.landed_on_pad

    assert verdict(0.4) == (True, True)  # within the 1 m pad's half side
    assert verdict(0.6) == (True, False)  # came down, off the pad
    assert verdict(0.6, pad_radius_m=1.0) == (True, True)
    assert verdict(21.6) == (True, False)  # the stranger-commanded landing


def test_the_touchdown_instant_is_the_first_ground_contact_after_flight() -> None:
    # On the ground at 0 s, flying at 1-2 s, down at 2.5 s, still down at 3 s (the run's end).
    truth = [_truth(0, 0.0, 0.0, True), _truth(1, 3.0, 0.0, False), _truth(2, 1.0, 0.0, False),
             _truth(2.5, 0.0, 0.1, True), _truth(3, 0.0, 0.1, True)]
    s = summarise(truth, [], landed_phase=True, seed=1, wall_time_s=1.0, outcome="landed")
    assert s.touchdown_sim_time_s == 2.5 and s.sim_time_s == 3.0 and s.frames == 5
    flying = summarise(truth[:3], [], landed_phase=False, seed=1, wall_time_s=1.0,
                       outcome="timeout")
    assert flying.touchdown_sim_time_s is None
