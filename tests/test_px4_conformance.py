"""The PX4 stand-in against a real PX4: the same scripted MAVLink exchanges, the same answers.

Runs when ``PADLAND_PX4_SIH`` names a PX4 SITL launcher with the interface of
``../shared/px4-sitl/px4-sih`` (``start N`` / ``stop N``; PX4 then sends its offboard-API link to
UDP 14540+N). One script runs against both and records only what a client can observe: ACK
results (all of them, in order), HEARTBEAT modes, PARAM_VALUE types and values, plan counts,
PING/TIMESYNC echoes. The truth is the real PX4's record; the stand-in must produce the same.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.conftest import SMALL_CAMERA, free_port

LAUNCHER = os.environ.get("PADLAND_PX4_SIH", "")
INSTANCE = int(os.environ.get("PADLAND_PX4_SIH_INSTANCE", "8"))
pytestmark = pytest.mark.skipif(not (LAUNCHER and Path(LAUNCHER).is_file()),
                                reason="PADLAND_PX4_SIH does not name a PX4 SITL launcher")

OFFBOARD, LOITER, RTL, LAND = 0x00060000, 0x03040000, 0x05040000, 0x06040000
PRECLAND = 0x09040000
PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "COM_DISARM_PRFLT",
          "MPC_LAND_SPEED", "MPC_TKO_SPEED", "MIS_TAKEOFF_ALT", "NAV_RCL_ACT", "RTL_RETURN_ALT",
          "PLD_BTOUT", "PLD_HACC_RAD", "PLD_MAX_SRCH", "PLD_SRCH_ALT", "NO_SUCH_PARAM")


class Client:
    """A pymavlink client listening where the autopilot sends (like MAVSDK on 14540)."""

    def __init__(self, port: int) -> None:
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                               source_component=190, dialect="common")
        self.sysid = 0
        self.custom_mode = 0
        self.armed = False
        self.setpoints_hz = 0.0
        self._next_sp_s = 0.0
        self.landing_target: tuple[float, float, float] | None = None
        self._next_target_s = 0.0
        self.time_boot_ms = 0  # the autopilot's clock, from its messages

    def _pump_one(self, timeout_s: float):
        now = time.monotonic()
        if self.setpoints_hz and now >= self._next_sp_s:
            self._next_sp_s = now + 1.0 / self.setpoints_hz
            self.conn.mav.set_position_target_local_ned_send(
                0, self.sysid, 1, 8, 0x05C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        if self.landing_target is not None and now >= self._next_target_s:
            self._next_target_s = now + 0.1
            self.conn.mav.landing_target_send(
                self.time_boot_ms * 1000, 0, 1, 0, 0, 0, 0, 0, *self.landing_target,
                [1.0, 0.0, 0.0, 0.0], 0, 1)
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if msg is None or msg.get_srcComponent() != 1:
            return None
        if hasattr(msg, "time_boot_ms"):
            self.time_boot_ms = msg.time_boot_ms
        if msg.get_type() == "HEARTBEAT" and msg.autopilot == 12:
            self.sysid = msg.get_srcSystem()
            self.custom_mode, self.armed = msg.custom_mode, bool(msg.base_mode & 128)
        return msg

    def wait(self, predicate, timeout_s: float = 30.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self._pump_one(0.02)
            if msg is not None and (got := predicate(msg)):
                return got
        return None

    def collect(self, predicate, duration_s: float) -> list:
        out, end = [], time.monotonic() + duration_s
        while time.monotonic() < end:
            msg = self._pump_one(0.02)
            if msg is not None and predicate(msg):
                out.append(msg)
        return out

    def command(self, cmd: int, *params: float, duration_s: float = 1.0) -> list[int]:
        """Send a COMMAND_LONG; every ACK result for it within ``duration_s``, in order."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        acks = self.collect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd,
                            duration_s)
        return [a.result for a in acks]

    def wait_mode(self, custom_mode: int, timeout_s: float = 30.0) -> bool:
        return bool(self.wait(lambda m: m.get_type() == "HEARTBEAT"
                              and m.custom_mode == custom_mode, timeout_s))

    def close(self) -> None:
        self.conn.close()


