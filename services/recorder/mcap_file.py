"""The MCAP file of a recording: writing bus samples, reading them back.

A channel per bus key, named by the key. Frames are Foxglove images (protobuf), every other
padland message is JSON with its pydantic JSON schema (``padland.<Type>``); the derived Foxglove
channels of :mod:`services.recorder.foxglove_msgs` are protobuf. Compression: zstd chunks.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory

from services.recorder.channels import JSON, NotPadlandError, to_channels

PROFILE = ""  # no ROS profile: plain JSON and protobuf channels
LIBRARY = "padland"
FRAME_TOPIC_SUFFIX = "/camera/frame"

class RecordingError(ValueError):
    """A file is not a readable padland recording; the message says which file and why."""


class McapRecording:
    """Writes bus samples to an MCAP file. Not thread-safe: one writer thread calls :meth:`add`.

    Args:
        stream: an open binary file; closed by :meth:`close`.
        vehicle: the vehicle id (frame names of the 3-D output).
        image_format: ``raw`` (RawImage), ``png`` or ``jpeg`` (CompressedImage) for frames.
    """

    def __init__(self, stream: BinaryIO, vehicle: str, image_format: str = "raw") -> None:
        self._stream = stream
        self._vehicle = vehicle
        self._image_format = image_format
        self._writer = Writer(stream, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: Counter[str] = Counter()
        self.rejected = 0

    @classmethod
    def create(cls, path: Path, vehicle: str, image_format: str = "raw") -> McapRecording:
        """Open ``path`` for writing (parents created)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        return cls(path.open("wb"), vehicle, image_format)

    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(name=name, encoding=encoding,
                                                               data=data)
        return self._schemas[name]

    def _channel_id(self, topic: str, schema_name: str, schema_encoding: str, data: bytes,
                    message_encoding: str) -> int:
        if topic not in self._channels:
            schema_id = self._schema_id(schema_name, schema_encoding, data) if schema_name else 0
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=message_encoding, schema_id=schema_id)
        return self._channels[topic]

    def _write(self, topic: str, channel_id: int, data: bytes, log_time_ns: int,
               publish_time_ns: int) -> None:
        self._writer.add_message(channel_id, log_time=log_time_ns, data=data,
                                 publish_time=publish_time_ns)
        self.counts[topic] += 1

    def add(self, key: str, payload: bytes, log_time_ns: int) -> None:
        """Record one sample received on ``key`` at wall time ``log_time_ns``.

        A payload that is not a padland message is counted in ``rejected`` and skipped.
        """
        try:
            converted = to_channels(key, payload, self._vehicle, self._image_format)
        except NotPadlandError:
            self.rejected += 1
            return
        for m in converted:
            channel = self._channel_id(m.topic, m.schema_name, m.schema_encoding, m.schema_data,
                                       m.message_encoding)
            self._write(m.topic, channel, m.data, log_time_ns, m.publish_time_ns or log_time_ns)

    def close(self) -> None:
        """Write the summary section and close the file."""
        self._writer.finish()
        self._stream.close()


@dataclass(frozen=True)
class Recorded:
    """One message read back: its topic, schema name, times [ns] and decoded content.

    ``message`` is a dict for JSON channels and a protobuf message for Foxglove channels.
    """

    topic: str
    schema: str
    log_time_ns: int
    publish_time_ns: int
    message: Any


def read(path: Path, topics: Iterable[str] | None = None) -> Iterator[Recorded]:
    """The messages of a recording in log-time order, decoded (optionally only some topics).

    Raises:
        RecordingError: if the file cannot be read as MCAP.
    """
    decoders = DecoderFactory()
    cache: dict[int, Any] = {}
    wanted = None if topics is None else list(topics)
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages(topics=wanted,
                                                                 log_time_order=True):
                if channel.message_encoding == JSON:
                    content = json.loads(message.data)
                else:
                    if channel.id not in cache:
                        cache[channel.id] = decoders.decoder_for(channel.message_encoding,
                                                                 schema)
                    content = cache[channel.id](message.data)
                yield Recorded(channel.topic, schema.name if schema else "", message.log_time,
                               message.publish_time, content)
    except (OSError, McapError, ValueError) as exc:
        raise RecordingError(f"{path}: not a readable MCAP recording ({exc})") from exc


def channel_counts(path: Path) -> dict[str, int]:
    """Messages per topic, from the file's summary section.

    Raises:
        RecordingError: if the file cannot be read as MCAP or has no summary.
    """
    try:
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
    except (OSError, McapError, ValueError) as exc:
        raise RecordingError(f"{path}: not a readable MCAP recording ({exc})") from exc
    if summary is None or summary.statistics is None:
        raise RecordingError(f"{path}: no summary section (was the recording closed?)")
    return {summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()}


def frame_topics(path: Path) -> list[str]:
    """Topics of recorded camera frames.

    Raises:
        RecordingError: if the file cannot be read.
    """
    return sorted(t for t in channel_counts(path) if t.endswith(FRAME_TOPIC_SUFFIX))
