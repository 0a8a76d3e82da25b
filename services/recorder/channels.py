"""A bus sample as the channel messages of a recording or of the live view. Pure.

One padland sample on a key becomes: a JSON message on the channel named by the key (schema
``padland.<Type>``, the model's JSON schema), except frames, which become a Foxglove image on
that channel; plus the derived Foxglove messages of :func:`foxglove_msgs.derived`.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from functools import cache
from typing import Any

import msgpack

from schemas import DecodeError, Frame, GroundTruth, Observation, Telemetry, TrackState, decode
from schemas import messages as schema_messages
from services.recorder.foxglove_msgs import derived

JSON = "json"
PROTOBUF = "protobuf"
JSON_SCHEMA = "jsonschema"

# Types whose decoded message feeds a derived Foxglove channel (the rest stays plain JSON).
_DERIVING: dict[str, type[Any]] = {cls.__name__: cls for cls in
                                   (Frame, Observation, TrackState, GroundTruth, Telemetry)}
MESSAGE_TYPES: dict[str, type[Any]] = {
    name: cls for name, cls in vars(schema_messages).items()
    if isinstance(cls, type) and issubclass(cls, schema_messages.Message)
    and cls is not schema_messages.Message}


class NotPadlandError(ValueError):
    """The payload is not a padland message (not the envelope, or fails validation)."""


@dataclass(frozen=True)
class ChannelMessage:
    """One message for one channel, with what registering the channel needs."""

    topic: str
    schema_name: str  # "" for a schemaless channel
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    data: bytes
    publish_time_ns: int  # the publisher's wall time, 0 if unknown


@cache
def json_schema(type_name: str) -> bytes:
    """The JSON schema of a padland message type (b"" for an unknown type)."""
    cls = MESSAGE_TYPES.get(type_name)
    return json.dumps(cls.model_json_schema()).encode() if cls else b""


def _json_default(value: object) -> object:
    if isinstance(value, bytes | bytearray | memoryview):
        return base64.b64encode(bytes(value)).decode("ascii")
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


def to_channels(key: str, payload: bytes, vehicle: str, image_format: str = "raw"
                ) -> list[ChannelMessage]:
    """The channel messages of one sample.

    Raises:
        NotPadlandError: if the payload is not a padland message.
    """
    try:
        envelope = msgpack.unpackb(payload, raw=False)
        type_name, body = envelope["t"], envelope["m"]
    except (ValueError, TypeError, KeyError, msgpack.UnpackException) as exc:
        raise NotPadlandError(f"{key}: {exc}") from None
    header = body.get("header") if isinstance(body, dict) else None
    publish_ns = header.get("publish_wall_ns", 0) if isinstance(header, dict) else 0
    out: list[ChannelMessage] = []
    if type_name != "Frame":  # frames go out as Foxglove images below
        schema = json_schema(type_name)
        out.append(ChannelMessage(key, f"padland.{type_name}" if schema else "", JSON_SCHEMA,
                                  schema, JSON, json.dumps(body, default=_json_default).encode(),
                                  publish_ns))
    if type_name in _DERIVING:
        try:
            msg = decode(key, payload, _DERIVING[type_name])
        except DecodeError as exc:
            raise NotPadlandError(str(exc)) from None
        for fox in derived(key, msg, vehicle, image_format):
            schema = fox.message.get_schema()
            out.append(ChannelMessage(fox.topic, schema.name, schema.encoding, schema.data,
                                      PROTOBUF, fox.message.encode(), publish_ns))
    return out