def script(c: Client) -> dict[str, object]:
    """The exchanges; returns what was observed."""
    seen: dict[str, object] = {}
    hb = c.wait(lambda m: m if m.get_type() == "HEARTBEAT" and m.autopilot == 12 else None)
    assert hb is not None, "no autopilot heartbeat"
    seen["heartbeat"] = (hb.type, hb.autopilot, hb.base_mode & 1)
    c.conn.mav.heartbeat_send(18, 8, 0, 0, 4)  # an onboard controller, as MAVSDK-less clients
    c.conn.mav.command_long_send(c.sysid, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)
    av = c.wait(lambda m: m if m.get_type() == "AUTOPILOT_VERSION" else None, 5.0)
    seen["capabilities"] = av.capabilities if av else None

    values = {}
    for name in PARAMS:
        c.conn.mav.param_request_read_send(c.sysid, 1, name.encode(), -1)
        got = c.wait(lambda m, n=name: m if m.get_type() == "PARAM_VALUE" and m.param_id == n
                     else None, 1.0)
        if got is None:
            values[name] = None
        elif got.param_type == 6:
            values[name] = (6, struct.unpack("<i", struct.pack("<f", got.param_value))[0])
        else:
            values[name] = (got.param_type, round(got.param_value, 4))
    seen["params"] = values
    c.conn.mav.param_set_send(c.sysid, 1, b"MPC_LAND_SPEED", 0.9, 9)
    echo = c.wait(lambda m: m if m.get_type() == "PARAM_VALUE"
                  and m.param_id == "MPC_LAND_SPEED" else None, 2.0)
    seen["param_set_echo"] = round(echo.param_value, 4) if echo else None
    c.conn.mav.param_set_send(c.sysid, 1, b"MPC_LAND_SPEED", 0.7, 9)

    counts = []
    for mission_type in (0, 1, 2):
        c.conn.mav.mission_request_list_send(c.sysid, 1, mission_type)
        got = c.wait(lambda m, t=mission_type: m if m.get_type() == "MISSION_COUNT"
                     and m.mission_type == t else None, 2.0)
        counts.append(got.count if got else None)
    seen["mission_counts"] = counts
    c.conn.mav.ping_send(123456789, 42, 0, 0)
    ping = c.wait(lambda m: m if m.get_type() == "PING" and m.target_system == 245 else None, 2)
    seen["ping"] = (ping.seq, ping.time_usec) if ping else None
    c.conn.mav.timesync_send(0, 987654321)
    ts = c.wait(lambda m: m if m.get_type() == "TIMESYNC" and m.ts1 == 987654321 else None, 2)
    seen["timesync_answered"] = ts is not None and ts.tc1 > 0

    seen["unknown_command"] = c.command(12345)
    seen["interval_unknown"] = c.command(511, 99999, 1e6)
    seen["interval_attitude"] = c.command(511, 30, 2e5)
    # Disarmed: OFFBOARD without setpoints is accepted (two ACKs), arming there is not.
    seen["offboard_disarmed"] = c.command(176, 1, 6, 0)
    seen["offboard_mode_shown"] = c.wait_mode(OFFBOARD, 3.0)
    seen["arm_in_offboard_without_setpoints"] = c.command(400, 1, duration_s=1.5)
    seen["set_mode_without_custom_flag"] = c.command(176, 0, 6, 0)
    seen["loiter"] = c.command(176, 1, 4, 3)
    c.wait_mode(LOITER, 3.0)
    deadline = time.monotonic() + 20.0  # the estimator settles 1-4 s after boot
    while not c.armed and time.monotonic() < deadline:
        if c.command(400, 1, duration_s=1.0) == [0]:
            c.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & 128, 3.0)
    seen["armed_in_loiter"] = c.armed
    seen["disarm_on_ground"] = c.command(400, 0)
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128, 3.0)

    # Fly: arm, take off, OFFBOARD on a setpoint stream, lose it, get it back, land.
    home = c.wait(lambda m: m if m.get_type() == "HOME_POSITION" else None, 5.0)
    if home is None:
        c.conn.mav.command_long_send(c.sysid, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)
        home = c.wait(lambda m: m if m.get_type() == "HOME_POSITION" else None, 5.0)
    while not c.armed and time.monotonic() < deadline + 20:
        if c.command(400, 1, duration_s=1.0) == [0]:
            c.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & 128, 3.0)
    seen["takeoff"] = c.command(22, math.nan, 0, 0, math.nan, math.nan, math.nan,
                                home.altitude / 1000.0 + 3.0)
    c.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < home.z - 2.5, 30.0)
    c.wait_mode(LOITER, 20.0)
    c.setpoints_hz = 10.0
    c.collect(lambda m: False, 0.5)
    seen["offboard_armed"] = c.command(176, 1, 6, 0)
    seen["offboard_shown"] = c.wait_mode(OFFBOARD, 3.0)
    c.setpoints_hz = 0.0
    # COM_OF_LOSS_T is 1 s; 5 s of wall time once passed without RTL on a loaded machine
    # (2026-12-21: the whole PX4 script took 118 s there instead of about 50).
    seen["offboard_loss_goes_to_rtl"] = c.wait_mode(RTL, 10.0)
    c.setpoints_hz = 10.0
    seen["setpoints_back_return_to_offboard"] = c.wait_mode(OFFBOARD, 5.0)
    seen["land"] = c.command(21, *[math.nan] * 7)
    seen["land_mode"] = c.wait_mode(LAND, 3.0)
    c.setpoints_hz = 0.0
    # Precision land instead, on a target 1 m north of the vehicle, sent as PX4 takes it
    # (position_valid 1, MAV_FRAME_LOCAL_NED, stamped with PX4's own clock) at 10 Hz.
    pos = c.wait(lambda m: m if m.get_type() == "LOCAL_POSITION_NED" else None, 2.0)
    pad = (pos.x + 1.0, pos.y, home.z)
    c.landing_target = pad
    seen["precland"] = c.command(23, *[math.nan] * 7)
    seen["precland_mode"] = c.wait_mode(PRECLAND, 3.0)
    seen["disarmed_after_precland"] = bool(c.wait(
        lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128, 90.0))
    end = c.wait(lambda m: m if m.get_type() == "LOCAL_POSITION_NED" else None, 2.0)
    seen["landed_within_1m_of_target"] = math.hypot(end.x - pad[0], end.y - pad[1]) < 1.0
    c.landing_target = None
    return seen


