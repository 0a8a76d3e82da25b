"""Real MAVLink clients against the sim's PX4 stand-in, as against PX4 SITL.

* MAVSDK-Python 4.x (the registry's package, its bundled native library, unmodified): connects,
  reads health and parameters, arms, flies OFFBOARD with NED then body velocity setpoints,
  lands, sees the disarm. It never asks for lockstep, so the sim runs in real time for it.
* A pymavlink "ground station" on the GCS link (PX4 SITL's 14550) loads every parameter, syncs
  the empty mission, fence and rally plans and changes MPC_LAND_SPEED, which changes the
  descent it then commands, while padland's own gateway flies the same sim on the offboard link.

Truth comes from the clients (what MAVSDK reports, what the GCS measures) and from PX4 SIH's
defaults (``/work/shared/PX4-SITL.md``), not from the stand-in's code.
"""

from __future__ import annotations

import asyncio
import math
import os
import socket
import struct
import time

import pytest

from tests.conftest import SMALL_CAMERA, free_port

mavsdk = pytest.importorskip("mavsdk", minversion="4")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    OffboardAsync,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

FLIGHT_TIMEOUT_S = 120.0


def sim_env(offboard_port: int, gcs_port: int | None, **extra: str) -> dict[str, str]:
    env = dict(PADLAND_SIM_MAVLINK_CONNECTION=f"udpout:127.0.0.1:{offboard_port}",
               PADLAND_SIM_GCS_CONNECTION=(f"udpout:127.0.0.1:{gcs_port}" if gcs_port else ""),
               PADLAND_SIM_SCENARIO_OVERRIDES=SMALL_CAMERA)
    env.update(extra)
    return env


async def _position(tel: TelemetryAsync):
    async for pv in tel.subscribe_position_velocity_ned():
        return pv.position


async def _mavsdk_flight(port: int) -> dict[str, object]:
    seen: dict[str, object] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=30.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, action = TelemetryAsync(system), ActionAsync(system)
        offboard, param = OffboardAsync(system), ParamAsync(system)
        async for health in tel.subscribe_health():
            if health.is_armable and health.is_home_position_ok and health.is_global_position_ok:
                break
        seen["com_of_loss_t"] = await param.get_param_float("COM_OF_LOSS_T")
        seen["com_obl_rc_act"] = await param.get_param_int("COM_OBL_RC_ACT")
        await action.arm()
        async for armed in tel.subscribe_armed():
            if armed:
                break
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.5, 0.0))  # climb
        while (await _position(tel)).down_m > -3.0:
            await asyncio.sleep(0.05)
        seen["in_air"] = await anext(tel.subscribe_in_air())
        async for mode in tel.subscribe_flight_mode():
            seen["mode"] = mode.name
            break
        async for att in tel.subscribe_attitude_euler():
            yaw_rad = math.radians(att.yaw_deg)
            break
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, math.degrees(yaw_rad)))
        start = await _position(tel)
        await offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))  # forward
        await asyncio.sleep(2.0)
        end = await _position(tel)
        seen["moved_ne"] = (end.north_m - start.north_m, end.east_m - start.east_m)
        seen["yaw_rad"] = yaw_rad
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, math.degrees(yaw_rad)))
        await action.land()
        async for armed in tel.subscribe_armed():
            if not armed:
                break
        seen["in_air_after"] = await anext(tel.subscribe_in_air())
    return seen


def test_mavsdk_flies_the_sim_like_px4_sitl(services) -> None:
    port = free_port(socket.SOCK_DGRAM)
    services("sim", **sim_env(port, None))
    seen = asyncio.run(asyncio.wait_for(_mavsdk_flight(port), FLIGHT_TIMEOUT_S))
    # PX4's defaults, as PX4 SIH reports them (INT32 decoded by MAVSDK from PX4's bytewise form).
    assert seen["com_of_loss_t"] == pytest.approx(1.0) and seen["com_obl_rc_act"] == 0
    assert seen["in_air"] is True and seen["mode"] == "OFFBOARD"
    north, east = seen["moved_ne"]
    dist = math.hypot(north, east)
    assert 1.0 < dist < 2.6  # ~1 m/s for 2 s, after the vehicle's own lag
    heading = math.atan2(east, north)  # body forward is along the vehicle's yaw
    assert abs(math.remainder(heading - seen["yaw_rad"], 2 * math.pi)) < 0.15
    assert seen["in_air_after"] is False


# -- a pymavlink ground station on the GCS link, beside padland's gateway ------------------------
class GroundStation:
    """A minimal QGroundControl: GCS heartbeats at 1 Hz, a message pump with a predicate."""

    def __init__(self, port: int) -> None:
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="common")
        self.next_hb_s = 0.0
        self.log: list[tuple[float, object]] = []

    def pump(self, predicate, timeout_s: float = 30.0, fail: bool = True):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if time.monotonic() >= self.next_hb_s:
                self.next_hb_s = time.monotonic() + 1.0
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_srcComponent() != 1:
                continue
            self.log.append((time.monotonic(), msg))
            if got := predicate(msg):
                return got
        if fail:
            pytest.fail("ground station: timed out")
        return None

    def close(self) -> None:
        self.conn.close()


