"""Detector backends on frames rendered by the sim's camera, against the renderer's ground truth.

Truth is ``pad_corners_px`` (the projection of the pad's known corners through the sim camera,
services/sim/camera_model.py), never the detector's own geometry code. The renderer draws the
pad's minified texture levels (cv2.pyrDown mipmaps) up to ~0.4 px shifted along the pad's axes
(measured: mean corner offset +0.4 px along the template x and y at 3.5 and 8 m, ~0.25 px at
1 m), so the tolerances below include that.

Measured on these poses (3 pads x 3 heights x 2 yaws): ECC-based backends (direct, global, auto)
max corner error 0.9 px (1.4 px on the paper pad); fiducial 2.0 px (the big marker's corners
extrapolated to the pad's); feature (SIFT) 1.6 px on the default pad.
"""

from __future__ import annotations

import math
import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest

from services.assets import DEFAULT_PAD_PATH, PHOTO_PAD_PATH, load_pad
from services.detector.backends import (
    BACKEND_NAMES,
    CALIBRATION_MARGIN,
    MAX_ACQUIRED_ASPECT,
    MAX_TEMPLATE_SIDE_PX,
    BackendParams,
    Prior,
    detection_from_homography,
    expected_sides_px,
    made_up_scores,
    make_backend,
    prior_from_state,
    square_template,
)
from services.detector.background import BackgroundAcquisition
from services.detector.geometry import observation_from_corners
from services.eval.scenes import Photometric, apply_photometric
from services.sim.camera_model import Renderer, pad_corners_px
from services.sim.padgen import make_fiducial_pad, make_paper_pad
from tests.conftest import REPO

PADS = {
    "default": DEFAULT_PAD_PATH,
    "paper": DEFAULT_PAD_PATH.with_name("pad_paper.png"),
    "fiducial": DEFAULT_PAD_PATH.with_name("pad_fiducial.png"),
    "photo": PHOTO_PAD_PATH,
}
# Quarter turns under which the pad looks the same (the paper pad's H is half-turn symmetric).
SYMMETRIC_TURNS = {"default": (0,), "paper": (0, 2), "fiducial": (0,), "photo": (0,)}
CORNER_TOL_PX = {"direct": 1.2, "global": 1.2, "auto": 1.2, "fiducial": 2.5, "feature": 2.5}
PAPER_EXTRA_TOL_PX = 0.6  # the low-texture pad aligns slightly less precisely
POSES = [(1.5, 0.3), (3.5, 2.2), (6.0, 4.4)]  # (height [m], pad yaw [rad])
PAD_SIZE_M = 1.0


@pytest.fixture(scope="module")
def pads() -> dict[str, np.ndarray]:
    return {kind: load_pad(path) for kind, path in PADS.items()}


@pytest.fixture(scope="module")
def renderers(pads) -> dict[str, Renderer]:
    return {kind: Renderer(pad, PAD_SIZE_M, ground_seed=7) for kind, pad in pads.items()}


def shot(renderer: Renderer, height_m: float, pad_yaw_rad: float,
         pad_ne_m: tuple[float, float] = (0.0, 0.0), vehicle_yaw_rad: float = 0.4
         ) -> tuple[np.ndarray, np.ndarray | None]:
    """A rendered frame (a copy) and the renderer's ground-truth pad corners TL, TR, BR, BL."""
    vehicle = np.array([0.0, 0.0, -height_m])
    pad = np.array([pad_ne_m[0], pad_ne_m[1], 0.0])
    image = renderer.render(vehicle, vehicle_yaw_rad, pad, pad_yaw_rad).copy()
    truth = pad_corners_px(vehicle, vehicle_yaw_rad, pad, pad_yaw_rad, renderer.pad_size_m,
                           renderer.mounting, renderer.intrinsics)
    return image, truth


def corner_error(corners: np.ndarray, truth: np.ndarray, turns: tuple[int, ...]
                 ) -> tuple[float, int]:
    """Largest corner distance [px] at the best allowed quarter turn of the corner order."""
    errs = {k: float(np.hypot(*(np.roll(corners, k, axis=0) - truth).T).max()) for k in range(4)}
    best = min(errs, key=errs.__getitem__)
    return (errs[best] if best in turns else math.inf), best


def truth_prior(truth: np.ndarray, shift_frac: float = 0.05, grow: float = 1.08,
                turn_rad: float = 0.05) -> Prior:
    """A tracker-like prediction near the truth: shifted, grown, turned."""
    centroid, w, h, theta = observation_from_corners(truth)
    return Prior((centroid[0] + shift_frac * w, centroid[1] - shift_frac * w), w * grow, h * grow,
                 theta + turn_rad)


@pytest.mark.parametrize("kind", list(PADS))
@pytest.mark.parametrize("name", ["direct", "global", "auto", "fiducial", "feature"])
def test_backend_finds_the_rendered_pad(pads, renderers, kind, name):
    if name == "fiducial" and kind != "fiducial":
        pytest.skip("the fiducial backend needs a pad with markers (see test_make_backend_errors)")
    if name == "feature" and kind == "paper":
        pytest.skip("SIFT finds too few keypoints on the paper pad (test_paper_pad_is_low_texture)")
    backend = make_backend(name, pads[kind])
    tol_px = CORNER_TOL_PX[name] + (PAPER_EXTRA_TOL_PX if kind == "paper" else 0.0)
    if (name, kind) == ("feature", "photo"):
        tol_px = 3.0  # measured 2.61 px at 3.5 m: the photo's keypoints crowd its centre
    for height_m, yaw_rad in POSES:
        if name == "feature" and kind in ("fiducial", "photo") and height_m > 4.0:
            # measured: SIFT fits a sheared (rejected) quad to the 34 px fiducial pad, and
            # finds 7 inliers on the 34 px photo (auto finds both)
            continue
        image, truth = shot(renderers[kind], height_m, yaw_rad, (0.08 * height_m, -0.05 * height_m))
        backend.reset()
        # direct needs a start (it does not acquire); the others search the whole frame
        det = backend.detect(image, truth_prior(truth) if name == "direct" else None)
        assert det.valid, f"{name} on {kind} at {height_m} m: {det.reason}"
        err_px, _ = corner_error(det.corners_px, truth, SYMMETRIC_TURNS[kind])
        assert err_px <= tol_px, f"{name} on {kind} at {height_m} m: corners off by {err_px:.2f} px"
        centroid, w_px, h_px, _ = observation_from_corners(truth)
        assert np.hypot(*(det.centroid_px - centroid)) <= tol_px
        assert abs(det.width_px - w_px) <= tol_px and abs(det.height_px - h_px) <= tol_px


def test_a_huge_pad_image_is_worked_at_1024_px_and_found_as_precisely(pads, renderers):
    # The sim draws the 512 px pad; the detector gets the same picture at 2400 px. The
    # backends work at most 1024 px of it (square_template), and find the pad as well.
    huge = cv2.resize(pads["default"], (2400, 2400), interpolation=cv2.INTER_CUBIC)
    backend = make_backend("auto", huge)
    assert backend.template_size_px == (MAX_TEMPLATE_SIDE_PX, MAX_TEMPLATE_SIDE_PX)
    for height_m, yaw_rad in POSES:
        image, truth = shot(renderers["default"], height_m, yaw_rad, (0.1, -0.1))
        backend.reset()
        det = backend.detect(image)
        assert det.valid, f"at {height_m} m: {det.reason}"
        err_px, _ = corner_error(det.corners_px, truth, SYMMETRIC_TURNS["default"])
        assert err_px <= CORNER_TOL_PX["auto"], f"at {height_m} m: {err_px:.2f} px"


