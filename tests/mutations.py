"""Valid sample messages of every type, and mutations of them that the contract forbids.

Each mutation keeps the envelope right (so the payload reaches field validation) and breaks one
rule the schema documents (schemas/messages.py): a closed field set, strict types (no str for a
number, no float for an int, no str for a bool), finite numbers only, required fields, a frame's
data length matching its shape. The rules, not the codec, say each one is invalid.
"""

from __future__ import annotations

import math
import random
from typing import Any

import msgpack
import numpy as np

from schemas import (
    SCHEMA_VERSION,
    CameraIntrinsics,
    Clock,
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
)

CORNERS = ((10.0, 10.0), (50.0, 10.0), (50.0, 50.0), (10.0, 50.0))
MUTATIONS = ("unknown_field", "nan", "infinity", "str_for_number", "float_for_int",
             "int_for_str", "str_for_bool", "map_for_leaf", "missing_field", "short_data")


def sample_messages(vehicle: str = "uav1", stamp_ns: int = 1_000_000_000) -> list[Message]:
    """One valid message of every type (every optional group filled where it has one)."""
    h = Header(vehicle=vehicle, session_id=9, seq=3, stamp_ns=stamp_ns, source_wall_ns=5,
               publish_wall_ns=6)
    img = np.arange(24 * 32 * 3, dtype=np.uint8).reshape(24, 32, 3)
    intr = CameraIntrinsics.from_hfov(32, 24, 2.0)
    return [
        Frame.from_image(h, img, intr),
        Observation(header=h, valid=True, detector="sift", image_width_px=640,
                    image_height_px=480, matches=40, inliers=30, centroid_px=(30.0, 30.0),
                    width_px=40.0, height_px=40.0, theta_rad=0.1, corners_px=CORNERS),
        TrackState(header=h, status=TrackStatus.TRACKING, x=[float(i) for i in range(10)],
                   covariance=[0.5] * 100, last_valid_age_s=0.05, image_width_px=640,
                   image_height_px=480),
        Setpoint(header=h, mode=SetpointMode.DESCEND, vx_body_mps=0.2, vy_body_mps=-0.1,
                 vz_body_mps=0.3, yaw_rate_radps=0.01, height_target_m=2.0, reason="centred"),
        Telemetry(header=h, time_boot_ms=1234, position_ned_m=(1.0, 2.0, -3.0),
                  velocity_ned_mps=(0.1, 0.0, 0.0), roll_rad=0.01, pitch_rad=-0.02,
                  yaw_rad=1.0, height_agl_m=3.0, armed=True, flight_mode=FlightMode.OFFBOARD,
                  landed_state=LandedState.IN_AIR, phase=GatewayPhase.OFFBOARD),
        SetpointSent(header=h, mode=SetpointMode.TRACK, setpoint_seq=3, send_wall_ns=10),
        GroundTruth(header=h, vehicle_position_ned_m=(0.0, 0.0, -4.0),
                    vehicle_velocity_ned_mps=(0.0, 0.0, 0.0), vehicle_yaw_rad=0.5,
                    height_agl_m=4.0, on_ground=False, armed=True,
                    flight_mode=FlightMode.OFFBOARD, pad_position_ned_m=(1.0, 1.0, 0.0),
                    pad_yaw_rad=0.2, pad_size_m=1.0, pad_in_view=True,
                    pad_centroid_px=(320.0, 240.0), pad_theta_rad=0.1, pad_corners_px=CORNERS),
        Clock(header=h),
        ServiceStatus(header=h, service="tracker", received=10, published=9, rejected=1,
                      dropped=0, last_stamp_ns=5, detail={"valid": 3, "rate": 0.5, "s": "x"}),
    ]


def envelope(cls: type[Message], body: dict[str, Any]) -> bytes:
    """A right envelope around a (possibly wrong) field map."""
    return msgpack.packb({"v": SCHEMA_VERSION, "t": cls.__name__, "m": body}, use_bin_type=True)


