"""Contract tests: every message round-trips; malformed payloads raise only DecodeError."""

from __future__ import annotations

import math
import random

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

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
from tests.mutations import MUTATIONS, mutate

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


@pytest.mark.parametrize("count", [1, 2, 3, 6, 7])
def test_frame_with_a_distortion_opencv_cannot_use_rejected(count: int) -> None:
    """OpenCV takes 0, 4, 5 or 8 coefficients; another count crashed the detector's lens."""
    env = _envelope(samples()[0])
    env["m"]["intrinsics"]["distortion"] = [0.01] * count
    with pytest.raises(DecodeError) as exc:
        decode(KEY, _repack(env), Frame)
    assert "4, 5 or 8" in exc.value.problem
    for ok in (0, 4, 5, 8):
        env["m"]["intrinsics"]["distortion"] = [0.01] * ok
        assert len(decode(KEY, _repack(env), Frame).intrinsics.distortion) == ok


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
    assert [e.value for e in Encoding] == ["bgr8", "mono8", "jpeg"]
    assert [e.value for e in TrackStatus] == ["tracking", "coasting", "lost"]
    assert [e.value for e in SetpointMode] == ["track", "descend", "hold", "land", "rtl"]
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


# -- property-based: every type round-trips, every forbidden mutation is one DecodeError -------

ID_CHARS = "ABCXYZabcxyz0189_-"
PROPERTY = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _finite(lo: float = -1e12, hi: float = 1e12) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


ids = st.text(ID_CHARS, min_size=1, max_size=64)
stamps = st.integers(0, 2**63 - 1)
headers = st.builds(Header, vehicle=ids, session_id=stamps, seq=st.integers(0, 2**64 - 1),
                    stamp_ns=stamps, source_wall_ns=stamps, publish_wall_ns=stamps)
pixels = _finite(-1e6, 1e6)
points = st.tuples(pixels, pixels)
corners = st.tuples(points, points, points, points)
vec3 = st.tuples(_finite(), _finite(), _finite())
angles = _finite(-4 * math.pi, 4 * math.pi)
folded = _finite(-math.pi / 4, math.pi / 4)
sides = st.integers(1, 8192)
texts = st.text(max_size=200)
counts = st.integers(0, 2**64 - 1)


@st.composite
def frames(draw: st.DrawFn) -> Frame:
    w, h = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    enc = draw(st.sampled_from(Encoding))
    intr = CameraIntrinsics(fx_px=draw(_finite(1e-3, 1e6)), fy_px=draw(_finite(1e-3, 1e6)),
                            cx_px=draw(_finite()), cy_px=draw(_finite()))
    if enc is Encoding.JPEG:  # a real JPEG of random pixels (arbitrary bytes do not decode)
        pixels = np.frombuffer(draw(st.binary(min_size=w * h * 3, max_size=w * h * 3)),
                               np.uint8).reshape(h, w, 3)
        jpeg = Frame.from_image(draw(headers), pixels, intr, jpeg_quality=draw(st.integers(1, 100)))
        return Frame.model_validate(jpeg.model_dump())
    data = draw(st.binary(min_size=w * h * enc.channels, max_size=w * h * enc.channels))
    return Frame(header=draw(headers), width_px=w, height_px=h, encoding=enc, intrinsics=intr,
                 data=data)


@st.composite
def observations(draw: st.DrawFn) -> Observation:
    common = dict(header=draw(headers), detector=draw(st.text(max_size=32)),
                  image_width_px=draw(sides), image_height_px=draw(sides), matches=draw(counts),
                  inliers=draw(counts), reason=draw(texts))
    if not draw(st.booleans()):
        return Observation(valid=False, **common)
    return Observation(valid=True, centroid_px=draw(points), width_px=draw(_finite(0, 1e6)),
                       height_px=draw(_finite(0, 1e6)), theta_rad=draw(folded),
                       corners_px=draw(corners), **common)


MESSAGES: dict[type[Message], st.SearchStrategy[Message]] = {
    Frame: frames(),
    Observation: observations(),
    TrackState: st.builds(TrackState, header=headers, status=st.sampled_from(TrackStatus),
                          x=st.lists(_finite(), min_size=10, max_size=10),
                          covariance=st.lists(_finite(), min_size=100, max_size=100),
                          last_valid_age_s=st.none() | _finite(0, 1e9), image_width_px=sides,
                          image_height_px=sides),
    Setpoint: st.builds(Setpoint, header=headers, mode=st.sampled_from(SetpointMode),
                        vx_body_mps=_finite(-100, 100), vy_body_mps=_finite(-100, 100),
                        vz_body_mps=_finite(-100, 100), yaw_rate_radps=_finite(-20, 20),
                        height_target_m=st.none() | _finite(-10, 1e4), reason=texts),
    Telemetry: st.builds(Telemetry, header=headers, time_boot_ms=st.integers(0, 2**32 - 1),
                         position_ned_m=vec3, velocity_ned_mps=vec3, roll_rad=angles,
                         pitch_rad=angles, yaw_rad=angles, height_agl_m=_finite(),
                         armed=st.booleans(), flight_mode=st.sampled_from(FlightMode),
                         landed_state=st.sampled_from(LandedState),
                         phase=st.sampled_from(GatewayPhase)),
    SetpointSent: st.builds(SetpointSent, header=headers, mode=st.sampled_from(SetpointMode),
                            setpoint_seq=counts, send_wall_ns=stamps),
    GroundTruth: st.builds(GroundTruth, header=headers, vehicle_position_ned_m=vec3,
                           vehicle_velocity_ned_mps=vec3, vehicle_yaw_rad=angles,
                           height_agl_m=_finite(), on_ground=st.booleans(),
                           armed=st.booleans(), flight_mode=st.sampled_from(FlightMode),
                           pad_position_ned_m=vec3, pad_yaw_rad=angles,
                           pad_size_m=_finite(1e-6, 1e6), pad_in_view=st.booleans(),
                           pad_centroid_px=st.none() | points,
                           pad_theta_rad=st.none() | folded, pad_corners_px=st.none() | corners),
    Clock: st.builds(Clock, header=headers),
    ServiceStatus: st.builds(
        ServiceStatus, header=headers, service=st.text(max_size=64), received=counts,
        published=counts, rejected=counts, dropped=counts, last_stamp_ns=st.none() | stamps,
        detail=st.dictionaries(st.text(max_size=20), _finite() | st.integers(-2**63, 2**63 - 1)
                               | st.text(max_size=20), max_size=64)),
}