@pytest.mark.parametrize("name", ["global", "auto"])
def test_global_recovers_the_right_quarter_turn(pads, renderers, name):
    # The default pad is not symmetric: each of four orientations 90 deg apart (same folded
    # theta) must come back with the template's TL at the true TL.
    backend = make_backend(name, pads["default"])
    for quarter in range(4):
        image, truth = shot(renderers["default"], 4.0, 0.5 + quarter * math.pi / 2, (0.3, 0.2))
        backend.reset()
        det = backend.detect(image)
        assert det.valid, det.reason
        err_px, turn = corner_error(det.corners_px, truth, (0, 1, 2, 3))
        assert turn == 0 and err_px <= CORNER_TOL_PX[name], (quarter, turn, err_px)


def pad_free_frames(pad: np.ndarray, n: int) -> list[np.ndarray]:
    """Frames of the sim's ground without the pad (it is placed far outside the view)."""
    renderer = Renderer(pad, PAD_SIZE_M, ground_seed=11)
    far_pad = np.array([500.0, 500.0, 0.0])
    return [renderer.render(np.array([3.0 * i, -2.0 * i, -(1.0 + 1.5 * i)]), 0.7 * i, far_pad,
                            0.0).copy() for i in range(n)]


@pytest.mark.parametrize("kind", list(PADS))
def test_pad_free_frames_are_invalid(pads, kind):
    frames = pad_free_frames(pads[kind], 5)
    params = BackendParams()
    for name in BACKEND_NAMES:
        if name == "fiducial" and kind != "fiducial":
            continue
        backend = make_backend(name, pads[kind], params)
        for image in frames:
            backend.reset()
            prior = Prior((320.0, 240.0), 80.0, 80.0, 0.1)  # a prediction where there is no pad
            det = backend.detect(image, prior if name == "direct" else None)
            assert not det.valid, f"{name} made up a pad: {det}"
            assert det.reason and det.centroid_px is None and det.homography is None
            # rejected by a check, its score below the threshold it was compared with
            if "polar NCC" in det.reason:
                assert det.score < params.global_min_score_tiny
            elif "ECC correlation" in det.reason:
                assert det.score < params.global_min_correlation


def test_auto_tracks_in_a_region_and_falls_back_to_the_full_frame(pads, renderers):
    auto = make_backend("auto", pads["default"])
    image, truth = shot(renderers["default"], 3.0, 1.0, (0.2, 0.1))
    first = auto.detect(image)
    assert first.valid and first.search_region_px is None  # acquisition: the full frame
    # Next frame, pad moved a little, the tracker's prediction given: tracked in a region.
    image, truth = shot(renderers["default"], 3.0, 1.02, (0.22, 0.1))
    tracked = auto.detect(image, truth_prior(truth, 0.02, 1.02, 0.01))
    assert tracked.valid and tracked.backend == "auto/direct"
    x0, y0, x1, y1 = tracked.search_region_px
    assert (x1 - x0) * (y1 - y0) < 0.5 * 640 * 480
    assert np.all((truth >= (x0, y0)) & (truth <= (x1, y1)))
    assert corner_error(tracked.corners_px, truth, (0,))[0] <= CORNER_TOL_PX["auto"]
    # The pad jumps far from the prediction: the region misses, the full frame finds it. (At
    # (-1.2, -1.0) m a quarter of the pad was still in the region, and the region's search
    # found it there, correctly.)
    image, truth = shot(renderers["default"], 3.0, 1.02, (-1.3, 1.7))
    jumped = auto.detect(image, truth_prior(shot(renderers["default"], 3.0, 1.02, (0.22, 0.1))[1]))
    assert jumped.valid, jumped.reason
    assert jumped.search_region_px is None and jumped.backend == "auto/global"
    assert corner_error(jumped.corners_px, truth, (0,))[0] <= CORNER_TOL_PX["auto"]
    # A miss, then the pad again without a prior: full-frame acquisition.
    assert not auto.detect(pad_free_frames(pads["default"], 1)[0]).valid
    image, truth = shot(renderers["default"], 5.0, 2.0, (0.5, -0.4))
    again = auto.detect(image)
    assert again.valid and again.search_region_px is None
    assert corner_error(again.corners_px, truth, (0,))[0] <= CORNER_TOL_PX["auto"]


def test_auto_uses_markers_on_a_fiducial_pad(pads, renderers):
    auto = make_backend("auto", pads["fiducial"])
    image, truth = shot(renderers["fiducial"], 2.5, 0.7, (0.3, 0.3))
    det = auto.detect(image)
    assert det.valid and det.backend.startswith("auto/fiducial") and det.matches >= 4
    assert corner_error(det.corners_px, truth, (0,))[0] <= CORNER_TOL_PX["auto"]


def test_feature_backend_searches_around_the_prior(pads, renderers):
    feature = make_backend("feature", pads["default"])
    image, truth = shot(renderers["default"], 2.0, 0.6, (0.3, -0.2))
    det = feature.detect(image, truth_prior(truth))
    assert det.valid, det.reason
    x0, y0, x1, y1 = det.search_region_px
    assert (x1 - x0) * (y1 - y0) < 0.6 * 640 * 480
    assert corner_error(det.corners_px, truth, (0,))[0] <= CORNER_TOL_PX["feature"]


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_feature_backend_l1_and_l2(pads, renderers, norm):
    params = BackendParams(feature=BackendParams().feature.__class__(norm=norm))
    feature = make_backend("feature", pads["default"], params)
    image, truth = shot(renderers["default"], 3.5, 2.2)
    det = feature.detect(image)
    assert det.valid, det.reason
    assert corner_error(det.corners_px, truth, (0,))[0] <= CORNER_TOL_PX["feature"]


def test_make_backend_errors(pads):
    with pytest.raises(ValueError, match="unknown detector backend 'sonar'.*auto"):
        make_backend("sonar", pads["default"])
    with pytest.raises(ValueError, match="no DICT_APRILTAG_36h11 marker of any id"):
        make_backend("fiducial", pads["default"])
    with pytest.raises(ValueError, match=r"of ids \[99\] \(found \[0, 1, 2, 3, 4\]\)"):
        make_backend("fiducial", pads["fiducial"], BackendParams(fiducial_ids=(99,)))
    with pytest.raises(ValueError, match="unknown fiducial dictionary 'DICT_NOPE'"):
        make_backend("fiducial", pads["fiducial"], BackendParams(fiducial_dictionary="DICT_NOPE"))
    only_big = make_backend("fiducial", pads["fiducial"], BackendParams(fiducial_ids=(0,)))
    assert sorted(only_big.markers) == [0]


