"""Detector shell: newest frame in, one observation out."""

from __future__ import annotations

import threading

import zenoh

from schemas import Frame, Observation, keys
from services.assets import DEFAULT_PAD_PATH, load_pad
from services.detector.detector import Detection, DetectorParams, PadDetector
from services.detector.geometry import PlausibilityLimits
from services.detector.settings import DetectorSettings
from services.runtime import (
    Bus,
    BusSettings,
    start_service,
    zenoh_config,
)

EXIT_TEMPLATE_ERROR = 2


def params_from(settings: DetectorSettings) -> DetectorParams:
    """The core's parameters from the service settings."""
    return DetectorParams(
        method=settings.method, ratio=settings.ratio, min_matches=settings.min_matches,
        min_inliers=settings.min_inliers, ransac_reproj_px=settings.ransac_reproj_px,
        max_features=settings.max_features,
        sift_contrast_threshold=settings.sift_contrast_threshold,
        robust_method=settings.robust_method,
        limits=PlausibilityLimits(min_area_frac=settings.min_area_frac,
                                  max_area_frac=settings.max_area_frac,
                                  max_aspect=settings.max_aspect))


def observation(bus: Bus, frame: Frame, det: Detection, method: str) -> Observation:
    """The wire message for one detection, stamped like its frame."""
    header = bus.header(frame.header.stamp_ns, frame.header.source_wall_ns)
    common = dict(header=header, detector=method, image_width_px=frame.width_px,
                  image_height_px=frame.height_px, matches=det.matches, inliers=det.inliers)
    if not det.valid:
        return Observation(valid=False, reason=det.reason[:200], **common)
    assert det.corners_px is not None and det.centroid_px is not None
    return Observation(
        valid=True, centroid_px=(float(det.centroid_px[0]), float(det.centroid_px[1])),
        width_px=float(det.width_px), height_px=float(det.height_px),  # type: ignore[arg-type]
        theta_rad=float(det.theta_rad),  # type: ignore[arg-type]
        corners_px=tuple((float(x), float(y)) for x, y in det.corners_px),  # type: ignore[arg-type]
        **common)


def run(session: zenoh.Session, bus_settings: BusSettings, settings: DetectorSettings,
        detector: PadDetector, stop: threading.Event) -> int:
    """Detect until stopped."""
    with Bus(session, bus_settings, "detector", stop) as bus:
        bus.subscribe(keys.FRAME, Frame, depth=1)
        observations = bus.publisher(keys.OBSERVATION, Observation)
        bus.announce()
        while (got := bus.receive()) is not None:
            frame: Frame = got.message
            det = detector.detect(frame.image())
            observations.put(observation(bus, frame, det, settings.method))
            bus.counters.count("valid", int(det.valid))
    return 0


def main() -> int:
    """Entry point of ``python -m services.detector``."""
    settings, bus_settings, log, stop = start_service("detector", DetectorSettings)
    try:
        template = load_pad(settings.template_path or DEFAULT_PAD_PATH)
        detector = PadDetector(template, params_from(settings))
    except (OSError, ValueError) as exc:
        log.error("cannot use the pad template: %s", exc)
        return EXIT_TEMPLATE_ERROR
    with zenoh.open(zenoh_config(bus_settings)) as session:
        return run(session, bus_settings, settings, detector, stop)


if __name__ == "__main__":
    raise SystemExit(main())