def test_ground_station_beside_the_gateway(services) -> None:
    offboard_port, gcs_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    gcs = GroundStation(gcs_port)
    try:
        # The ideal plant: the land below reaches MPC_LAND_SPEED's 1.4 m/s within the 3 m; the
        # default vehicle's attitude lag and drag (and its estimate's noise) do not have to.
        services("sim", **sim_env(offboard_port, gcs_port, PADLAND_SIM_LOCKSTEP="false",
                                  PADLAND_SIM_SCENARIO="ideal"))
        services("gateway", PADLAND_GATEWAY_MAVLINK_CONNECTION=f"udpin:127.0.0.1:{offboard_port}",
                 PADLAND_GATEWAY_START_ALTITUDE_M="3.0")
        gcs.pump(lambda m: m.get_type() == "HEARTBEAT")
        target = 1

        # Parameter load, as QGroundControl does it: the list, then each index still missing
        # asked for by index (UDP may drop some), until every index has come.
        gcs.conn.mav.param_request_list_send(target, 1)
        params: dict[int, object] = {}
        count = [0]

        def all_params(m):
            if m.get_type() == "PARAM_VALUE":
                params[m.param_index] = m
                count[0] = m.param_count
                return len(params) == m.param_count
            return False

        for _ in range(5):
            if gcs.pump(all_params, timeout_s=10.0, fail=False):
                break
            if not count[0]:  # nothing came: ask for the list again, as QGroundControl does
                gcs.conn.mav.param_request_list_send(target, 1)
            for index in set(range(count[0])) - set(params):
                gcs.conn.mav.param_request_read_send(target, 1, b"", index)
        seen = ",".join(sorted({m.get_type() for _, m in gcs.log}))
        assert count[0] and len(params) == count[0], (len(params), count[0], seen)
        by_name = {p.param_id: p for p in params.values()}
        assert by_name["COM_OF_LOSS_T"].param_type == 9 and by_name["COM_OF_LOSS_T"].param_value \
            == pytest.approx(1.0)
        raw = struct.unpack("<i", struct.pack("<f", by_name["COM_OBL_RC_ACT"].param_value))[0]
        assert by_name["COM_OBL_RC_ACT"].param_type == 6 and raw == 0  # INT32 as raw bytes
        assert by_name["MPC_LAND_SPEED"].param_value == pytest.approx(0.7)

        # Mission sync: download of the (empty) mission, fence and rally; upload of none.
        for mission_type in (0, 1, 2):
            gcs.conn.mav.mission_request_list_send(target, 1, mission_type)
            count = gcs.pump(lambda m, t=mission_type: m if m.get_type() == "MISSION_COUNT"
                             and m.mission_type == t else None)
            assert count.count == 0 and (count.target_system, count.target_component) == (255, 190)
        gcs.conn.mav.mission_count_send(target, 1, 0, 0)
        ack = gcs.pump(lambda m: m if m.get_type() == "MISSION_ACK" else None)
        assert ack.type == 0  # MAV_MISSION_ACCEPTED

        # The gateway, on the other link, arms, takes off and holds in OFFBOARD.
        gcs.pump(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 0x00060000
                 and m.base_mode & 128, timeout_s=FLIGHT_TIMEOUT_S)

        # A refused disarm in the air: TEMPORARILY_REJECTED, and PX4's reason as STATUSTEXT on
        # this link (it sends GCS heartbeats).
        gcs.conn.mav.command_long_send(target, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
        gcs.pump(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 400 and m.result == 1)
        gcs.pump(lambda m: m.get_type() == "STATUSTEXT" and "not landed" in m.text)

        # A parameter that changes behaviour: the landing speed, then a land from the GCS.
        gcs.conn.mav.param_set_send(target, 1, b"MPC_LAND_SPEED", 1.4, 9)
        echo = gcs.pump(lambda m: m if m.get_type() == "PARAM_VALUE"
                        and m.param_id == "MPC_LAND_SPEED" else None)
        assert echo.param_value == pytest.approx(1.4)
        gcs.conn.mav.command_long_send(target, 1, 21, 0, *[math.nan] * 7)
        gcs.pump(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 21 and m.result == 0)
        descent = gcs.pump(lambda m: m.vz if m.get_type() == "LOCAL_POSITION_NED" and m.vz > 1.3
                           else None)
        assert descent == pytest.approx(1.4, abs=0.1)
        gcs.pump(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128,
                 timeout_s=FLIGHT_TIMEOUT_S)
    finally:
        gcs.close()
