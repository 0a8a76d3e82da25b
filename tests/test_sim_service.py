"""The sim as a process over Zenoh: frames, truth, lockstep on MAVLink, bad input, bad pad."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time

import pytest

from schemas import Clock, Frame, GroundTruth, ServiceStatus, keys
from tests.conftest import REPO, free_port

NAN = math.nan
PERIOD_MS = 50
WAIT_S = 30.0


@pytest.fixture
def client(monkeypatch):
    """A gateway-like MAVLink endpoint listening where the sim sends (udpin on a free port)."""
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil

    port = free_port(socket.SOCK_DGRAM)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1,
                                      source_component=191, dialect="common")
    conn.sim_connection = f"udpout:127.0.0.1:{port}"
    try:
        yield conn
    finally:
        conn.close()


def start_sim(services, client, overrides: dict | None = None, **env: str):
    """The ideal scenario (exact stamps, no drops) at 320x240 with ``overrides``."""
    overrides = {"camera.width_px": 320, "camera.height_px": 240, **(overrides or {})}
    return services("sim", PADLAND_SIM_MAVLINK_CONNECTION=client.sim_connection,
                    PADLAND_SIM_SCENARIO="ideal",
                    PADLAND_SIM_SCENARIO_OVERRIDES=json.dumps(overrides),
                    PADLAND_SIM_LOCKSTEP_TIMEOUT_S="60", **env)


def recv(client, predicate, timeout_s: float = WAIT_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = client.recv_match(blocking=True, timeout=0.05)
        if msg is not None and predicate(msg):
            return msg
    pytest.fail("timed out waiting for a MAVLink message from the sim")


def sim_time_ms(client) -> int:
    """Ask the sim for LOCAL_POSITION_NED now (REQUEST_MESSAGE) and return its time_boot_ms."""
    client.mav.command_long_send(1, 1, 512, 0, 32, *[NAN] * 6)
    recv(client, lambda m: m.get_type() == "COMMAND_ACK" and m.command == 512)
    return recv(client, lambda m: m.get_type() == "LOCAL_POSITION_NED").time_boot_ms


def send_setpoint(client, time_boot_ms: int) -> None:
    client.mav.set_position_target_local_ned_send(
        time_boot_ms % 2**32, 1, 1, 8, 0x05C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def test_frames_and_ground_truth_share_stamps(services, recorders, client) -> None:
    frames = recorders.record(keys.FRAME, Frame)
    truths = recorders.record(keys.GROUND_TRUTH, GroundTruth)
    clocks = recorders.record(keys.SIM_CLOCK, Clock)
    start_sim(services, client, {"start.pad_yaw_rad": 0.3, "start.vehicle_yaw_rad": 0.0})
    period_ns = PERIOD_MS * 1_000_000

    def four_in_a_row_with_truths(_: list) -> tuple[list[Frame], dict] | None:
        # Real time: a publisher may drop a message on a full queue (a loaded machine), so the
        # frames checked are the first 4 of consecutive stamps whose truths all came too.
        by_frame = {f.header.stamp_ns: f for f in list(frames.messages)}
        by_truth = {t.header.stamp_ns: t for t in list(truths.messages)}
        for first in sorted(by_frame):
            run = [first + i * period_ns for i in range(4)]
            if all(s in by_frame and s in by_truth for s in run):
                return [by_frame[s] for s in run], by_truth
        return None

    got, by_stamp = truths.wait_for(four_in_a_row_with_truths)
    stamps = [f.header.stamp_ns for f in got]
    assert all(f.header.stamp_ns % period_ns == 0 for f in got)  # whole sim periods
    assert all((f.width_px, f.height_px) == (320, 240) and f.image().shape == (240, 320, 3)
               for f in got)
    assert all(f.header.source_wall_ns > 0 for f in got)
    truth = by_stamp[stamps[0]]
    assert truth.on_ground and not truth.armed and truth.height_agl_m == 0.0
    assert truth.pad_corners_px is not None  # (out of view from 5 cm, but in front)
    assert truth.header.source_wall_ns == got[0].header.source_wall_ns
    assert truth.pad_theta_rad == pytest.approx(0.3, abs=1e-6)
    clocks.wait_for(lambda m: set(stamps) & {c.header.stamp_ns for c in m})  # may drop too


def test_lockstep_advances_one_period_per_answered_frame(services, recorders, client) -> None:
    frames = recorders.record(keys.FRAME, Frame)
    status = recorders.record(keys.status_key(recorders.vehicle, "sim"), ServiceStatus)
    start_sim(services, client)
    recv(client, lambda m: m.get_type() == "HEARTBEAT" and m.autopilot == 12
         and m.get_srcComponent() == 1)

    # Garbage on the sim's MAVLink port: dropped, counted, and the sim keeps answering.
    sim_addr = next(iter(client.clients))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        for _ in range(5):
            raw.sendto(os.urandom(80), sim_addr)
        raw.sendto(b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00garbage", sim_addr)
    sim_time_ms(client)

    # A setpoint alone (any client's) does not engage lockstep: the sim stays in real time.
    send_setpoint(client, 2**32 - 1)
    t0 = sim_time_ms(client)
    recv(client, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
    recv(client, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
    assert sim_time_ms(client) > t0 + 500  # two heartbeats later, time went on by itself
    # The gateway's handshake, answered in kind; its next setpoint engages lockstep.
    client.mav.named_value_int_send(0, b"PADLAND_LS", 1)
    recv(client, lambda m: m.get_type() == "NAMED_VALUE_INT" and m.name == "PADLAND_LS"
         and m.value == 1)
    send_setpoint(client, 2**32 - 1)  # it answers no frame
    waiting = status.wait_for(lambda m: next((s.detail["lockstep_waiting_ms"] for s in m
                                             if s.detail.get("lockstep_waiting_ms", -1) >= 0),
                                            None))
    for _ in range(4):
        assert sim_time_ms(client) == waiting
        send_setpoint(client, waiting - PERIOD_MS)  # an older frame's setpoint: no advance
        assert sim_time_ms(client) == waiting
        send_setpoint(client, waiting)  # the answer to the current frame: one period on
        nxt = waiting + PERIOD_MS
        frames.wait_for(lambda m, nxt=nxt: any(f.header.stamp_ns == nxt * 1_000_000 for f in m))
        assert sim_time_ms(client) == nxt
        waiting = nxt
    stamps = sorted({f.header.stamp_ns for f in frames.messages})
    assert stamps[-1] == waiting * 1_000_000  # nothing beyond the unanswered frame
    assert all(b - a == PERIOD_MS * 1_000_000 for a, b in zip(stamps, stamps[1:], strict=False))
    # 1 foreign + 1 engaging + 4 x 2 in lockstep (counted when the waiting frame ends).
    last = status.wait_for(lambda m: m[-1] if m[-1].detail["setpoints_valid"] >= 9 else None)
    assert last.detail["lockstep_timeouts"] == 0
    assert last.detail["lockstep_engaged"] == 1
    assert last.detail["mavlink_bad"] >= 1


def test_lockstep_renders_ahead_yet_publishes_each_frame_after_its_answer(
        services, recorders, client) -> None:
    """With a control latency of at least a frame period, frame k+1 is integrated to and
    rendered while frame k's answer is awaited, and published only after it, with its pose."""
    frames = recorders.record(keys.FRAME, Frame)
    status = recorders.record(keys.status_key(recorders.vehicle, "sim"), ServiceStatus)
    start_sim(services, client, {"latency.control_s": 0.1})  # two 50 ms frames
    recv(client, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
    client.mav.named_value_int_send(0, b"PADLAND_LS", 1)
    recv(client, lambda m: m.get_type() == "NAMED_VALUE_INT" and m.name == "PADLAND_LS"
         and m.value == 1)
    send_setpoint(client, 2**32 - 1)
    waiting = status.wait_for(lambda m: next((s.detail["lockstep_waiting_ms"] for s in m
                                             if s.detail.get("lockstep_waiting_ms", -1) >= 0),
                                            None))
    for _ in range(4):
        # The world is already at the next frame's instant (asked for, its pose says so) ...
        assert sim_time_ms(client) == waiting + PERIOD_MS
        send_setpoint(client, waiting - PERIOD_MS)  # an older frame's setpoint: no advance
        assert sim_time_ms(client) == waiting + PERIOD_MS
        # ... but that frame and its pose go out only after the answer to the waiting one.
        assert not any(f.header.stamp_ns > waiting * 1_000_000 for f in frames.messages)
        send_setpoint(client, waiting)
        nxt = waiting + PERIOD_MS
        recv(client, lambda m, nxt=nxt: m.get_type() == "LOCAL_POSITION_NED"
             and m.time_boot_ms == nxt)
        frames.wait_for(lambda m, nxt=nxt: any(f.header.stamp_ns == nxt * 1_000_000 for f in m))
        waiting = nxt
    stamps = sorted({f.header.stamp_ns for f in frames.messages})
    assert stamps[-1] == waiting * 1_000_000  # nothing beyond the unanswered frame
    assert all(b - a == PERIOD_MS * 1_000_000 for a, b in zip(stamps, stamps[1:], strict=False))
    last = status.wait_for(lambda m: m[-1] if m[-1].detail["setpoints_valid"] >= 9 else None)
    assert last.detail["lockstep_timeouts"] == 0 and last.detail["lockstep_engaged"] == 1


def test_lockstep_answers_jittered_stamps_and_skips_dropped_frames(services, recorders,
                                                                   client) -> None:
    frames = recorders.record(keys.FRAME, Frame)
    truths = recorders.record(keys.GROUND_TRUTH, GroundTruth)
    status = recorders.record(keys.status_key(recorders.vehicle, "sim"), ServiceStatus)
    start_sim(services, client, {"camera.drop_probability": 0.3, "camera.stamp_jitter_s": 0.002})
    recv(client, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
    # The gateway's lockstep request (where the sim asks for one; ignored where it does not),
    # then the setpoint that engages lockstep.
    client.mav.named_value_int_send(0, b"PADLAND_LS", 1)
    send_setpoint(client, 2**32 - 1)
    answered: set[int] = set()
    deadline = time.monotonic() + WAIT_S
    while len(answered) < 12 and time.monotonic() < deadline:
        for f in [f for f in frames.messages if f.header.stamp_ns not in answered]:
            send_setpoint(client, f.header.stamp_ns // 1_000_000)  # the frame's own stamp
            answered.add(f.header.stamp_ns)
        frames.wait_for(lambda m: any(f.header.stamp_ns not in answered for f in m) or None)
    stamps = sorted(answered)
    assert len(stamps) >= 12
    # Jittered stamps (not whole periods), and lockstep never waited on a dropped frame.
    assert any(st % (PERIOD_MS * 1_000_000) for st in stamps)
    last = status.wait_for(lambda m: m[-1] if m and m[-1].detail["frames_dropped"] >= 1 else None)
    assert last.detail["lockstep_timeouts"] == 0 and last.detail["lockstep_engaged"] == 1
    # Every frame has its truth, dropped ones too, under the stamp it would have carried.
    truth_stamps = {t.header.stamp_ns for t in truths.messages}
    assert set(stamps) <= truth_stamps and len(truth_stamps) > len(set(stamps))


@pytest.mark.parametrize("how", ["argument", "env"])
def test_missing_pad_file_exits_2_naming_it(tmp_path, how: str) -> None:
    missing = tmp_path / "no_such_pad.png"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PADLAND_")}
    args = [sys.executable, "-m", "services.sim"]
    if how == "argument":
        args += ["--pad", str(missing)]
    else:
        env["PADLAND_SIM_PAD_PATH"] = str(missing)
    proc = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert str(missing) in proc.stderr


def test_undecodable_pad_file_exits_2(tmp_path) -> None:
    bad = tmp_path / "pad.png"
    bad.write_bytes(b"not an image")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PADLAND_")}
    proc = subprocess.run([sys.executable, "-m", "services.sim", "--pad", str(bad)], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert str(bad) in proc.stderr
