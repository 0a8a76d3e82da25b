"""Recording the bus: every sample of ``padland/<vehicle>/**`` into one MCAP file.

Zenoh's callback only queues the bytes; one writer thread converts and writes, so a slow disk
never blocks the bus. The queue is bounded in bytes, not samples: a loaded machine can leave the
writer seconds behind a lockstep sim that runs faster than real time (measured: 319 samples past
a 512-sample queue on CI), and a whole landing's raw frames fit. A sample that does not fit is
counted as dropped.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from schemas import keys
from services.recorder.mcap_file import McapRecording

log = logging.getLogger("padland.record")

QUEUE_MAX_BYTES = 1 << 30  # payload bytes waiting for the writer (a 640x480 frame: 0.9 MB)


class Recorder:
    """Records one vehicle's bus until :meth:`close`; usable as a context manager.

    Args:
        session: an open Zenoh session (owned by the caller).
        vehicle: whose keys to record.
        path: the MCAP file to write.
        image_format: frames as ``raw``, ``png`` or ``jpeg``.
    """

    def __init__(self, session: zenoh.Session, vehicle: str, path: Path,
                 image_format: str = "raw") -> None:
        keys.key(vehicle, "x", "x")  # validates the vehicle id
        self.path = path
        self.dropped = 0
        self.max_queued_bytes = 0  # the high-water mark, to see how far behind the writer fell
        self._queued_bytes = 0
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        self._file = McapRecording.create(path, vehicle, image_format)
        self._queue: queue.Queue[tuple[str, bytes, int] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._write_loop, name="recorder", daemon=True)
        self._thread.start()
        self._sub: Any = session.declare_subscriber(f"{keys.ROOT}/{vehicle}/**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        with self._lock:
            if self._queued_bytes + len(payload) > QUEUE_MAX_BYTES:
                self.dropped += 1
                return
            self._queued_bytes += len(payload)
            self.max_queued_bytes = max(self.max_queued_bytes, self._queued_bytes)
        self._queue.put_nowait((str(sample.key_expr), payload, time.time_ns()))

    def _write_loop(self) -> None:
        try:
            while (item := self._queue.get()) is not None:
                self._file.add(*item)
                with self._lock:
                    self._queued_bytes -= len(item[1])
        except BaseException as exc:
            self.error = exc  # re-raised by close(); samples queued meanwhile are dropped
            self._sub.undeclare()
            raise

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return dict(self._file.counts)

    def close(self) -> None:
        """Stop subscribing, write what is queued, finish the file.

        Raises:
            RuntimeError: if the writer failed (the file holds what was written before).
        """
        if self.error is None:
            self._sub.undeclare()
            self._queue.put(None)  # the writer is alive: it takes from the queue
        self._thread.join()
        self._file.close()
        if self.error is not None:
            raise RuntimeError(f"recording {self.path} failed: {self.error!r}") from self.error
        if self.dropped or self._file.rejected:
            log.warning("recording %s: %d samples dropped (writer too slow), %d not padland "
                        "messages", self.path, self.dropped, self._file.rejected)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