def test_prior_from_state_moves_the_state_ahead():
    # x = [x_c, y_c, O_w, O_h, theta, rates]; 0.1 s at (10, -20, 5, 5, 1) per s:
    # centre (101, 48), size 60.5 x 60.5, theta 0.7 + 0.1 = 0.8 rad folded by pi/2 -> 0.8 - pi/2.
    prior = prior_from_state([100.0, 50.0, 60.0, 60.0, 0.7, 10.0, -20.0, 5.0, 5.0, 1.0], 0.1)
    assert prior.centroid_px == pytest.approx((101.0, 48.0))
    assert (prior.width_px, prior.height_px) == pytest.approx((60.5, 60.5))
    assert prior.theta_rad == pytest.approx(0.8 - math.pi / 2)
    assert prior.homography is None


def test_paper_pad_is_low_texture_and_matches_the_committed_asset(pads):
    paper = make_paper_pad()
    np.testing.assert_array_equal(paper, make_paper_pad())
    assert np.mean(np.abs(paper.astype(int) - pads["paper"].astype(int))) < 1.0
    gray = cv2.cvtColor(paper, cv2.COLOR_BGR2GRAY)
    # Two colours (background, white figure) and their anti-aliased edges, nothing else.
    background = np.abs(gray.astype(int) - int(gray[5, 5])) <= 2
    figure = gray >= 235
    assert np.mean(background | figure) > 0.97 and 0.1 < np.mean(figure) < 0.4
    # The background is barely darker than the sim's ground (mean grey ~102: BGR 70/105/110).
    ground_grey = 0.114 * 70 + 0.587 * 105 + 0.299 * 110
    assert 5 <= ground_grey - gray[5, 5] <= 20
    # Few keypoints: SIFT (at the detector's contrast threshold) finds a small fraction of the
    # default pad's.
    sift = cv2.SIFT_create(contrastThreshold=0.08)
    n_paper = len(sift.detect(gray, None))
    n_default = len(sift.detect(cv2.cvtColor(pads["default"], cv2.COLOR_BGR2GRAY), None))
    assert n_paper < 0.2 * n_default, (n_paper, n_default)


def test_fiducial_pad_has_the_markers_it_is_drawn_with(pads):
    fid = make_fiducial_pad()
    assert np.mean(np.abs(fid.astype(int) - pads["fiducial"].astype(int))) < 1.0
    backend = make_backend("fiducial", fid)
    assert sorted(backend.markers) == [0, 1, 2, 3, 4]
    # the big marker is drawn at canvas (96, 96) with side 320: its TL corner is there
    np.testing.assert_allclose(backend.markers[0][0], (95.5, 95.5), atol=0.5)
    assert backend.marker_side_px[0] == pytest.approx(320.0, abs=1.0)


def test_backends_core_has_no_io():
    code = ("import sys, services.detector.backends; print(','.join(sorted(m for m in "
            "sys.modules if m.split('.')[0] in ('zenoh', 'pydantic_settings') "
            "or m.startswith('services.runtime'))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, check=True, timeout=60)
    assert out.stdout.strip() == ""


def test_polar_resampling_is_defined_past_the_image_edge() -> None:
    """A disc reaching past the image corner: the samples outside are 0, and the same call gives
    the same result (OpenCV leaves them as stale memory without WARP_FILL_OUTLIERS)."""
    from services.detector.backends import PolarMatcher

    gray = np.full((480, 640), 200, np.uint8)
    matcher = PolarMatcher([np.full((64, 64), 100, np.uint8)])
    first = matcher._polar(gray, (10.5, 20.5), 60.0)
    for _ in range(10):
        np.testing.assert_array_equal(matcher._polar(gray, (10.5, 20.5), 60.0), first)
    # angle 180 deg (row 180) points along -x: from r = 11 px on it is outside the image
    assert first[180, 0] == 200.0 and first[180, -1] == 0.0


def test_a_frame_without_edges_costs_no_search(pads, renderers):
    """The ideal camera on the ground sees smooth, magnified ground: no edge, so no search.

    And the bound sits far below a pad's edges at the eval's hardest: 8 m up, in the eval's low
    light (intensities x 0.22).
    """
    from services.detector.backends import GlobalBackend, _max_gradient
    from services.detector.detector import to_gray, work_image
    from services.detector.geometry import SearchRegion

    params = BackendParams()
    backend = GlobalBackend(pads["default"], params)
    smooth = renderers["default"].render(np.array([0.0, 0.0, -0.02]), 0.0,
                                         np.array([500.0, 500.0, 0.0]), 0.0).copy()
    det = backend.detect(smooth)
    assert not det.valid and det.reason == "global: no candidate"
    for kind in PADS:
        image, _ = shot(renderers[kind], 8.0, 0.3)
        gray = (to_gray(image).astype(np.float32) * 0.22).astype(np.uint8)
        h, w = gray.shape
        work = work_image(gray, SearchRegion(0, 0, w, h, params.global_frame_width_px / w))
        assert _max_gradient(work.astype(np.float32)) > 3 * params.global_min_gradient, kind
        assert GlobalBackend(pads[kind], params).detect(
            cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)).valid, kind


def test_auto_searches_every_nth_frame_once_lost_and_finds_the_pad_within_n(pads, renderers):
    """Lost for ``lost_search_after`` frames: a search every ``lost_search_period`` frames only.

    Truth: the rendered pad appears at every phase of the search cycle; the first valid frame
    must come within ``period`` frames, at the cycle's next search.
    """
    params = BackendParams()
    after, period = params.lost_search_after, params.lost_search_period
    empty = pad_free_frames(pads["default"], 3)[2]  # textured ground at 4 m: searched, fails
    image, truth = shot(renderers["default"], 3.5, 0.7)
    for phase in range(period):
        auto = make_backend("auto", pads["default"], params)
        searched, skipped = [], []
        for _ in range(after + phase):
            det = auto.detect(empty)
            assert not det.valid
            (skipped if det.reason.startswith("lost for") else searched).append(det)
        assert len(searched) == after + (phase + period - 1) // period
        assert len(skipped) == phase - (phase + period - 1) // period
        waited = 0
        while not (det := auto.detect(image)).valid:
            waited += 1
            assert det.reason.startswith("lost for"), det.reason
        assert waited == (period - phase) % period
        assert corner_error(det.corners_px, truth, (0,))[0] <= CORNER_TOL_PX["auto"]
        # Found again: the next frame searches.
        assert not auto.detect(empty).reason.startswith("lost for")
    # A reset forgets the count: the frame after it searches.
    for _ in range(after + 1):
        auto.detect(empty)
    assert auto.detect(empty).reason.startswith("lost for")
    auto.reset()
    assert not auto.detect(empty).reason.startswith("lost for")