def px4_record() -> dict[str, object]:
    """The script against a real PX4 SIH, started clean and stopped after."""
    port = 14540 + INSTANCE
    client = Client(port)
    env = {**os.environ, "PX4_CLEAN": "1"}
    try:
        start = subprocess.run([LAUNCHER, "start", str(INSTANCE)], env=env, capture_output=True,
                               text=True, timeout=120)
        assert start.returncode == 0, start.stdout + start.stderr
        return script(client)
    finally:
        client.close()
        subprocess.run([LAUNCHER, "stop", str(INSTANCE)], capture_output=True, timeout=60)


def test_stand_in_answers_the_script_as_px4_does(services) -> None:
    # The two run side by side (the script waits on real time: 50 s on PX4, 35 s on the
    # stand-in); each has its own link, and the record holds only discrete observations.
    port = free_port(socket.SOCK_DGRAM)
    client = Client(port)
    try:
        # The ideal plant, as the script was recorded against: the default scenario's estimate
        # delays the landed state, so the disarm-on-ground step raced the script (once in 4).
        services("sim", PADLAND_SIM_MAVLINK_CONNECTION=f"udpout:127.0.0.1:{port}",
                 PADLAND_SIM_GCS_CONNECTION="", PADLAND_SIM_SCENARIO_OVERRIDES=SMALL_CAMERA,
                 PADLAND_SIM_SCENARIO="ideal")
        with ThreadPoolExecutor(max_workers=1) as pool:
            px4_run = pool.submit(px4_record)
            stand_in = script(client)
            px4 = px4_run.result(timeout=300)
    finally:
        client.close()
    print("PX4:", px4, "\nstand-in:", stand_in)
    # What PX4 itself did (a few facts the record must show, from PX4-SITL.md).
    assert px4["offboard_disarmed"] == [0, 0]
    assert px4["arm_in_offboard_without_setpoints"] == [1]
    assert px4["offboard_loss_goes_to_rtl"] is True
    assert px4["precland_mode"] is True and px4["landed_within_1m_of_target"]
    differing = {k: (px4[k], stand_in[k]) for k in px4
                 if px4[k] != stand_in[k]}
    assert differing == {}, differing


