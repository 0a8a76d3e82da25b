"""Detector shell: newest frame in, one observation out; the tracker's state as the prior."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import zenoh

from schemas import Frame, Observation, Telemetry, TrackState, TrackStatus, keys
from services.assets import DEFAULT_PAD_PATH, load_pad
from services.detector.backends import (
    AutoBackend,
    Backend,
    BackendParams,
    Prior,
    Sides,
    expected_sides_px,
    make_backend,
    prior_from_state,
)
from services.detector.background import BackgroundAcquisition
from services.detector.detector import Detection, DetectorParams
from services.detector.geometry import PlausibilityLimits
from services.detector.lens import Lenses, detect_frame
from services.detector.settings import DetectorSettings
from services.runtime import (
    Bus,
    BusSettings,
    lockstep_behind,
    lockstep_instant_ns,
    open_session,
    start_service,
)

log = logging.getLogger("padland.detector")

EXIT_TEMPLATE_ERROR = 2
NS_PER_S = 1e9
MIN_BOUNDING_HEIGHT_M = 0.1  # [m] below this (on the ground) the height bounds no pad size


def params_from(settings: DetectorSettings) -> BackendParams:
    """The core's parameters from the service settings."""
    feature = DetectorParams(
        method=settings.method, ratio=settings.ratio, min_matches=settings.min_matches,
        min_inliers=settings.min_inliers, ransac_reproj_px=settings.ransac_reproj_px,
        max_features=settings.max_features,
        sift_contrast_threshold=settings.sift_contrast_threshold,
        robust_method=settings.robust_method, norm=settings.norm, matcher=settings.matcher,
        template_max_side_px=settings.template_max_side_px,
        limits=PlausibilityLimits(min_area_frac=settings.min_area_frac,
                                  max_area_frac=settings.max_area_frac,
                                  max_aspect=settings.max_aspect,
                                  min_interior_angle_deg=settings.min_interior_angle_deg))
    return BackendParams(
        feature=feature, roi_margin_frac=settings.roi_margin_frac,
        track_pad_px=settings.track_pad_px,
        direct_min_correlation=settings.direct_min_correlation,
        global_min_correlation=settings.global_min_correlation,
        fiducial_dictionary=settings.fiducial_dictionary, fiducial_ids=settings.fiducial_ids)


def observation(bus: Bus, frame: Frame, det: Detection, detector: str) -> Observation:
    """The wire message for one detection, stamped like its frame."""
    header = bus.header(frame.header.stamp_ns, frame.header.source_wall_ns)
    common = dict(header=header, detector=detector, image_width_px=frame.width_px,
                  image_height_px=frame.height_px, matches=det.matches, inliers=det.inliers,
                  intrinsics=frame.intrinsics)
    if not det.valid:
        return Observation(valid=False, reason=det.reason[:200], **common)
    assert det.corners_px is not None and det.centroid_px is not None
    return Observation(
        valid=True, centroid_px=(float(det.centroid_px[0]), float(det.centroid_px[1])),
        width_px=float(det.width_px), height_px=float(det.height_px),  # type: ignore[arg-type]
        theta_rad=float(det.theta_rad),  # type: ignore[arg-type]
        corners_px=tuple((float(x), float(y)) for x, y in det.corners_px),  # type: ignore[arg-type]
        **common)


def prior_for(state: TrackState | None, frame: Frame, max_age_s: float) -> Prior | None:
    """The tracker's prediction for ``frame``, or None without a fresh, tracking state."""
    if state is None or state.status is not TrackStatus.TRACKING:
        return None
    if (state.image_width_px, state.image_height_px) != (frame.width_px, frame.height_px):
        return None
    dt_s = (frame.header.stamp_ns - state.header.stamp_ns) / NS_PER_S
    if not -max_age_s <= dt_s <= max_age_s:
        return None
    return prior_from_state(state.x, dt_s)


def sides_for(telemetry: Telemetry | None, frame: Frame, settings: DetectorSettings
              ) -> Sides | None:
    """The pad sides [px] the vehicle's height allows in ``frame``; None if unknown.

    The height is the rangefinder's reading when there is one (it sees a raised pad), else the
    autopilot's height; none without a pad size or fresh telemetry, or below 0.1 m.
    """
    if telemetry is None or settings.pad_size_m is None:
        return None
    if abs(frame.header.stamp_ns - telemetry.header.stamp_ns) / NS_PER_S \
            > settings.telemetry_max_age_s:
        return None
    height_m = (telemetry.rangefinder_m if telemetry.rangefinder_m is not None
                else telemetry.height_agl_m)
    if not height_m >= MIN_BOUNDING_HEIGHT_M:
        return None
    k = frame.intrinsics
    return expected_sides_px(height_m, k.fx_px, k.fy_px, settings.pad_size_m, settings.side_band)


def run(session: zenoh.Session, bus_settings: BusSettings, settings: DetectorSettings,
        backend: Backend, stop: threading.Event) -> int:
    """Detect until stopped."""
    background = (BackgroundAcquisition(backend) if settings.background_acquisition
                  and isinstance(backend, AutoBackend) else None)
    try:
        return _run(session, bus_settings, settings, background or backend, stop)
    finally:
        if background is not None:
            background.close()