def test_a_pad_lost_overfilling_the_view_is_searched_once_then_every_nth_frame(pads, renderers):
    """Touchdown: the pad grows past the frame and the track is lost on a pad larger than it.

    Truth from the renderer: at 0.3 m the pad's true side exceeds the frame's height, the
    largest pad the global search looks for. The loss is searched once; then only every
    ``overfill_search_period``-th frame (longer than a brief loss's ``lost_search_period``),
    without the ``lost_search_after`` frames of searching every frame a brief loss gets.
    """
    params = BackendParams()
    auto = make_backend("auto", pads["default"], params)
    r = renderers["default"]
    dets, truths = [], []
    for height_m in np.linspace(0.8, 0.3, 51):  # 1 cm a frame: tracked all the way down
        image, truth = shot(r, float(height_m), 0.3)
        dets.append(auto.detect(image))
        truths.append(truth)
    assert all(d.valid for d in dets)
    true_side_px = math.sqrt(cv2.contourArea(truths[-1].astype(np.float32)))
    assert true_side_px > min(r.width_px, r.height_px)
    on_ground, _ = shot(r, 0.05, 0.3)
    period = params.overfill_search_period
    assert period > params.lost_search_period
    searched = [not auto.detect(on_ground).reason.startswith("lost for")
                for _ in range(2 * period + 1)]
    assert searched == [k % period == 0 for k in range(len(searched))], searched
    # A loss on a pad that fits in the view still gets lost_search_after frames of searching.
    brief = make_backend("auto", pads["default"], params)
    image, _ = shot(r, 3.5, 0.3)
    assert brief.detect(image).valid
    empty = pad_free_frames(pads["default"], 1)[0]
    assert not any(brief.detect(empty).reason.startswith("lost for")
                   for _ in range(params.lost_search_after))


