"""``padland view``: the live bus in Foxglove, through the Foxglove SDK's WebSocket server.

The channels are those of a recording (:mod:`services.recorder.channels`), so a layout made on a
recording works live. Zenoh's callback only queues; one thread converts and logs. The queue is
bounded and keeps the newest samples: a slow link drops, it never stalls the bus.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

import foxglove
import zenoh

from schemas import keys
from services.recorder.channels import NotPadlandError, to_channels

log = logging.getLogger("padland.view")
QUEUE_DEPTH = 64


def serve(session: zenoh.Session, vehicle: str, host: str, port: int, image_format: str,
          stop: threading.Event, ready: threading.Event) -> int:
    """Serve until ``stop`` is set; ``ready`` is set once the server listens.

    Raises:
        OSError: if the server cannot listen on host:port.
    """
    try:
        server = foxglove.start_server(name=f"padland {vehicle}", host=host, port=port)
    except RuntimeError as exc:  # the SDK reports a busy port as a RuntimeError
        raise OSError(f"cannot serve on {host}:{port}: {exc}") from exc
    samples: queue.Queue[tuple[str, bytes, int]] = queue.Queue(QUEUE_DEPTH)
    channels: dict[str, Any] = {}
    dropped = 0

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal dropped
        item = (str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
        try:
            samples.put_nowait(item)
        except queue.Full:
            dropped += 1

    sub = session.declare_subscriber(f"{keys.ROOT}/{vehicle}/**", on_sample)
    log.info("serving %s on ws://%s:%d", vehicle, host, server.port)
    print(f"padland view: open ws://{host}:{server.port} in Foxglove", flush=True)
    ready.set()
    try:
        while not stop.is_set():
            try:
                key, payload, log_time_ns = samples.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                converted = to_channels(key, payload, vehicle, image_format)
            except NotPadlandError:
                continue
            for m in converted:
                channel = channels.get(m.topic)
                if channel is None:
                    schema = foxglove.Schema(name=m.schema_name, encoding=m.schema_encoding,
                                             data=m.schema_data) if m.schema_name else None
                    channel = channels[m.topic] = foxglove.Channel(
                        m.topic, schema=schema, message_encoding=m.message_encoding)
                channel.log(m.data, log_time=log_time_ns)
    finally:
        sub.undeclare()
        server.stop()
        if dropped:
            log.warning("%d samples dropped (the view could not keep up)", dropped)
    return 0