def up_px4_sih(tmp_path: Path, env: dict[str, str]) -> dict:
    """Run ``padland up --autopilot px4-sih`` with ``env``; its summary, once it landed."""
    import json
    import sys

    from tests.conftest import REPO

    summary = tmp_path / "summary.json"
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", "up", "--autopilot", "px4-sih", "--px4-launcher",
         LAUNCHER, "--summary", str(summary), "--log-dir", str(tmp_path / "logs")],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=420)
    data = json.loads(summary.read_text())
    assert data["landed"] is True, proc.stdout
    return data


def test_landing_target_lands_real_px4_sih(tmp_path: Path) -> None:
    """``padland up --autopilot px4-sih`` with LANDING_TARGET: PX4's own precision land."""
    data = up_px4_sih(tmp_path, {**os.environ, "PADLAND_GATEWAY_LANDING_MODE": "landing_target"})
    # PX4 SIH's precision land ended 0.13-0.71 m from the pad here with PX4's EKF defaults,
    # 0.053-0.159 m (8 runs) with the EKF2 noise parameters alone and 0.025-0.106 m (12 runs,
    # mean 0.074) with the 1 kHz IMU too (PX4_SIH_PARAM_DEFAULTS, docs/px4.md). PX4 lands on its
    # own estimate: on targets from SIH's truth (no camera) it ended 0.03-0.13 m off (8 runs).
    # This bound catches a broken target (a wrong frame or sign lands metres off) and most runs
    # back on PX4's EKF defaults, not the 10 cm. CI's machine once measured 0.26 m (2026-12-21).
    assert data["position_error_m"] < 0.35, data
    assert data["services"]["gateway"]["landing_targets_sent"] > 20


def test_offboard_lands_real_px4_sih_near_the_centre(tmp_path: Path) -> None:
    """``padland up --autopilot px4-sih`` in OFFBOARD, with the settings it uses against PX4 SIH
    (the velocity observer, the touchdown in OFFBOARD: ``PX4_SIH_CONTROLLER_DEFAULTS``)."""
    from services.launcher.up import PX4_SIH_CONTROLLER_DEFAULTS

    data = up_px4_sih(tmp_path, {k: v for k, v in os.environ.items()
                                 if k not in PX4_SIH_CONTROLLER_DEFAULTS})
    # Measured here, 7 runs: 4.0, 1.8, 0.97, 0.39, 6.7, 0.9 cm and, in a full suite run, 15.3 cm
    # (without these settings 0.15-0.33 m: PX4's velocity estimate is off by 0.12-0.30 m/s,
    # docs/px4.md); with the EKF2 noise parameters, 5 runs: 0.5-6.3 cm; with the 1 kHz IMU too
    # (PX4_SIH_PARAM_DEFAULTS), 3 runs: 2.0-2.5 cm. The bound is the 10 cm.
    assert data["position_error_m"] < 0.10, data