def low_contrast_pad(size_px: int = 800) -> np.ndarray:
    """A grey pad with a slightly lighter ring and cross, hardly darker than the grass."""
    pad = np.full((size_px, size_px, 3), (105, 115, 110), np.uint8)
    c, light, w = size_px // 2, (140, 150, 145), size_px // 27
    cv2.circle(pad, (c, c), size_px // 3, light, w)
    cv2.line(pad, (c, size_px // 7), (c, size_px - size_px // 7), light, w)
    cv2.line(pad, (size_px // 7, c), (size_px - size_px // 7, c), light, w)
    return pad


def test_a_track_follows_a_low_contrast_pad_larger_than_the_view():
    """Touchdown on a pad with little structure that overfills the frame: ECC aligns the template
    pixels the start puts inside the image. On the whole template it failed from 3 px off the
    true pose at 4 of these 5 poses (measured; "did not converge" or correlation 0.11-0.45);
    this way the largest corner error was 4.4 px (truth: the renderer's corners)."""
    pad = low_contrast_pad()
    r = Renderer(pad, PAD_SIZE_M, ground_seed=7)
    direct = make_backend("direct", pad)
    size = direct.template_size_px
    points = np.array([[-0.5, -0.5], [size[0] - 0.5, -0.5], [size[0] - 0.5, size[1] - 0.5],
                       [-0.5, size[1] - 0.5]])
    for height_m, north_m, east_m in [(0.45, 0.05, 0.1), (0.4, 0.0, 0.15), (0.35, 0.05, 0.0),
                                      (0.3, 0.0, 0.1), (0.5, 0.2, 0.3)]:
        vehicle = np.array([north_m, east_m, -height_m])
        image = r.render(vehicle, 0.4, np.zeros(3), 0.3).copy()
        truth = pad_corners_px(vehicle, 0.4, np.zeros(3), 0.3, PAD_SIZE_M, r.mounting,
                               r.intrinsics)
        assert not np.all((truth >= 0) & (truth < [r.width_px, r.height_px]))  # partly outside
        true_h, _ = cv2.findHomography(points, truth)
        start = np.array([[1.0, 0.0, 3.0], [0.0, 1.0, -2.0], [0.0, 0.0, 1.0]]) @ true_h
        det = direct.refine(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), start, "direct",
                            BackendParams().direct_min_correlation)
        assert det.valid, (height_m, det.reason)
        assert corner_error(det.corners_px, truth, (0,))[0] < 5.0, height_m


def gated(background: BackgroundAcquisition) -> threading.Event:
    """Hold every acquisition of ``background`` (the real one) until the event is set."""
    release = threading.Event()
    acquire = background.backend.acquire

    def held(*args):
        release.wait(timeout=60)
        return acquire(*args)
    background.backend.acquire = held  # type: ignore[method-assign]
    return release


@pytest.mark.parametrize("kind", ["default", "paper"])
def test_background_acquisition_answers_at_once_then_tracks_from_the_acquired_pose(
        pads, renderers, kind):
    """No frame waits for an acquisition; the one found is tracked from on the next frame.

    Truth: the renderer's corners of the frame after the acquisition's (the pad has moved).
    """
    background = BackgroundAcquisition(make_backend("auto", pads[kind]))
    release = gated(background)
    try:
        first, _ = shot(renderers[kind], 3.5, 0.7)
        # Answered while the acquisition is held: this call did not wait for it.
        det = background.detect(first)
        assert not det.valid and det.reason == "acquiring in the background"
        second, _ = shot(renderers[kind], 3.5, 0.72, pad_ne_m=(0.02, 0.0))
        det = background.detect(second)
        assert not det.valid and det.reason == "acquisition running"
        assert background.searches == 1
        release.set()
        background.wait_idle(timeout_s=60)
        third, truth = shot(renderers[kind], 3.5, 0.74, pad_ne_m=(0.04, -0.02))
        det = background.detect(third)
        assert det.valid and det.backend == "auto/direct", det.reason
        tol = CORNER_TOL_PX["auto"] + (PAPER_EXTRA_TOL_PX if kind == "paper" else 0.0)
        assert corner_error(det.corners_px, truth, SYMMETRIC_TURNS[kind])[0] <= tol
        assert (background.searches, background.adopted) == (1, 1)
    finally:
        release.set()
        background.close()


def test_background_acquisition_throttles_searches_once_lost(pads, renderers):
    """After ``lost_search_after`` misses, one search per ``lost_search_period`` frames.

    Truth: counted by hand from the parameters; the pad-free frames can never be found.
    """
    params = BackendParams()
    after, period = params.lost_search_after, params.lost_search_period
    empty = pad_free_frames(pads["default"], 3)[2]
    background = BackgroundAcquisition(make_backend("auto", pads["default"], params))
    try:
        image, _ = shot(renderers["default"], 3.5, 0.7)
        background.detect(image)
        background.wait_idle(timeout_s=60)
        assert background.detect(image).valid  # tracked from the acquisition
        reasons = []
        for _ in range(after + 3 * period):
            reasons.append(background.detect(empty).reason)
            background.wait_idle(timeout_s=60)  # each search ends before the next frame
        # The first frame of the loss is the ECC miss, and searches; so does every miss
        # until `after` misses, then every `period`-th frame.
        assert background.searches == 1 + after + 3
        assert sum("acquiring in the background" in r for r in reasons) == after + 3
        assert reasons[0].startswith("ECC")
        assert all(r.startswith("lost: searching every") for r in reasons[after:after + period - 1])
        assert background.adopted == 1
    finally:
        background.close()


def test_a_non_square_pad_image_is_found_as_the_square_it_is_drawn(pads):
    """A 512x600 photo: the sim (like a printer) draws it on the square pad; auto finds it.

    Before the template was squared, the global search hypothesised the photo's own shape and
    "found" it 222 px from the renderer's corners.
    """
    tall = cv2.resize(pads["photo"], (512, 600), interpolation=cv2.INTER_AREA)
    renderer = Renderer(tall, PAD_SIZE_M, ground_seed=7)
    for height_m, yaw_rad in POSES:
        image, truth = shot(renderer, height_m, yaw_rad, (0.08 * height_m, -0.05 * height_m))
        det = make_backend("auto", tall).detect(image)
        assert det.valid, (height_m, det.reason)
        assert corner_error(det.corners_px, truth, (0,))[0] <= CORNER_TOL_PX["auto"], height_m


def test_a_small_textured_pad_is_acquired_from_its_edge_blob(pads, renderers):
    """The photo at 7-8 m (26-30 px): its rotation average is flat, the radial NCC misses it;
    the blob of strong edges finds it. Truth: the renderer's corners."""
    found_without_blobs = 0
    for height_m, yaw_rad in [(7.0, 0.3), (8.0, 2.2), (8.0, 4.4)]:
        image, truth = shot(renderers["photo"], height_m, yaw_rad, (0.3, -0.2))
        det = make_backend("auto", pads["photo"]).detect(image)
        assert det.valid, (height_m, det.reason)
        assert corner_error(det.corners_px, truth, (0,))[0] <= CORNER_TOL_PX["auto"], height_m
        # Without the edge blobs, and in grey (the photo's colours would find it too: see
        # test_colour_blobs_find_a_pad_of_the_grounds_brightness).
        plain = make_backend("auto", pads["photo"], BackendParams(global_blobs=False)).detect(
            cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
        found_without_blobs += plain.valid and corner_error(plain.corners_px, truth, (0,))[0] <= 3
    assert found_without_blobs < 3


def test_a_photo_template_makes_up_no_pad_on_pad_free_ground(pads):
    """ECC fits a small photo to grass: its thresholds are raised by how well it fits noise.

    Measured: at the fixed thresholds, 14 of 60 such frames gave a (made-up) pad.
    """
    renderer = Renderer(pads["photo"], PAD_SIZE_M, ground_seed=4)
    far = np.array([500.0, 500.0, 0.0])
    frames = [renderer.render(np.array([3.0 * i, -2.0 * i, -(0.7 + 0.25 * i)]), 0.7 * i, far,
                              0.0).copy() for i in range(30)]
    made_up = [make_backend("auto", pads["photo"]).detect(f).valid for f in frames]
    unchecked = [make_backend("auto", pads["photo"], BackendParams(global_calibrate=False))
                 .detect(f).valid for f in frames]
    assert sum(made_up) == 0
    assert sum(unchecked) >= 3  # the calibration is what rejects them


def test_calibration_raises_the_thresholds_of_a_textured_template_only(pads):
    """The photo fits 1/f noise far better than the project's bold pads (measured made-up
    scores 1.63-1.65 against 1.21-1.41): its thresholds rise well above the defaults, theirs
    at most by 0.01 (the fiducial pad's 1.50 -> 1.51)."""
    params = BackendParams()
    for kind in PADS:
        direct = make_backend("global", pads[kind]).direct
        if kind == "photo":
            assert direct.min_score_tiny > params.global_min_score_tiny + 0.05
            assert direct.min_score > params.global_min_score + 0.15
        else:
            assert direct.min_score_tiny == params.global_min_score_tiny, kind
            assert params.global_min_score <= direct.min_score < params.global_min_score + 0.02


def test_expected_sides_are_the_rendered_pads_side(renderers):
    """f s / h: a nadir pinhole sees the pad that large anywhere (truth: the renderer's corners)."""
    k = renderers["default"].intrinsics
    for height_m, yaw_rad, offset in [(1.0, 0.2, (0.3, 0.4)), (3.5, 1.1, (1.5, -1.0)),
                                      (7.0, 2.5, (-4.0, 3.0))]:
        _, truth = shot(renderers["default"], height_m, yaw_rad, offset)
        _, w_px, h_px, _ = observation_from_corners(truth)
        lo, hi = expected_sides_px(height_m, k.fx_px, k.fy_px, PAD_SIZE_M, (1.0, 1.0))
        assert lo == hi == pytest.approx(math.sqrt(w_px * h_px), rel=1e-6), height_m  # exact


def with_decoy(image: np.ndarray, truth: np.ndarray, scale: float, at: tuple[float, float]
               ) -> tuple[np.ndarray, np.ndarray]:
    """``image`` with a copy of its pad, ``scale`` times as large, centred at ``at``; its corners.

    The copy is the rendered pad (and a little ground) resized: a second, smaller pad on the
    ground, as a bright blob on grass looks to a plain template.
    """
    x0, y0 = np.floor(truth.min(axis=0)).astype(int) - 4
    x1, y1 = np.ceil(truth.max(axis=0)).astype(int) + 4
    crop = cv2.resize(image[y0:y1, x0:x1], None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    ch, cw = crop.shape[:2]
    px, py = int(round(at[0] - cw / 2)), int(round(at[1] - ch / 2))
    out = image.copy()
    out[py:py + ch, px:px + cw] = crop
    corners = ((truth - (x0 - 0.5, y0 - 0.5)) * (cw / (x1 - x0), ch / (y1 - y0))
               + (px - 0.5, py - 0.5))
    return out, corners


@pytest.mark.parametrize("name", ["auto", "global"])
def test_the_height_bounds_the_pad_size_searched_and_accepted(pads, renderers, name):
    """A second, 3x smaller copy of the pad is in view: the height's band picks each of the two.

    Truth: the renderer's corners for the pad, those corners scaled with the copy for the decoy.
    """
    k = renderers["paper"].intrinsics
    height_m = 2.0
    image, truth = shot(renderers["paper"], height_m, 0.7, (-0.6, 0.5))
    image, decoy = with_decoy(image, truth, 1.0 / 3.0, (480.0, 120.0))
    band = (0.5, 2.0)
    backend = make_backend(name, pads["paper"])
    for seen_from_m, expected in [(height_m, truth), (3.0 * height_m, decoy)]:
        sides = expected_sides_px(seen_from_m, k.fx_px, k.fy_px, PAD_SIZE_M, band)
        backend.reset()
        det = backend.detect(image, None, sides)
        assert det.valid, (seen_from_m, det.reason)
        err_px, _ = corner_error(det.corners_px, expected, SYMMETRIC_TURNS["paper"])
        assert err_px <= CORNER_TOL_PX[name], (seen_from_m, err_px)  # measured 0.79, 0.25
    # From 20 m nothing in view is small enough: no pad, and the reason says why when the search
    # found one outside the band.
    backend.reset()
    det = backend.detect(image, None, expected_sides_px(20.0, k.fx_px, k.fy_px, PAD_SIZE_M, band))
    assert not det.valid and det.centroid_px is None


@pytest.mark.parametrize("name", ["direct", "feature", "fiducial"])
def test_a_detection_outside_the_height_band_is_invalid(pads, renderers, name):
    kind = "fiducial" if name == "fiducial" else "default"
    k = renderers[kind].intrinsics
    image, truth = shot(renderers[kind], 3.5, 0.3, (0.2, -0.1))
    backend = make_backend(name, pads[kind])
    prior = truth_prior(truth) if name == "direct" else None
    right = expected_sides_px(3.5, k.fx_px, k.fy_px, PAD_SIZE_M, (0.5, 2.0))
    assert backend.detect(image, prior, right).valid
    backend.reset()
    wrong = expected_sides_px(1.0, k.fx_px, k.fy_px, PAD_SIZE_M, (0.5, 2.0))  # 3.5x larger
    det = backend.detect(image, prior, wrong)
    assert not det.valid and "the height allows" in det.reason, det.reason
    assert det.centroid_px is None and det.homography is None


def page_pad(side_px: int = 600) -> np.ndarray:
    """A screenshot-like pad: a white page, a thin dark window frame, small text lines.

    Its outline against the ground is its one strong feature: at 40-140 px the text is a blur
    and the window frame nearly vanishes (the kind of pad a new user tries first).
    """
    img = np.full((side_px, side_px, 3), (250, 244, 228), np.uint8)
    m = side_px // 30
    cv2.rectangle(img, (m, 2 * m), (side_px - m, side_px - 2 * m), (255, 255, 255), -1)
    cv2.rectangle(img, (m, 2 * m), (side_px - m, side_px - 2 * m), (60, 60, 60), 1)
    for i, y in enumerate(range(4 * m, side_px - 3 * m, side_px // 40)):
        cv2.putText(img, f"mov rax, [rsp+{8 * i}]", (2 * m, y), cv2.FONT_HERSHEY_PLAIN,
                    side_px / 900, (150, 60, 20), 1, cv2.LINE_AA)
    return img


@pytest.mark.parametrize("name", ["direct", "global", "auto"])
def test_ecc_aligns_the_outline_of_a_pad_with_only_faint_texture(name):
    """The ground ring (``direct_context_frac``) puts the page's outline into ECC's template.

    Truth from the renderer. Measured with the ring: 0.33-0.44 px at 1.5-5 m for every backend;
    without it direct ended 14-47 px off (it fits the inner window) and global made up a quad
    20 px off at 3.5 m. The page's quarter turn is not asserted: its faint text does not
    resolve it at 59 px (global found it turned by one quarter there).
    """
    pad = page_pad()
    renderer = Renderer(pad, PAD_SIZE_M, ground_seed=7)
    for params, tol_px in ((BackendParams(), 0.6), (BackendParams(direct_context_frac=0.0), None)):
        backend = make_backend(name, pad, params)
        errors = []
        for height_m, yaw_rad in [(1.5, 0.3), (3.5, 2.2), (5.0, 4.4)]:
            image, truth = shot(renderer, height_m, yaw_rad,
                                (0.08 * height_m, -0.05 * height_m))
            backend.reset()
            det = backend.detect(image, truth_prior(truth) if name == "direct" else None)
            errors.append(corner_error(det.corners_px, truth, (0, 1, 2, 3))[0] if det.valid
                          else math.inf)
        if tol_px is not None:
            assert max(errors) <= tol_px, f"{name} with the ring: corners off by {errors} px"
        else:  # the ring is what makes the difference
            assert max(errors) > 10.0, f"{name} without the ring: corners off by {errors} px"


def test_the_page_pad_is_not_made_up_on_pad_free_frames():
    pad = page_pad()
    for name in ("direct", "global", "auto"):
        backend = make_backend(name, pad)
        for image in pad_free_frames(pad, 5):
            backend.reset()
            prior = Prior((320.0, 240.0), 80.0, 80.0, 0.1)
            det = backend.detect(image, prior if name == "direct" else None)
            assert not det.valid, f"{name} made up a page pad: {det}"


def test_auto_turns_a_track_acquired_a_quarter_turn_off():
    """A page acquired turned by a quarter (its outline cannot tell) is turned back as it grows.

    The track is acquired at 4.5 m from the renderer's pose turned by a quarter, followed
    there, then seen at 1.5 m (the prior moves it): the pad has grown more than
    ``turn_check_growth`` times, and ECC from the true quarter turn correlates clearly better
    (measured: 0.41 px off the renderer's corners, in order, correlation 0.99).
    """
    pad = page_pad()
    renderer = Renderer(pad, PAD_SIZE_M, ground_seed=7)
    far, far_truth = shot(renderer, 4.5, 0.3, (0.36, -0.225))
    near, near_truth = shot(renderer, 1.5, 0.3, (0.12, -0.075))
    for params, turned_back in ((BackendParams(), True),
                                (BackendParams(turn_check_growth=0.0), False)):
        auto = make_backend("auto", pad, params)
        w, h = auto.template_size_px
        template_corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5],
                                     [-0.5, h - 0.5]], np.float32)
        turned = cv2.getPerspectiveTransform(template_corners,
                                             np.roll(far_truth, 1, axis=0).astype(np.float32))
        auto.settle(detection_from_homography(turned, (w, h), far.shape[1], far.shape[0],
                                              params, "auto/global"))
        det = auto.detect(far)
        assert det.valid and corner_error(det.corners_px, far_truth, (0, 1, 2, 3))[1] == 3
        det = auto.detect(near, truth_prior(near_truth, 0.0, 1.0, 0.0))
        assert det.valid, det.reason
        err_px, turn = corner_error(det.corners_px, near_truth, (0, 1, 2, 3))
        assert err_px <= 0.6
        assert (turn == 0) == turned_back, f"turn {turn} with {params.turn_check_growth=}"


def blurred_noisy(image: np.ndarray, seed: int) -> np.ndarray:
    """The frame as a camera delivers it: 1 px of blur and 3 grey levels of noise."""
    out = cv2.GaussianBlur(image.astype(np.float32), (0, 0), 1.0)
    out += np.random.default_rng(seed).normal(0.0, 3.0, out.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def diagonals_crossing(corners: np.ndarray) -> np.ndarray:
    """Where the quad's diagonals cross: the image of a square's centre under any homography."""
    p = [np.append(c, 1.0) for c in corners]
    x = np.cross(np.cross(p[0], p[2]), np.cross(p[1], p[3]))
    return x[:2] / x[2]


def test_a_track_near_the_ground_keeps_to_the_pose_it_starts_from():
    """A track's ECC stops its pyramid at ``track_coarsest_pad_px`` (40 px).

    At 0.45-0.55 m the page reaches past the image's edge or nearly; from within 3 px of the
    renderer's pose, on a blurred, noisy frame, ECC ended within 2.5 px of it (measured
    1.1-2.5 px) at every pose; going down to 24 px, as acquisitions do, it left the pose for
    a wrong optimum 14 px off at one of them (measured; a screenshot pad's track was lost that
    way at 0.5 m).
    """
    pad = page_pad()
    renderer = Renderer(pad, PAD_SIZE_M, ground_seed=7)
    poses = [(0.5, 0.05, 0.1), (0.48, 0.1, 0.05), (0.52, -0.05, 0.12), (0.45, 0.12, -0.05),
             (0.55, 0.15, 0.15), (0.5, -0.1, -0.1)]  # (height, north, east) [m]
    for params, tol_px in ((BackendParams(), 3.0), (BackendParams(track_coarsest_pad_px=24.0),
                                                    None)):
        direct = make_backend("direct", pad, params)
        w, h = direct.template_size_px
        points = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
        errors = []
        for i, (height_m, north_m, east_m) in enumerate(poses):
            vehicle = np.array([north_m, east_m, -height_m])
            image = blurred_noisy(renderer.render(vehicle, 0.4, np.zeros(3), 0.3), i)
            truth = pad_corners_px(vehicle, 0.4, np.zeros(3), 0.3, PAD_SIZE_M,
                                   renderer.mounting, renderer.intrinsics)
            true_h, _ = cv2.findHomography(points, truth)
            for dx, dy in ((0.0, 0.0), (2.0, -1.5), (-3.0, 2.0)):
                start = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]]) @ true_h
                det = direct.refine(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), start, "direct",
                                    params.direct_min_correlation)
                errors.append(corner_error(det.corners_px, truth, (0,))[0] if det.valid
                              else math.inf)
        if tol_px is not None:
            assert max(errors) <= tol_px, errors
        else:
            assert max(errors) > 10.0, errors


def test_a_track_of_a_pad_overfilling_the_view_is_worked_finer():
    """A region the image's edge clips is downscaled less (``track_pad_px``).

    At 0.4 and 0.3 m the page overfills the view; from 3-6 px off the renderer's pose ECC's
    pad centre ended within 2.4 px of the truth (the image of the pad's centre: where the
    renderer's corners' diagonals cross). With the region downscaled so the whole pad spans
    120 px, it failed at 0.3 m from every start (measured).
    """
    pad = page_pad()
    renderer = Renderer(pad, PAD_SIZE_M, ground_seed=7)
    direct = make_backend("direct", pad)
    w, h = direct.template_size_px
    points = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    for i, (height_m, north_m, east_m) in enumerate([(0.4, 0.02, 0.03), (0.3, 0.0, 0.02)]):
        vehicle = np.array([north_m, east_m, -height_m])
        image = blurred_noisy(renderer.render(vehicle, 0.4, np.zeros(3), 0.3), i)
        truth = pad_corners_px(vehicle, 0.4, np.zeros(3), 0.3, PAD_SIZE_M, renderer.mounting,
                               renderer.intrinsics)
        true_h, _ = cv2.findHomography(points, truth)
        for dx, dy in ((3.0, -2.0), (-4.0, 3.0), (6.0, 5.0)):
            start = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]]) @ true_h
            det = direct.refine(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), start, "direct",
                                BackendParams().direct_min_correlation)
            assert det.valid, (height_m, det.reason)
            err = np.abs(det.centroid_px - diagonals_crossing(truth)).max()
            assert err <= 3.0, (height_m, (dx, dy), err)


