"""The detector's lens: a distorted frame is detected on its pinhole image, answered in its pixels.

Truth: the sim's camera model (``services/sim/camera_model.py``: its own distortion code, and the
renderer's ground-truth corners), never the detector's lens code.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest

from services.assets import DEFAULT_PAD_PATH, load_pad
from services.detector.backends import make_backend
from services.detector.detector import to_gray
from services.detector.lens import Lens, Lenses, detect_frame
from services.sim.camera_model import Renderer, make_intrinsics, pad_corners_px, project

DEFAULT_DISTORTION = (-0.03, 0.0, 0.0, 0.0, 0.0)  # the default scenario's lens
INTRINSICS = make_intrinsics(640, 480, 2.0, DEFAULT_DISTORTION)


def test_points_move_between_the_frame_and_a_pinhole_camera_as_the_sim_projects_them():
    lens = Lens(INTRINSICS, 640, 480)
    pinhole = make_intrinsics(640, 480, 2.0)
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(-1.5, 1.5, 50), rng.uniform(-1.1, 1.1, 50),
                              rng.uniform(1.0, 2.0, 50)])  # in front of a nadir camera at 0
    vehicle = np.array([0.0, 0.0, -2.0])
    # camera frame (x right = east, y back = -north, z down) -> NED
    ned = np.column_stack([-points[:, 1], points[:, 0], points[:, 2] - 2.0])
    distorted = project(ned, vehicle, 0.0, intrinsics=INTRINSICS)
    ideal = project(ned, vehicle, 0.0, intrinsics=pinhole)
    inside = np.all((distorted >= 0) & (distorted < [640, 480]), axis=1)
    assert inside.sum() > 30
    # The pinhole camera has the frame's principal point and its focal length times lens.scale.
    expected = (ideal[inside] - [320, 240]) * lens.scale + [320, 240]
    assert np.abs(lens.to_pinhole(distorted[inside]) - expected).max() < 1e-3
    assert np.abs(lens.to_frame(expected) - distorted[inside]).max() < 1e-3


def test_the_pinhole_image_has_the_frames_height_and_no_pixel_outside_it():
    lens = Lens(INTRINSICS, 640, 480)
    mids = lens.to_pinhole(np.array([[320.0, 0.0], [320.0, 479.0], [0.0, 240.0], [639.0, 240.0]]))
    assert mids[:2, 1] == pytest.approx([0.0, 479.0], abs=0.5)  # the whole height
    assert mids[2, 0] < 0.0 and mids[3, 0] > 639.0  # a little of the width is cropped
    assert np.all(lens.undistort(np.full((480, 640), 200, np.uint8)) > 0)  # no black


def test_a_pad_filling_the_view_is_found_where_the_renderer_drew_it():
    """Near touchdown through the default lens: within 1.2 px of the true corners (measured
    0.44-1.09 px), where a homography fitted in the distorted frame was 2.8-13.8 px off."""
    pad = load_pad(DEFAULT_PAD_PATH)
    renderer = Renderer(pad, 1.0, ground_seed=7, intrinsics=INTRINSICS)
    for height_m, north_m, east_m in [(1.0, 0.3, 0.2), (0.7, 0.1, 0.1), (0.5, 0.05, 0.05),
                                      (0.45, 0.0, 0.1)]:
        vehicle = np.array([north_m, east_m, -height_m])
        image = renderer.render(vehicle, 0.4, np.zeros(3), 0.3).copy()
        truth = pad_corners_px(vehicle, 0.4, np.zeros(3), 0.3, 1.0, renderer.mounting,
                               renderer.intrinsics)
        backend, lenses = make_backend("auto", pad), Lenses()
        det = None
        for _ in range(3):  # acquire, then track
            det = detect_frame(backend, lenses, image, INTRINSICS, None, None)
        assert det is not None and det.valid, det
        errors = [np.hypot(*(np.roll(det.corners_px, k, axis=0) - truth).T).max()
                  for k in range(4)]
        assert min(errors) < 1.2, height_m


def test_an_undistorted_camera_is_detected_as_it_comes():
    assert Lenses().of(make_intrinsics(640, 480, 2.0), 640, 480) is None


def test_beyond_the_frame_points_keep_moving_outwards():
    """The barrel model folds back past normalised radius 2.2 (its r (1 + k1 r^2) peaks there):
    a pad corner far outside the view must map further out, not back into the frame."""
    lens = Lens(INTRINSICS, 640, 480)
    for angle in np.linspace(0.0, 2 * np.pi, 13):
        ray = np.array([np.cos(angle), np.sin(angle)])
        pinhole = np.array([320.0, 240.0]) + np.outer(np.linspace(0.0, 2000.0, 81), ray)
        radius = np.hypot(*(lens.to_frame(pinhole) - [320.0, 240.0]).T)
        assert np.all(np.diff(radius) > 0), angle
    far = lens.to_frame(np.array([[320.0 - 1500.0, 240.0 - 1500.0]]))[0]
    assert far[0] < 0 and far[1] < 0  # outside the frame, where the pad's corner is


def test_a_track_undistorts_only_near_the_pad_and_finds_what_the_whole_frame_gives():
    """A descent tracked by ``auto`` through the lens, each frame detected twice: through
    ``detect_frame`` (a track undistorts only its bounds) and on the wholly undistorted frame.
    Both give the same corners to 1e-9 px, within 1 px of the renderer's (measured 0.46-0.86
    px); the region is 15-34 % of the frame (measured) as the pad grows from 3 m to 1.9 m."""
    pad = load_pad(DEFAULT_PAD_PATH)
    renderer = Renderer(pad, 1.0, ground_seed=7, intrinsics=INTRINSICS)
    region_path, lenses = make_backend("auto", pad), Lenses()
    whole_path, lens = make_backend("auto", pad), Lens(INTRINSICS, 640, 480)
    areas = []
    for i in range(12):
        height_m = 3.0 - 0.1 * i
        vehicle = np.array([0.2 - 0.01 * i, 0.1, -height_m])
        image = renderer.render(vehicle, 0.4, np.zeros(3), 0.3).copy()
        truth = pad_corners_px(vehicle, 0.4, np.zeros(3), 0.3, 1.0, renderer.mounting,
                               renderer.intrinsics)
        bounds = region_path.track_bounds(None, 640, 480)
        if i > 0:
            assert bounds is not None  # tracking from the second frame on
            x0, y0, x1, y1 = bounds
            areas.append((x1 - x0) * (y1 - y0) / (640 * 480))
        det = detect_frame(region_path, lenses, image, INTRINSICS, None, None)
        # Tracks in grey; an acquisition on the undistorted colour frame, as detect_frame's
        # (the colour blobs need it).
        whole = lens.detection(whole_path.detect(lens.undistort(to_gray(image)),
                                                 full_image=partial(lens.undistort, image)))
        assert det.valid and whole.valid
        assert np.allclose(det.corners_px, whole.corners_px, atol=1e-9, rtol=0.0), i
        errors = [np.hypot(*(np.roll(det.corners_px, k, axis=0) - truth).T).max()
                  for k in range(4)]
        assert min(errors) < 1.0, height_m
    assert 0.1 < min(areas) and max(areas) < 0.4
