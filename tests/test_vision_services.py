"""Detector and tracker as real processes over Zenoh: frames in, observations and states out."""

from __future__ import annotations

import math

import cv2
import numpy as np

from schemas import (
    CameraIntrinsics,
    Frame,
    Header,
    Observation,
    ServiceStatus,
    TrackState,
    TrackStatus,
    keys,
)
from services.assets import load_pad
from tests.conftest import put

W, H = 640, 480


def synthetic_frame(stamp_ns: int, centre=(300.0, 260.0), side_px=160.0, angle_deg=20.0
                    ) -> tuple[Frame, np.ndarray]:
    """The default pad warped into a textured background; returns the frame and its corners."""
    pad = load_pad()
    rng = np.random.default_rng(stamp_ns % 1000)
    bg = cv2.GaussianBlur(rng.integers(60, 140, (H, W, 3), dtype=np.uint8), (9, 9), 3)
    h, w = pad.shape[:2]
    a = math.radians(angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    tpl = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
    corners = (tpl - [w / 2, h / 2]) * (side_px / w) @ rot.T + centre
    M = cv2.getPerspectiveTransform(tpl.astype(np.float32), corners.astype(np.float32))
    img = cv2.warpPerspective(pad, M, (W, H), dst=bg, borderMode=cv2.BORDER_TRANSPARENT)
    header = Header(vehicle="test1", stamp_ns=stamp_ns, source_wall_ns=stamp_ns + 7)
    return Frame.from_image(header, img, CameraIntrinsics.from_hfov(W, H, 2.0)), corners


def test_detector_and_tracker_processes(services, peer, router, recorders) -> None:
    observations = recorders.record(keys.OBSERVATION, Observation)
    states = recorders.record(keys.TRACK_STATE, TrackState)
    det_status = recorders.record(keys.status_key(router.vehicle, "detector"), ServiceStatus)
    trk_status = recorders.record(keys.status_key(router.vehicle, "tracker"), ServiceStatus)
    # Sim clock, never ticking here (0 ns): the frames' sim-time stamps are within its
    # max_time_jump_s, where a wall clock would reject them as 56 years old.
    # In line (as in lockstep): frames come as fast as they are answered, so a search on a
    # worker thread could still be running at the 5th (test_detector_service.py covers that).
    detector = services("detector", PADLAND_CLOCK="sim",
                        PADLAND_DETECTOR_BACKGROUND_ACQUISITION="false")
    tracker = services("tracker", PADLAND_CLOCK="sim")
    period_ns = 50_000_000
    # Frames one at a time, each after the previous observation (the detector keeps only the
    # newest frame, so a burst would legitimately be thinned).
    for k in range(1, 6):
        frame, corners = synthetic_frame(k * period_ns)
        put(peer, router.vehicle, keys.FRAME, frame)
        observations.wait_for(lambda m, k=k: len(m) >= k)
    obs = observations.messages[-1]
    assert obs.valid, obs.reason
    assert obs.header.stamp_ns == 5 * period_ns and obs.header.source_wall_ns == 5 * period_ns + 7
    assert np.allclose(obs.centroid_px, corners.mean(axis=0), atol=2.0)
    assert abs(math.degrees(obs.theta_rad) - 20.0) < 1.0
    st = states.wait_for(lambda m: m[4] if len(m) >= 5 else None)
    assert st.status is TrackStatus.TRACKING
    assert st.header.stamp_ns == obs.header.stamp_ns
    assert np.allclose(st.x[:2], obs.centroid_px, atol=2.0)

    # A frame without the pad: an invalid observation, still published, still stamped.
    blank = Frame.from_image(Header(vehicle="test1", stamp_ns=6 * period_ns),
                             np.full((H, W, 3), 90, np.uint8),
                             CameraIntrinsics.from_hfov(W, H, 2.0))
    put(peer, router.vehicle, keys.FRAME, blank)
    miss = observations.wait_for(lambda m: m[5] if len(m) >= 6 else None)
    assert not miss.valid and miss.reason and miss.header.stamp_ns == 6 * period_ns
    after_miss = states.wait_for(lambda m: m[5] if len(m) >= 6 else None)
    assert after_miss.status is TrackStatus.TRACKING  # 50 ms old: within tracking_max_age_s

    # Garbage on both input keys: counted as rejected, and both keep working.
    peer.put(keys.stream_key(router.vehicle, keys.FRAME), b"\x00\x01garbage")
    peer.put(keys.stream_key(router.vehicle, keys.OBSERVATION), b"\xc1\xc1")
    det_status.wait_for(lambda m: m and m[-1].rejected >= 1)
    trk_status.wait_for(lambda m: m and m[-1].rejected >= 1)
    frame, _ = synthetic_frame(7 * period_ns)
    put(peer, router.vehicle, keys.FRAME, frame)
    assert states.wait_for(lambda m: m[6] if len(m) >= 7 else None).header.stamp_ns == 7 * period_ns
    # SIGTERM: both exit cleanly (no hang on open subscribers), counters in the log.
    for svc in (detector, tracker):
        code, out = svc.stop()
        assert code == 0, out
        assert "counters: received=" in out
