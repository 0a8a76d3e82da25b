"""Camera shell: open the source, stamp each image at capture, publish it as a Frame."""

from __future__ import annotations

import logging
import threading
import time

import cv2
import zenoh

from schemas import CameraIntrinsics, Frame, keys
from services.camera.settings import CameraSettings
from services.camera.sources import FrameSource, SourceError, open_source
from services.runtime import (
    Bus,
    BusSettings,
    open_session,
    start_service,
)

log = logging.getLogger("padland.camera")
EXIT_SOURCE_ERROR = 1


def intrinsics_for(settings: CameraSettings, width_px: int, height_px: int) -> CameraIntrinsics:
    """Explicit intrinsics if configured, else an ideal camera of the configured FOV.

    Either way with the configured lens distortion.
    """
    if settings.fx_px is not None:
        k = CameraIntrinsics(fx_px=settings.fx_px, fy_px=settings.fy_px,  # type: ignore[arg-type]
                             cx_px=settings.cx_px, cy_px=settings.cy_px)  # type: ignore[arg-type]
    else:
        k = CameraIntrinsics.from_hfov(width_px, height_px, settings.hfov_rad)
    return k.model_copy(update={"distortion": tuple(settings.distortion)})


def run(session: zenoh.Session, bus_settings: BusSettings, settings: CameraSettings,
        source: FrameSource, stop: threading.Event) -> int:
    """Publish the source's frames until it ends or ``stop`` is set."""
    rate_hz = settings.rate_hz or source.rate_hz
    period_s = 1.0 / rate_hz if rate_hz else 0.0
    log.info("publishing at %s", f"{rate_hz:.2f} Hz" if rate_hz else "the source's pace")
    with Bus(session, bus_settings, "camera", stop) as bus:
        frames = bus.publisher(keys.FRAME, Frame)
        bus.announce()
        intrinsics = None
        next_due = time.monotonic()
        for image in source.frames():
            stamp_ns = bus.clock.now_ns()  # at capture
            if settings.encoding == "mono8":
                image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            if intrinsics is None:
                intrinsics = intrinsics_for(settings, image.shape[1], image.shape[0])
            frames.put(Frame.from_image(bus.header(stamp_ns, time.time_ns()), image, intrinsics,
                                        settings.jpeg_quality))
            if period_s:
                next_due += period_s
                # Waiting on the stop event paces the source and still reacts to SIGTERM at once.
                if stop.wait(max(0.0, next_due - time.monotonic())):
                    break
                next_due = max(next_due, time.monotonic() - period_s)  # no burst after a stall
            elif stop.is_set():
                break
    return 0


def main() -> int:
    """Entry point of ``python -m services.camera``."""
    settings, bus_settings, log_, stop = start_service("camera", CameraSettings)
    try:
        source = open_source(settings.source, settings.loop, settings.max_read_failures)
    except SourceError as exc:
        log_.error("%s", exc)
        return EXIT_SOURCE_ERROR
    try:
        with open_session(bus_settings) as session:
            return run(session, bus_settings, settings, source, stop)
    except SourceError as exc:
        log_.error("%s", exc)
        return EXIT_SOURCE_ERROR
    finally:
        source.close()


if __name__ == "__main__":
    raise SystemExit(main())
