"""msgpack wire format with a schema version.

A payload is a msgpack map ``{"v": SCHEMA_VERSION, "t": <type name>, "m": <message fields>}``.
Decoding checks size, envelope, version and type, then validates the fields with pydantic;
anything wrong raises :class:`~schemas.errors.DecodeError` and nothing else.
"""

from __future__ import annotations

from typing import TypeVar

import msgpack
from pydantic import ValidationError

from schemas.errors import DecodeError
from schemas.messages import Message

SCHEMA_VERSION = 1

M = TypeVar("M", bound=Message)


def encode(msg: Message) -> bytes:
    """Serialise a message to its wire bytes."""
    body = msg.model_dump(mode="python", round_trip=True)
    return msgpack.packb({"v": SCHEMA_VERSION, "t": type(msg).__name__, "m": body},
                         use_bin_type=True)


def decode(key: str, payload: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Parse wire bytes received on ``key`` into a ``cls`` message.

    Raises:
        DecodeError: oversized, truncated or non-msgpack payload, wrong envelope, schema
            version or message type, or a field that fails validation (wrong type, NaN,
            out of range, missing, unknown). The message names the key, the field and why.
    """
    size = len(payload)
    if size > cls.MAX_BYTES:
        raise DecodeError(key, "<payload>", f"{size} bytes exceeds the {cls.MAX_BYTES} limit "
                                            f"for {cls.__name__}")
    try:
        envelope = msgpack.unpackb(payload, raw=False, strict_map_key=True,
                                   max_bin_len=cls.MAX_BYTES, max_str_len=1 << 16,
                                   max_array_len=1 << 16, max_map_len=1 << 10)
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        # ExtraData, FormatError, StackError and truncation all land here.
        raise DecodeError(key, "<payload>", f"not a msgpack message ({exc.__class__.__name__}: "
                                            f"{exc})") from None
    if not isinstance(envelope, dict) or set(envelope) != {"v", "t", "m"}:
        raise DecodeError(key, "<payload>", "expected a map with keys v, t, m")
    if envelope["v"] != SCHEMA_VERSION:
        raise DecodeError(key, "v", f"schema version {envelope['v']!r}, this build reads "
                                    f"{SCHEMA_VERSION}")
    if envelope["t"] != cls.__name__:
        raise DecodeError(key, "t", f"message type {envelope['t']!r}, expected {cls.__name__}")
    if not isinstance(envelope["m"], dict):
        raise DecodeError(key, "m", "expected a map of fields")
    try:
        return cls.model_validate(envelope["m"])
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        field = ".".join(str(p) for p in err["loc"]) or "<message>"
        more = f" (+{exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise DecodeError(key, field, f"{err['msg']}{more}") from None