def test_auto_acquires_the_blurred_paper_pad_at_8_m():
    """An acquisition's ringed ECC that fails is retried without the ring.

    ``padland eval vision``'s own frames of the paper pad at 8 m in the blur condition (the
    pad 25 px, blur sigma 2 px): the global search starts on the blurred white symbol, whose
    grey stands out from the blurred ground, so ECC got a ring that held it to a wrong pose, and
    none of the 6 was found (measured); with the retry all are, within 0.6 px of the renderer's
    centre.
    """
    from services.eval import scenes, vision

    pad = load_pad(PADS["paper"])
    renderer = Renderer(pad, vision.PAD_SIZE_M, vision.GRID_GROUND_SEED)
    frames = [s for s in scenes.grid_scenes(renderer, scenes.GridSpec(), 0)
              if s.height_m == 8.0 and s.effect.name == "blur"]
    assert len(frames) == 6
    auto = make_backend("auto", pad)
    for scene in frames:
        image, truth = scenes.render_scene(renderer, scene)
        auto.reset()
        det = auto.detect(image)
        assert det.valid, det.reason
        assert np.abs(det.centroid_px - truth.centroid_px).max() <= 1.0


def green_board(photo: np.ndarray) -> np.ndarray:
    """The photo's texture as a green board with the sim grass's brightness (grey ~110 +- 30).

    R and B down and G up by amounts that keep the grey (BT.601) of every pixel: in grey the
    board is as bright as the ground, in colour it is the only green there.
    """
    grey = cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY).astype(np.float32)
    grey = (grey - grey.mean()) / grey.std() * 30.0 + 110.0
    a = 40.0
    board = np.dstack([grey - a, grey + a * (0.299 + 0.114) / 0.587, grey - a])
    return np.clip(board, 0, 255).astype(np.uint8)


