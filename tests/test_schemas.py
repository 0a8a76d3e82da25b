"""Contract tests: every message round-trips; malformed payloads raise only DecodeError."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from schemas import (
    SCHEMA_VERSION,
    CameraIntrinsics,
    Clock,
    DecodeError,
    Encoding,
    FlightMode,
    Frame,
    GatewayPhase,
    GroundTruth,
    Header,
    LandedState,
    Message,
    Observation,
    ServiceStatus,
    Setpoint,
    SetpointMode,
    SetpointSent,
    Telemetry,
    TrackState,
    TrackStatus,
    decode,
    encode,
    keys,
)

H = Header(vehicle="uav1", seq=3, stamp_ns=1_000_000_000, source_wall_ns=5, publish_wall_ns=6)
KEY = "padland/uav1/test/topic"
CORNERS = ((10.0, 10.0), (50.0, 10.0), (50.0, 50.0), (10.0, 50.0))


def samples() -> list[Message]:
    img = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    intr = CameraIntrinsics.from_hfov(6, 4, 2.0)
    return [
        Frame.from_image(H, img, intr),
        Frame.from_image(H, img[:, :, 0].copy(), intr),
        Observation(header=H, valid=True, detector="sift", image_width_px=640,
                    image_height_px=480, matches=40, inliers=30, centroid_px=(30.0, 30.0),
                    width_px=40.0, height_px=40.0, theta_rad=0.1, corners_px=CORNERS),
        Observation(header=H, valid=False, detector="orb", image_width_px=640,
                    image_height_px=480, reason="only 3 matches"),
        TrackState(header=H, status=TrackStatus.COASTING, x=[float(i) for i in range(10)],
                   covariance=list(np.eye(10).ravel()), last_valid_age_s=0.2,
                   image_width_px=640, image_height_px=480),
        Setpoint(header=H, mode=SetpointMode.DESCEND, vx_body_mps=0.5, vy_body_mps=-0.2,
                 vz_body_mps=0.3, yaw_rate_radps=0.1, height_target_m=2.0, reason="square"),
        Telemetry(header=H, time_boot_ms=1000, position_ned_m=(1.0, 2.0, -3.0),
                  velocity_ned_mps=(0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, yaw_rad=1.0,
                  height_agl_m=3.0, armed=True, flight_mode=FlightMode.OFFBOARD,
                  landed_state=LandedState.IN_AIR, phase=GatewayPhase.OFFBOARD),
        SetpointSent(header=H, mode=SetpointMode.HOLD, setpoint_seq=3, send_wall_ns=9),
        GroundTruth(header=H, vehicle_position_ned_m=(0.0, 0.0, -4.0),
                    vehicle_velocity_ned_mps=(0.0, 0.0, 0.0), vehicle_yaw_rad=0.0,
                    height_agl_m=4.0, on_ground=False, armed=True,
                    flight_mode=FlightMode.AUTO_LOITER, pad_position_ned_m=(1.0, 0.0, 0.0),
                    pad_yaw_rad=0.3, pad_size_m=1.0, pad_in_view=True,
                    pad_centroid_px=(320.0, 200.0), pad_theta_rad=0.3, pad_corners_px=CORNERS),
        Clock(header=H),
        ServiceStatus(header=H, service="tracker", received=1, published=2, rejected=3,
                      dropped=4, last_stamp_ns=5, detail={"fps": 12.5, "mode": "x"}),
    ]


@pytest.mark.parametrize("msg", samples(), ids=lambda m: type(m).__name__)
def test_round_trip(msg: Message) -> None:
    assert decode(KEY, encode(msg), type(msg)) == msg


@pytest.mark.parametrize("msg", samples(), ids=lambda m: type(m).__name__)
def test_truncated_payload_rejected(msg: Message) -> None:
    wire = encode(msg)
    for cut in (0, 1, len(wire) // 2, len(wire) - 1):
        with pytest.raises(DecodeError) as exc:
            decode(KEY, wire[:cut], type(msg))
        assert exc.value.key == KEY and KEY in str(exc.value)


def _envelope(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def _repack(env: dict) -> bytes:
    return msgpack.packb(env, use_bin_type=True)


def test_wrong_version_rejected() -> None:
    env = _envelope(samples()[5])
    env["v"] = SCHEMA_VERSION + 1
    with pytest.raises(DecodeError) as exc:
        decode(KEY, _repack(env), Setpoint)
    assert exc.value.field == "v" and "version" in exc.value.problem


def test_wrong_message_type_rejected() -> None:
    with pytest.raises(DecodeError) as exc:
        decode(KEY, encode(samples()[5]), TrackState)
    assert exc.value.field == "t"


@pytest.mark.parametrize(("field", "value"), [
    ("vx_body_mps", "0.5"),          # a string where a number belongs
    ("vx_body_mps", True),           # a bool is not a number here
    ("vx_body_mps", float("nan")),
    ("vx_body_mps", float("inf")),
    ("vx_body_mps", 1e9),            # out of range
    ("mode", "fly-away"),            # not an enum value
    ("bogus", 1.0),                  # unknown field
])
def test_bad_field_rejected_naming_the_field(field: str, value: object) -> None:
    env = _envelope(samples()[5])
    env["m"][field] = value
    with pytest.raises(DecodeError) as exc:
        decode(KEY, _repack(env), Setpoint)
    assert exc.value.field == field
    assert f"'{field}'" in str(exc.value) and KEY in str(exc.value)


def test_nested_nan_names_the_path() -> None:
    env = _envelope(samples()[4])
    env["m"]["x"][4] = math.nan
    with pytest.raises(DecodeError) as exc:
        decode(KEY, _repack(env), TrackState)
    assert exc.value.field == "x.4"


def test_missing_field_rejected() -> None:
    env = _envelope(samples()[5])
    del env["m"]["header"]
    with pytest.raises(DecodeError) as exc:
        decode(KEY, _repack(env), Setpoint)
    assert exc.value.field == "header"


def test_oversized_payload_rejected_before_parsing() -> None:
    with pytest.raises(DecodeError) as exc:
        decode(KEY, b"\x00" * (Setpoint.MAX_BYTES + 1), Setpoint)
    assert "exceeds" in exc.value.problem


def test_frame_with_wrong_data_length_rejected() -> None:
    env = _envelope(samples()[0])
    env["m"]["data"] = env["m"]["data"][:-1]
    with pytest.raises(DecodeError) as exc:
        decode(KEY, _repack(env), Frame)
    assert "needs" in exc.value.problem


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x93\x01\x02\x03", msgpack.packb([1, 2]),
                                     msgpack.packb({"v": 1}), b"\xff" * 100])
def test_garbage_rejected(payload: bytes) -> None:
    with pytest.raises(DecodeError):
        decode(KEY, payload, Setpoint)


def test_fuzzed_payloads_only_raise_decode_error() -> None:
    rng = np.random.default_rng(0)
    wires = [encode(m) for m in samples()]
    for i in range(2000):
        wire = bytearray(wires[i % len(wires)])
        for _ in range(int(rng.integers(1, 8))):
            wire[int(rng.integers(0, len(wire)))] = int(rng.integers(0, 256))
        for cls in (Setpoint, Observation, TrackState, Telemetry, Frame):
            try:
                decode(KEY, bytes(wire), cls)
            except DecodeError:
                pass


def test_valid_observation_requires_geometry() -> None:
    with pytest.raises(ValueError, match="valid observation needs"):
        Observation(header=H, valid=True, detector="sift", image_width_px=640,
                    image_height_px=480)


def test_enum_wire_values() -> None:
    # The wire carries these strings; changing one breaks every peer of this schema version.
    assert [e.value for e in Encoding] == ["bgr8", "mono8"]
    assert [e.value for e in TrackStatus] == ["tracking", "coasting", "lost"]
    assert [e.value for e in SetpointMode] == ["track", "descend", "hold", "land"]
    assert [e.value for e in LandedState] == ["undefined", "on_ground", "in_air", "takeoff",
                                              "landing"]
    assert FlightMode.OFFBOARD.value == "OFFBOARD" and FlightMode.AUTO_LAND.value == "AUTO.LAND"
    env = _envelope(samples()[5])
    assert env["m"]["mode"] == "descend" and env["t"] == "Setpoint"


def test_frame_image_is_a_view_of_the_payload() -> None:
    frame = samples()[0]
    img = frame.image()
    assert img.shape == (4, 6, 3) and not img.flags.writeable
    assert img[1, 2, 0] == (1 * 6 + 2) * 3


def test_keys() -> None:
    assert keys.stream_key("uav1", keys.FRAME) == "padland/uav1/camera/frame"
    assert keys.stream_key("uav1", keys.TRACK_STATE) == "padland/uav1/tracker/state"
    assert keys.alive_key("uav7", "gateway") == "padland/uav7/gateway/alive"
    assert keys.all_alive("uav1") == "padland/uav1/*/alive"
    for bad in ("", "a/b", "a*", "x" * 65):
        with pytest.raises(ValueError):
            keys.key(bad, "camera", "frame")