def _leaves(node: Any, path: tuple = ()) -> list[tuple[tuple, Any]]:
    """(path, value) of every scalar in a dumped message (dict keys and list indices)."""
    if isinstance(node, dict):
        return [leaf for k, v in node.items() for leaf in _leaves(v, (*path, k))]
    if isinstance(node, (list, tuple)):
        return [leaf for i, v in enumerate(node) for leaf in _leaves(v, (*path, i))]
    return [(path, node)]


def _set(body: Any, path: tuple, value: Any) -> None:
    for p in path[:-1]:
        body = body[p]
    body[path[-1]] = value


def _maps(node: Any, path: tuple = ()) -> list[tuple]:
    """Paths of every nested field map that is a model (not the free-form ``detail``)."""
    if not isinstance(node, dict):
        return []
    out = [path]
    for k, v in node.items():
        if k != "detail":
            out += _maps(v, (*path, k))
    return out


def _required(cls: type[Message]) -> list[str]:
    return [name for name, f in cls.model_fields.items() if f.is_required()]


def mutate(msg: Message, rng: random.Random, kind: str | None = None) -> tuple[str, bytes]:
    """One forbidden mutation of ``msg`` (a random kind that applies): (kind, payload)."""
    body = _listify(msg.model_dump(mode="python", round_trip=True))  # a fresh, editable copy
    all_leaves = [(p, v) for p, v in _leaves(body) if v is not None]
    # ServiceStatus.detail takes any finite number or string: only a map is wrong there.
    leaves = [(p, v) for p, v in all_leaves if p[0] != "detail"]
    numbers = [(p, v) for p, v in leaves if isinstance(v, (int, float))
               and not isinstance(v, bool)]
    floats = [(p, v) for p, v in numbers if isinstance(v, float)]
    ints = [(p, v) for p, v in numbers if isinstance(v, int)]
    strings = [(p, v) for p, v in leaves if isinstance(v, str)]
    bools = [(p, v) for p, v in leaves if isinstance(v, bool)]
    options = {
        "unknown_field": True, "nan": bool(floats), "infinity": bool(floats),
        "str_for_number": bool(numbers), "float_for_int": bool(ints),
        "int_for_str": bool(strings), "str_for_bool": bool(bools),
        "map_for_leaf": bool(all_leaves), "missing_field": True,
        "short_data": isinstance(msg, Frame),
    }
    kind = kind or rng.choice([k for k, ok in options.items() if ok])
    if kind == "unknown_field":
        where = rng.choice(_maps(body))
        target = body
        for p in where:
            target = target[p]
        target[f"zz_unknown_{rng.randrange(1000)}"] = rng.random()
    elif kind in ("nan", "infinity"):
        path, _ = rng.choice(floats)
        _set(body, path, math.nan if kind == "nan" else rng.choice([math.inf, -math.inf]))
    elif kind == "str_for_number":
        path, v = rng.choice(numbers)
        _set(body, path, str(v))
    elif kind == "float_for_int":
        path, v = rng.choice(ints)
        _set(body, path, v + 0.5)
    elif kind == "int_for_str":
        path, _ = rng.choice(strings)
        _set(body, path, rng.randrange(-5, 5))
    elif kind == "str_for_bool":
        path, v = rng.choice(bools)
        _set(body, path, "yes" if v else "no")
    elif kind == "map_for_leaf":
        path, _ = rng.choice(all_leaves)
        _set(body, path, {"x": 1})
    elif kind == "missing_field":
        cls = type(msg)
        where = rng.choice([("header",), ()] if "header" in body else [()])
        names = _required(Header) if where else _required(cls)
        del (body["header"] if where else body)[rng.choice(names)]
    elif kind == "short_data":
        body["data"] = body["data"][:-1 - rng.randrange(len(body["data"]) - 1)]
    return kind, envelope(type(msg), body)


def _listify(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _listify(v) for k, v in node.items()}
    if isinstance(node, (list, tuple)):
        return [_listify(v) for v in node]
    return node