def test_colour_blobs_find_a_pad_of_the_grounds_brightness(pads):
    """A pad as bright as the ground but green, found from its colour blob alone; truth: the
    renderer's corners (measured 0.56, 0.65, 1.30 px; the grey search, which this pad's edges
    still serve, found the same). Pad-free frames give no blob that verifies, and a grey or a
    black and white template has no colour model (its search is grey only)."""
    board = green_board(pads["photo"])
    renderer = Renderer(board, PAD_SIZE_M, ground_seed=7)
    search = make_backend("global", board)
    assert search.colour is not None
    for height_m, yaw_rad in [(2.0, 0.3), (3.5, 2.2), (6.0, 4.4)]:
        image, truth = shot(renderer, height_m, yaw_rad, (0.08 * height_m, -0.05 * height_m))
        det = search.colour_search(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), image, None, None,
                                   "global")
        assert det is not None and det.valid, height_m
        assert corner_error(det.corners_px, truth, (0,))[0] <= 1.5, height_m
    far = np.array([500.0, 500.0, 0.0])
    for i in range(12):
        frame = renderer.render(np.array([3.0 * i, -2.0 * i, -(0.7 + 0.6 * i)]), 0.7 * i, far,
                                0.0).copy()
        assert search.colour_search(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), frame, None, None,
                                    "global") is None, i
    assert make_backend("global", cv2.cvtColor(board, cv2.COLOR_BGR2GRAY)).colour is None
    assert make_backend("global", pads["fiducial"]).colour is None


def test_a_pages_tiny_threshold_is_calibrated_on_blurred_noise_too():
    """A page fits blurred ground far better than sharp ground when tiny: on 40 blurred
    (sigma 2 px) pad-free renders at 4.5-6.5 m, the tiny threshold from sharp noise alone let
    ``auto`` make up 19 pads (measured); from the blurred noise too, 1 (a 25 px fit at 1.703
    against 1.685)."""
    pad = page_pad()
    backend = make_backend("auto", pad)
    sharp, blurred = made_up_scores(backend.global_search, cv2.cvtColor(
        square_template(pad), cv2.COLOR_BGR2GRAY))
    assert blurred > sharp + 0.05
    assert backend.direct.min_score_tiny == pytest.approx(blurred + CALIBRATION_MARGIN)
    assert backend.direct.min_score == pytest.approx(max(sharp + CALIBRATION_MARGIN,
                                                         BackendParams().global_min_score))
    renderer = Renderer(pad, PAD_SIZE_M, ground_seed=5)
    far = np.array([500.0, 500.0, 0.0])
    frames = [cv2.GaussianBlur(renderer.render(np.array([3.0 * i, -2.0 * i, -(4.5 + 0.05 * i)]),
                                               0.7 * i, far, 0.0), (0, 0), 2.0)
              for i in range(40)]

    def made_up() -> int:
        found = 0
        for frame in frames:
            backend.reset()
            found += backend.detect(frame).valid
        return found

    assert made_up() <= 1
    backend.direct.min_score_tiny = backend.direct.min_score  # the sharp floor alone
    assert made_up() >= 15


