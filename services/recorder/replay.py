"""Replay: recorded frames (and telemetry) back on the bus, in place of the camera or the sim.

Sources: a padland MCAP recording, a video file or a folder of images (through the camera
service's own sources). Frames keep their recorded stamps; a ``sim/clock`` tick with each
frame's stamp lets services on ``PADLAND_CLOCK=sim`` follow recorded time. Pacing: the recorded
rate (times ``speed``), or ``detector``: the next frame goes out once the detector published
the observation of the previous one (or after ``answer_timeout_s``), so nothing is dropped
however slow the detector is.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from schemas import (
    CameraIntrinsics,
    Clock,
    DecodeError,
    Frame,
    Header,
    Observation,
    ServiceStatus,
    Telemetry,
    decode,
    keys,
)
from services.recorder.foxglove_msgs import frame_from_image
from services.recorder.mcap_file import FRAME_TOPIC_SUFFIX, RecordingError, frame_topics, read
from services.runtime import Bus

log = logging.getLogger("padland.replay")

NS_PER_S = 1_000_000_000
ANSWER_TIMEOUT_S = 10.0  # [s] wall time the detector gets per frame with pace=detector


@dataclass(frozen=True)
class ReplayItem:
    """One message to publish at recorded stamp ``stamp_ns``: a frame or telemetry."""

    stamp_ns: int
    message: Frame | Telemetry


def _intrinsics(calibration: object) -> CameraIntrinsics:
    k = list(calibration.K)  # type: ignore[attr-defined]
    dist = tuple(float(v) for v in calibration.D)  # type: ignore[attr-defined]
    return CameraIntrinsics(fx_px=k[0], fy_px=k[4], cx_px=k[2], cy_px=k[5],
                            distortion=dist if any(dist) else ())


def mcap_items(path: Path, vehicle: str, telemetry: bool, start_s: float = 0.0,
               duration_s: float | None = None) -> Iterator[ReplayItem]:
    """Frames (and optionally telemetry) of a recording, in stamp order, within a window.

    ``start_s`` and ``duration_s`` count from the first frame's stamp.

    Raises:
        RecordingError: if the file has no frames or cannot be read.
    """
    topics = frame_topics(path)
    if not topics:
        raise RecordingError(f"{path}: no camera frames recorded (no *{FRAME_TOPIC_SUFFIX})")
    frame_topic = topics[0]
    calibration_topic = f"{frame_topic}/calibration"
    wanted = [frame_topic, calibration_topic]
    if telemetry:
        wanted.append(frame_topic.removesuffix(FRAME_TOPIC_SUFFIX) + "/gateway/telemetry")
    first_ns: int | None = None
    # A frame and its calibration share a log time, in either order: matched by stamp.
    images: dict[int, object] = {}
    calibrations: dict[int, CameraIntrinsics] = {}
    pending: list[tuple[int, int, ReplayItem]] = []  # stamp-ordered: log order may differ
    order = 0

    def window(stamp_ns: int) -> int:
        """-1 before the window, 0 inside, 1 after."""
        if first_ns is None:
            return 0
        rel_s = (stamp_ns - first_ns) / NS_PER_S
        if rel_s < start_s:
            return -1
        return 1 if duration_s is not None and rel_s > start_s + duration_s else 0

    for rec in read(path, wanted):
        item = None
        if rec.topic in (frame_topic, calibration_topic):
            stamp = rec.message.timestamp.ToNanoseconds()
            first_ns = stamp if first_ns is None else first_ns
            where = window(stamp)
            if where > 0:
                break
            if where < 0:
                continue
            if rec.topic == frame_topic:
                images[stamp] = rec.message
            else:
                calibrations[stamp] = _intrinsics(rec.message)
            if stamp in images and stamp in calibrations:
                frame = frame_from_image(images.pop(stamp), Header(vehicle=vehicle,
                                                                   stamp_ns=stamp),
                                         calibrations.pop(stamp))
                item = ReplayItem(stamp, frame)
        else:
            msg = Telemetry.model_validate(rec.message)
            if first_ns is None or window(msg.header.stamp_ns) != 0:
                continue
            msg.header.vehicle = vehicle
            item = ReplayItem(msg.header.stamp_ns, msg)
        if item is None:
            continue
        heapq.heappush(pending, (item.stamp_ns, order, item))
        order += 1
        while len(pending) > 8:  # the recording is nearly stamp-ordered: a short reorder window
            yield heapq.heappop(pending)[2]
    while pending:
        yield heapq.heappop(pending)[2]


def image_items(spec: str, vehicle: str, rate_hz: float | None, hfov_rad: float,
                distortion: tuple[float, ...] = ()) -> Iterator[ReplayItem]:
    """Frames of a video file or an image folder, stamped at the source's (or given) rate.

    The camera: ideal, of ``hfov_rad``, with the lens ``distortion`` (OpenCV's coefficients).

    Raises:
        services.camera.sources.SourceError: if the source cannot be opened or read.
    """
    from services.camera.sources import open_source  # the camera's sources, one place

    source = open_source(spec)
    period_ns = int(NS_PER_S / (rate_hz or source.rate_hz or 10.0))
    intrinsics = None
    try:
        for i, image in enumerate(source.frames()):
            image = np.ascontiguousarray(image)
            if intrinsics is None:
                intrinsics = CameraIntrinsics.from_hfov(
                    image.shape[1], image.shape[0], hfov_rad).model_copy(
                    update={"distortion": tuple(distortion)})
            stamp = i * period_ns
            yield ReplayItem(stamp, Frame.from_image(Header(vehicle=vehicle, stamp_ns=stamp),
                                                     image, intrinsics))
    finally:
        source.close()


def looped(make: Callable[[], Iterator[ReplayItem]], gap_ns: int) -> Iterator[ReplayItem]:
    """``make()``'s items again and again, each pass stamped after the last (``gap_ns`` later).

    Stamps keep increasing, so trackers and controllers see one long flight, not a time jump.
    """
    offset = 0
    while True:
        last = None
        for item in make():
            last = item.stamp_ns + offset
            msg = item.message.model_copy(deep=False)
            msg.header = msg.header.model_copy(update={"stamp_ns": last})
            yield ReplayItem(last, msg)
        if last is None:
            return
        offset = last + gap_ns


@dataclass
class ReplayResult:
    """What a replay did."""

    frames: int = 0
    telemetry: int = 0
    answered: int = 0  # frames whose observation came back (pace=detector)
    unanswered: int = 0


def replay(bus: Bus, items: Iterator[ReplayItem], pace: str = "recorded", speed: float = 1.0,
           clock: bool = True, answer_timeout_s: float = ANSWER_TIMEOUT_S,
           stamps: Any = None) -> ReplayResult:
    """Publish ``items`` on ``bus`` until they end or ``bus.stop`` is set.

    Args:
        bus: the replay's bus (declares the frame, telemetry and clock publishers).
        items: what to publish, in stamp order.
        pace: ``recorded`` (stamp differences / ``speed``, wall time) or ``detector``.
        speed: rate multiplier for ``recorded``.
        clock: also tick ``sim/clock`` with each item's stamp.
        stamps: the bus's clock, if it is the replay's own time (``ReplayTime``): set to each
            item's stamp before it is published.
        answer_timeout_s: ``detector``: wall time to wait for each frame's observation.
    """
    frames = bus.publisher(keys.FRAME, Frame)
    telemetry = bus.publisher(keys.TELEMETRY, Telemetry)
    ticks = bus.publisher(keys.SIM_CLOCK, Clock) if clock else None
    answers = bus.subscribe(keys.OBSERVATION, Observation, depth=64) if pace == "detector" \
        else None
    bus.announce()
    items = iter(items)
    first = next(items, None)
    last_tick_ns: int | None = None
    if answers is not None and first is not None:
        if ticks is not None:
            # The first tick goes out before the first frame, and the frame only once the
            # detector's clock has taken it: ticks and frames travel on different keys and may
            # be delivered in either order, and a frame seconds ahead of a clock that has not
            # ticked yet (a replay from --start) is refused as a time jump.
            if stamps is not None:
                stamps.ns = first.stamp_ns
            ticks.put(Clock(header=bus.header(first.stamp_ns)))
            last_tick_ns = first.stamp_ns
        _wait_detector_status(bus, last_tick_ns, answer_timeout_s)
    result = ReplayResult()
    wall0, stamp0 = time.monotonic(), None
    for item in itertools.chain(() if first is None else (first,), items):
        if bus.stop.is_set():
            break
        stamp0 = item.stamp_ns if stamp0 is None else stamp0
        if pace == "recorded":
            due = wall0 + (item.stamp_ns - stamp0) / NS_PER_S / speed
            if bus.stop.wait(max(0.0, due - time.monotonic())):
                break
        if stamps is not None:
            stamps.ns = item.stamp_ns  # the bus clock ``bus`` was built with
        if ticks is not None and (last_tick_ns is None or item.stamp_ns > last_tick_ns):
            # One tick per instant: a frame and telemetry may share a stamp (the sim sends the
            # pose at each frame's instant), and a tick not ahead of the clock is a replay.
            ticks.put(Clock(header=bus.header(item.stamp_ns)))
            last_tick_ns = item.stamp_ns
        # Re-published by this process, for this deployment's vehicle, with the recorded stamp
        # (the services refuse another vehicle's messages and a recorded publisher's session).
        msg = item.message.model_copy(update={"header": bus.header(item.stamp_ns,
                                                                   time.time_ns())})
        if isinstance(msg, Telemetry):
            telemetry.put(msg)
            result.telemetry += 1
            continue
        frames.put(msg)
        result.frames += 1
        if answers is not None:
            if _answered(bus, item.stamp_ns, answer_timeout_s):
                result.answered += 1
            elif not bus.stop.is_set():
                result.unanswered += 1
                log.warning("no observation for the frame at %.3f s within %.0f s",
                            item.stamp_ns / NS_PER_S, answer_timeout_s)
    return result


def _wait_detector_status(bus: Bus, clock_ns: int | None, timeout_s: float) -> None:
    """Wait for a detector status, stamped ``clock_ns`` if given (its sim clock took that tick).

    Its arrival also shows that the route to the observation subscription, declared before
    this one on the same session, is there: the detector's answer to the first frame could
    otherwise reach the router before that subscription does, and be lost. A raw subscriber,
    because the bus would refuse the detector's statuses stamped with its clock before the
    tick as a time jump from the replay's own time.
    """
    seen = threading.Event()
    key = keys.status_key(bus.vehicle, "detector")

    def on_status(sample: zenoh.Sample) -> None:
        try:
            status = decode(key, sample.payload.to_bytes(), ServiceStatus)
        except DecodeError:
            return
        if status.header.vehicle == bus.vehicle and (
                clock_ns is None or status.header.stamp_ns == clock_ns):
            seen.set()

    sub = bus.session.declare_subscriber(key, on_status)
    try:
        deadline = time.monotonic() + timeout_s
        while not seen.wait(0.05):
            if bus.stop.is_set():
                return
            if time.monotonic() > deadline:
                log.warning("no detector status%s within %.0f s: going on", "" if clock_ns is None
                            else f" on the replay's clock ({clock_ns / NS_PER_S:.3f} s)",
                            timeout_s)
                return
    finally:
        sub.undeclare()


def _answered(bus: Bus, stamp_ns: int, timeout_s: float) -> bool:
    """Wait until the observation of the frame stamped ``stamp_ns`` arrives (or timeout)."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        got = bus.receive(timeout_s=left)
        if got is None:
            return False
        if isinstance(got.message, Observation) and got.message.header.stamp_ns == stamp_ns:
            return True
    return False


def wait_for_service(session: zenoh.Session, vehicle: str, service: str, timeout_s: float,
                     stop: threading.Event) -> bool:
    """Block until ``service``'s liveliness token is seen; False on timeout or stop."""
    seen = threading.Event()
    sub = session.liveliness().declare_subscriber(
        keys.alive_key(vehicle, service),
        lambda s: seen.set() if s.kind == zenoh.SampleKind.PUT else None, history=True)
    try:
        deadline = time.monotonic() + timeout_s
        while not seen.wait(0.1):
            if stop.is_set() or time.monotonic() > deadline:
                return False
        return True
    finally:
        sub.undeclare()