def test_every_message_type_has_a_strategy() -> None:
    assert set(MESSAGES) == set(Message.__subclasses__()) - {Header, CameraIntrinsics}


@PROPERTY
@given(st.sampled_from(sorted(MESSAGES, key=lambda c: c.__name__)).flatmap(
    lambda cls: st.tuples(st.just(cls), MESSAGES[cls])))
def test_property_round_trip(case: tuple[type[Message], Message]) -> None:
    cls, msg = case
    assert decode(KEY, encode(msg), cls) == msg


@PROPERTY
@given(st.sampled_from(sorted(MESSAGES, key=lambda c: c.__name__)).flatmap(
    lambda cls: st.tuples(MESSAGES[cls], st.sampled_from(MUTATIONS), st.randoms())))
def test_property_every_field_mutation_is_one_decode_error(
        case: tuple[Message, str, random.Random]) -> None:
    msg, kind, rng = case
    try:
        applied, payload = mutate(msg, rng, kind)
    except (IndexError, ValueError, KeyError):  # that kind has nothing to act on in msg
        assume(False)
    with pytest.raises(DecodeError) as err:
        decode(KEY, payload, type(msg))
    # It got past the envelope: the error names a field of the message, and the key.
    assert err.value.field not in ("<payload>", "v", "t", "m"), (applied, err.value)
    assert err.value.key == KEY and KEY in str(err.value)


@PROPERTY
@given(st.sampled_from(samples()), st.randoms())
def test_property_byte_mutations_give_a_message_or_decode_error(
        msg: Message, rng: random.Random) -> None:
    payload = bytearray(encode(msg))
    for _ in range(rng.randint(1, 4)):
        op = rng.choice(("flip", "cut", "insert"))
        i = rng.randrange(len(payload))
        if op == "flip":
            payload[i] ^= 1 << rng.randrange(8)
        elif op == "cut":
            del payload[i:]
            if not payload:
                payload = bytearray(b"\x00")
        else:
            payload.insert(i, rng.randrange(256))
    try:
        got = decode(KEY, bytes(payload), type(msg))
    except DecodeError:
        return
    assert isinstance(got, type(msg))


def _jpeg_source() -> np.ndarray:
    """A 640x480 picture with the bundled pad's texture (what a remote detector would get)."""
    import cv2

    from services.assets import DEFAULT_PAD_PATH, load_pad
    return cv2.resize(load_pad(DEFAULT_PAD_PATH), (640, 480), interpolation=cv2.INTER_AREA)


def test_jpeg_frames_round_trip_small_and_close_to_the_image() -> None:
    image = _jpeg_source()
    k = CameraIntrinsics.from_hfov(640, 480, 2.0)
    raw = Frame.from_image(Header(vehicle="uav1", stamp_ns=1), image, k)
    jpeg = Frame.from_image(Header(vehicle="uav1", stamp_ns=1), image, k, jpeg_quality=90)
    assert jpeg.encoding is Encoding.JPEG
    got = decode(KEY, encode(jpeg), Frame)
    pixels = got.image()
    assert pixels.shape == image.shape and not pixels.flags.writeable
    assert np.abs(pixels.astype(int) - image).mean() < 1.0  # measured 0.76 at quality 90
    assert len(encode(jpeg)) * 15 < len(encode(raw))  # measured 21.5x smaller
    gray = Frame.from_image(Header(vehicle="uav1", stamp_ns=1), image[:, :, 1].copy(), k,
                            jpeg_quality=80)
    assert decode(KEY, encode(gray), Frame).image().shape == (480, 640)
    with pytest.raises(ValueError, match="1-100"):
        Frame.from_image(Header(vehicle="uav1", stamp_ns=1), image, k, jpeg_quality=101)


@pytest.mark.parametrize(("change", "problem"), [
    (lambda m: m.update(data=m["data"][: len(m["data"]) // 2]), "does not decode"),
    (lambda m: m.update(data=b"\x00" + m["data"][1:]), "SOI"),
    (lambda m: m.update(height_px=240), "decodes to 640x480"),
])
def test_a_bad_jpeg_frame_is_a_decode_error(change, problem: str) -> None:
    frame = Frame.from_image(Header(vehicle="uav1", stamp_ns=1), _jpeg_source(),
                             CameraIntrinsics.from_hfov(640, 480, 2.0), jpeg_quality=90)
    env = _envelope(frame)
    change(env["m"])
    with pytest.raises(DecodeError) as exc:
        decode(KEY, _repack(env), Frame)
    assert problem in exc.value.problem
