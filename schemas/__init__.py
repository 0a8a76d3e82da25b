"""padland's message contract: models, codec, keys and the decode error.

Nothing outside this package defines a message shape.
"""

from schemas import keys
from schemas.codec import SCHEMA_VERSION, decode, encode
from schemas.errors import DecodeError
from schemas.messages import (
    CameraIntrinsics,
    Clock,
    Encoding,
    FlightMode,
    Frame,
    GatewayPhase,
    GroundTruth,
    Header,
    HeightSource,
    LandedState,
    LandingPhase,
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

__all__ = [
    "SCHEMA_VERSION", "CameraIntrinsics", "Clock", "DecodeError", "Encoding", "FlightMode",
    "Frame", "GatewayPhase", "GroundTruth", "Header", "HeightSource", "LandedState",
    "LandingPhase", "Message", "Observation", "ServiceStatus", "Setpoint", "SetpointMode",
    "SetpointSent", "Telemetry", "TrackState", "TrackStatus", "decode", "encode", "keys",
]