def _run(session: zenoh.Session, bus_settings: BusSettings, settings: DetectorSettings,
         backend: Backend | BackgroundAcquisition, stop: threading.Event) -> int:
    with Bus(session, bus_settings, "detector", stop) as bus:
        frames = bus.subscribe(keys.FRAME, Frame, depth=1)
        states = bus.subscribe(keys.TRACK_STATE, TrackState, depth=1)
        bus.subscribe(keys.TELEMETRY, Telemetry, depth=1)
        observations = bus.publisher(keys.OBSERVATION, Observation)
        bus.announce()
        state: TrackState | None = None
        telemetry: Telemetry | None = None
        name = f"{backend.name}/{settings.method}" if backend.name == "feature" else backend.name
        last_obs_ns: int | None = None  # stamp of the newest observation published
        lenses = Lenses()
        # False after a wait for the tracker (the gateway's telemetry) timed out, until heard
        tracker_heard = telemetry_heard = True

        def take(received: Any) -> None:
            nonlocal state, tracker_heard, telemetry, telemetry_heard
            if received.subscription is states:
                state, tracker_heard = received.message, True
            else:
                telemetry, telemetry_heard = received.message, True

        while (got := bus.receive()) is not None:
            if got.subscription is not frames:
                take(got)
                continue
            frame: Frame = got.message
            # The prior for this frame is the state derived from the previous observation. Take
            # what else has arrived (a newer frame supersedes this one) and, in lockstep
            # (prior_wait_s > 0), if that state has not come yet, wait for it briefly: otherwise
            # the prior, hence the detection, would depend on how the bus happened to order two
            # streams and the run would not repeat. A silent tracker costs one wait, not one per
            # frame. In real time nothing waits: the newest state is the prior. Likewise, in
            # lockstep (telemetry_wait_s > 0), the telemetry of the frame's instant, which bounds
            # the pad's size (as the controller waits for it).
            t0 = time.monotonic()
            while True:
                waits = []
                if (settings.prior_wait_s > 0 and tracker_heard and last_obs_ns is not None
                        and (state is None or state.header.stamp_ns < last_obs_ns)):
                    waits.append((t0 + settings.prior_wait_s, "prior"))
                # The telemetry of the frame's instant, once the frame's clock tick has come.
                clock_ns, stamp_ns = bus.clock.now_ns(), frame.header.stamp_ns
                tick_due = lockstep_instant_ns(clock_ns, stamp_ns) is None
                if settings.telemetry_wait_s > 0 and telemetry_heard and lockstep_behind(
                        None if telemetry is None else telemetry.header.stamp_ns, clock_ns,
                        stamp_ns):
                    waits.append((t0 + settings.telemetry_wait_s, "telemetry"))
                left = min(d for d, _ in waits) - time.monotonic() if waits else 0.0
                if (more := bus.receive(timeout_s=max(left, 0.0), until=(  # or on the tick
                        lambda s=stamp_ns: lockstep_instant_ns(bus.clock.now_ns(), s)
                        is not None) if waits and tick_due else None)) is None:
                    if not waits or bus.stop.is_set():
                        break
                    now = time.monotonic()
                    for d, what in waits:
                        if d <= now:  # this wait ran out: no more waiting for it until heard
                            bus.counters.count(f"{what}_wait_timeouts")
                            if what == "prior":
                                tracker_heard = False
                            else:
                                telemetry_heard = False
                                log.warning(
                                    "no telemetry of the frame at %.3f s within %.1f s (clock "
                                    "%.3f s): going on with %s", frame.header.stamp_ns / NS_PER_S,
                                    settings.telemetry_wait_s, clock_ns / NS_PER_S,
                                    "none" if telemetry is None else
                                    f"{telemetry.header.stamp_ns / NS_PER_S:.3f} s")
                    continue
                if more.subscription is frames:
                    frame = more.message
                else:
                    take(more)
            if bus.stop.is_set():
                break
            det = detect_frame(backend, lenses, frame.image(), frame.intrinsics,
                               prior_for(state, frame, settings.prior_max_age_s),
                               sides_for(telemetry, frame, settings))
            observations.put(observation(bus, frame, det, name))
            last_obs_ns = frame.header.stamp_ns
            bus.counters.count("valid", int(det.valid))
            if isinstance(backend, BackgroundAcquisition):
                bus.counters.detail.update(background_searches=backend.searches,
                                           background_adopted=backend.adopted)
    return 0


def main() -> int:
    """Entry point of ``python -m services.detector``."""
    settings, bus_settings, log, stop = start_service("detector", DetectorSettings)
    try:
        template = load_pad(settings.template_path or DEFAULT_PAD_PATH)
        backend = make_backend(settings.backend, template, params_from(settings))
    except (OSError, ValueError) as exc:
        log.error("cannot use the pad template: %s", exc)
        return EXIT_TEMPLATE_ERROR
    with open_session(bus_settings) as session:
        return run(session, bus_settings, settings, backend, stop)


if __name__ == "__main__":
    raise SystemExit(main())