def light_figure_pad(side_px: int = 512) -> np.ndarray:
    """A folder-icon-like pad: a light-blue figure with a thin outline on white.

    Overexposed, the white and the light blue both clip, and the pad is a nearly plain
    white square (as the Adwaita folder icon is in ``padland eval vision``'s bright frames).
    """
    img = np.full((side_px, side_px, 3), 255, np.uint8)
    s = side_px / 16
    body = (np.array([[2, 4], [7, 4], [8, 5], [14, 5], [14, 13], [2, 13]]) * s).astype(np.int32)
    cv2.fillPoly(img, [body], (235, 200, 120))
    cv2.polylines(img, [body], True, (150, 110, 50), max(1, side_px // 128))
    cv2.circle(img, (int(8 * s), int(9.2 * s)), int(2 * s), (245, 225, 170), side_px // 64)
    return img


def test_clipped_highlights_are_searched_with_a_template_exposed_alike():
    """Overexposed (the eval's bright condition), a light pad is found in 10 of 10 frames at
    1-8 m; truth: the renderer's corners. Measured 0.87-3.14 px (the largest are the grey
    search's own: clipped, the pad looks about 1.5 px smaller a side). The grey search alone
    finds 4 of them; overexposed pad-free frames give no pad."""
    pad = light_figure_pad()
    renderer = Renderer(pad, PAD_SIZE_M, ground_seed=7)
    search = make_backend("global", pad)
    bright = Photometric("bright", gain=1.5, offset=20.0)
    rng = np.random.default_rng(0)
    frames = []
    for height_m, yaw_rad in [(1.0, 0.3), (2.0, 1.1), (3.5, 2.2), (5.0, 3.0), (8.0, 5.5),
                              (1.5, 4.0), (2.5, 5.0), (4.2, 0.9), (6.5, 1.7), (3.0, 2.9)]:
        image, truth = shot(renderer, height_m, yaw_rad, (0.08 * height_m, -0.05 * height_m))
        frames.append((cv2.cvtColor(apply_photometric(image, bright, rng), cv2.COLOR_BGR2GRAY),
                       truth, height_m))
    for gray, truth, height_m in frames:
        det = search.search(gray, None)
        assert det.valid, (height_m, det.reason)
        assert corner_error(det.corners_px, truth, (0, 1, 2, 3))[0] <= 3.5, height_m
    search.saturated_search = lambda *args: None  # the grey search alone
    assert sum(search.search(gray, None).valid for gray, _, _ in frames) <= 5
    del search.saturated_search
    far = np.array([500.0, 500.0, 0.0])
    for i in range(30):
        frame = renderer.render(np.array([3.0 * i, -2.0 * i, -(0.7 + 0.25 * i)]), 0.7 * i, far, 0.0)
        gray = cv2.cvtColor(apply_photometric(frame, bright, rng), cv2.COLOR_BGR2GRAY)
        assert search.saturated_search(gray, None, None, "global") is None, i


def test_the_exposure_map_recovers_the_cameras_response(pads):
    """At the renderer's true centre and size, the histogram specification maps the photo's
    greys to what a known response made of them, clip(gain x grey + offset): within 4.0-13.3
    grey levels on average (measured; 23-31 at worst, the rendered pad being blurrier than the
    template) over the template's 5-95 % greys, where leaving the template as it is would be
    off by 35 and 64 on average."""
    pad = pads["photo"]
    renderer = Renderer(pad, PAD_SIZE_M, ground_seed=7)
    search = make_backend("global", pad)
    lo, hi = np.percentile(search.template_gray, [5, 95]).astype(int)
    greys = np.arange(lo, hi + 1)
    for gain, offset in ((1.5, 20.0), (0.6, 10.0)):
        want = np.clip(gain * greys + offset, 0, 255)
        assert np.abs(greys - want).mean() > 25.0  # the map has something to do
        for height_m, yaw_rad in [(2.0, 0.3), (3.5, 2.2), (5.0, 4.0)]:
            image, truth = shot(renderer, height_m, yaw_rad)
            seen = np.clip(gain * image.astype(np.float32) + offset, 0, 255).astype(np.uint8)
            centroid, w, h, _ = observation_from_corners(truth)
            lut = search._exposure_lut(cv2.cvtColor(seen, cv2.COLOR_BGR2GRAY),
                                       (float(centroid[0]), float(centroid[1])), math.sqrt(w * h))
            assert np.abs(lut[greys].astype(float) - want).mean() <= 15.0, (gain, height_m)


def test_an_acquisition_is_square_enough_a_track_need_not_be(pads):
    """The pad warped into a frame as a 1:a rectangle, and ECC started on that homography
    (the truth): acquired, a 1.6:1 or 1.8:1 quad is refused for its aspect ratio; tracked, it
    is followed at its aspect (measured within 0.11 %; a pad may leave the view or turn its
    edge to a tilted camera). Over 12 in-process landings (`default`, `windy`, `far-start`,
    `moving`), the 4904 detections had at most 1.24:1 (far-start, the pad at the edge of the
    view); the IDLE icon's one made-up pad in 500 pad-free frames was 1.56:1. The calibration
    fits made-up pads of any shape: bounded there too, a QR code's tiny threshold fell from
    1.87 to 1.76 (its best made-up tiny pad was elongated) and it made up 3 pads in 500."""
    pad = pads["default"]
    search = make_backend("global", pad)
    assert search.direct.max_acquired_aspect == MAX_ACQUIRED_ASPECT  # calibration lifts it
    gray = cv2.cvtColor(square_template(pad), cv2.COLOR_BGR2GRAY)
    h, w = gray.shape
    rng = np.random.default_rng(1)
    for aspect in (1.0, 1.6, 1.8):
        frame = cv2.GaussianBlur(rng.integers(60, 160, (480, 640), dtype=np.uint8), (0, 0), 1.5)
        scale = np.diag([90.0 * math.sqrt(aspect) / w, 90.0 / math.sqrt(aspect) / h])
        turn = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
        truth = np.eye(3)
        truth[:2, :2] = turn @ scale
        truth[:2, 2] = np.array([320.0, 240.0]) - truth[:2, :2] @ [(w - 1) / 2, (h - 1) / 2]
        inside = cv2.warpPerspective(np.full_like(gray, 255), truth, (640, 480)) > 0
        frame[inside] = cv2.warpPerspective(gray, truth, (640, 480))[inside]
        acquired = search.direct.refine(frame, truth, "global", 0.8, acquiring=True)
        tracked = search.direct.refine(frame, truth, "direct", 0.8)
        assert tracked.valid, aspect
        assert tracked.width_px / tracked.height_px == pytest.approx(aspect, rel=0.005)
        if aspect == 1.0:
            assert acquired.valid
        else:
            assert not acquired.valid and acquired.reason.startswith("acquired quad"), aspect
