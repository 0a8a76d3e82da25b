"""The detector core on real OpenCV images: the default pad warped into a textured scene.

Truth is the observation of the warp's own homography (template corners and centre projected
through it); the detector must recover it from pixels alone.

What the default pad achieves (measured over 3 seeded backgrounds x 6 angles x 2 positions,
640x480): SIFT is always valid from 50 px pad side and always within the tolerances below from
55 px (40 px: 27/36 valid). ORB (template matched at scales 1, 0.3, 0.12) is always valid from
50 px but within tolerance only from ~60 px (35/36) and always from 70 px; at 40-45 px it gives
valid-but-wrong homographies. So SIFT is tested from 60 px, ORB from 80 px.
"""

import math

import cv2
import numpy as np
import pytest

from services.assets import DEFAULT_PAD_PATH, load_pad
from services.detector.detector import Detection, DetectorParams, PadDetector
from services.detector.features import FeatureMatcher
from services.detector.geometry import (
    observation_from_corners,
    project,
    template_points,
    wrap_angle_diff,
)
from services.sim.padgen import make_pad

IMAGE_W_PX, IMAGE_H_PX = 640, 480
CENTROID_TOL_PX = 2.0
SIZE_TOL_FRAC = 0.03
THETA_TOL_RAD = math.radians(1.0)
ANGLES_DEG = (0.0, 30.0, 44.0, 46.0, 80.0)


@pytest.fixture(scope="module")
def pad():
    return load_pad(DEFAULT_PAD_PATH)


@pytest.fixture(scope="module")
def background():
    """A seeded, textured 640x480 BGR ground: smooth blotches, fine noise and random lines."""
    rng = np.random.default_rng(1234)
    coarse = (rng.random((IMAGE_H_PX // 16, IMAGE_W_PX // 16)) * 255).astype(np.uint8)
    coarse = cv2.resize(coarse, (IMAGE_W_PX, IMAGE_H_PX), interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur((rng.random((IMAGE_H_PX, IMAGE_W_PX)) * 255).astype(np.uint8),
                            (0, 0), 1.5)
    img = cv2.cvtColor(cv2.addWeighted(coarse, 0.7, fine, 0.3, 0.0), cv2.COLOR_GRAY2BGR)
    for _ in range(40):
        x, y = (int(v) for v in rng.integers(0, (IMAGE_W_PX, IMAGE_H_PX)))
        dx, dy = (int(v) for v in rng.integers(-80, 80, 2))
        colour = tuple(int(v) for v in rng.integers(40, 200, 3))
        cv2.line(img, (x, y), (x + dx, y + dy), colour, int(rng.integers(1, 4)))
    return img


def pad_homography(template_px, side_px, angle_deg, centre_px=(320.0, 240.0), tilt=0.0):
    """Template -> image: centre, scale to side_px, perspective tilt, rotate, place."""
    s, a = side_px / template_px, math.radians(angle_deg)
    to_centre = np.array([[1, 0, -template_px / 2], [0, 1, -template_px / 2], [0, 0, 1.0]])
    scale = np.diag([s, s, 1.0])
    # w = 1 + tilt * x / (side / 2): the pad's right edge is (1 + tilt) times farther away.
    perspective = np.array([[1, 0, 0], [0, 1, 0], [2 * tilt / side_px, 0, 1.0]])
    rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    place = np.array([[1, 0, centre_px[0]], [0, 1, centre_px[1]], [0, 0, 1.0]])
    return place @ rot @ perspective @ scale @ to_centre


def render(pad, H, background):
    return cv2.warpPerspective(pad, H, (IMAGE_W_PX, IMAGE_H_PX), dst=background.copy(),
                               flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)


def truth(H, template_px):
    pts = project(H, template_points(template_px, template_px))
    return observation_from_corners(pts[:4], pts[4])


def assert_matches_truth(d: Detection, H, template_px):
    assert d.valid, d.reason
    centroid, w, h, theta = truth(H, template_px)
    err_px = float(np.hypot(*(d.centroid_px - centroid)))
    assert err_px <= CENTROID_TOL_PX, f"centroid off by {err_px:.2f} px"
    assert abs(d.width_px / w - 1.0) <= SIZE_TOL_FRAC, (d.width_px, w)
    assert abs(d.height_px / h - 1.0) <= SIZE_TOL_FRAC, (d.height_px, h)
    assert abs(wrap_angle_diff(d.theta_rad, theta)) <= THETA_TOL_RAD, (d.theta_rad, theta)
    assert -math.pi / 4 <= d.theta_rad < math.pi / 4
    assert d.corners_px.shape == (4, 2) and d.homography.shape == (3, 3)
    assert d.inliers >= 8 and d.matches >= d.inliers
    np.testing.assert_allclose(d.z(), [*d.centroid_px, d.width_px, d.height_px, d.theta_rad])


@pytest.fixture(scope="module")
def sift(pad):
    return PadDetector(pad, DetectorParams(method="sift"))


@pytest.fixture(scope="module")
def orb(pad):
    return PadDetector(pad, DetectorParams(method="orb"))


@pytest.mark.parametrize("side_px", [60, 120, 250, 500])
def test_sift_recovers_the_warp(sift, pad, background, side_px):
    for angle_deg in ANGLES_DEG:
        H = pad_homography(pad.shape[1], side_px, angle_deg)
        assert_matches_truth(sift.detect(render(pad, H, background)), H, pad.shape[1])


@pytest.mark.parametrize("side_px", [80, 150, 300, 500])
def test_orb_recovers_the_warp(orb, pad, background, side_px):
    for angle_deg in ANGLES_DEG:
        H = pad_homography(pad.shape[1], side_px, angle_deg)
        assert_matches_truth(orb.detect(render(pad, H, background)), H, pad.shape[1])


@pytest.mark.parametrize("method", ["sift", "orb"])
@pytest.mark.parametrize("side_px", [100, 300])
def test_mild_perspective_tilt(sift, orb, pad, background, method, side_px):
    det = sift if method == "sift" else orb
    H = pad_homography(pad.shape[1], side_px, 30.0, centre_px=(300.0, 250.0), tilt=0.15)
    _, w, h, _ = truth(H, pad.shape[1])
    assert abs(w / h - 1.0) > 0.01  # the tilt makes the pad non-square in the image
    assert_matches_truth(det.detect(render(pad, H, background)), H, pad.shape[1])


def test_plain_ransac_agrees(pad, background):
    det = PadDetector(pad, DetectorParams(robust_method="ransac"))
    H = pad_homography(pad.shape[1], 200, 44.0)
    assert_matches_truth(det.detect(render(pad, H, background)), H, pad.shape[1])


@pytest.mark.parametrize(("norm", "matcher"), [("l1", "bf"), ("l2", "flann")])
def test_l1_norm_and_flann_agree(pad, background, norm, matcher):
    # l1: the paper's Manhattan distance (V-A); flann: approximate KD-tree matching
    det = PadDetector(pad, DetectorParams(norm=norm, matcher=matcher))
    H = pad_homography(pad.shape[1], 200, 30.0)
    assert_matches_truth(det.detect(render(pad, H, background)), H, pad.shape[1])


def test_l1_with_flann_is_refused(pad):
    with pytest.raises(ValueError, match="FLANN's KD-tree matches SIFT with L2 only"):
        PadDetector(pad, DetectorParams(norm="l1", matcher="flann"))


def test_46_degrees_reads_as_minus_44(sift, pad, background):
    d = sift.detect(render(pad, pad_homography(pad.shape[1], 200, 46.0), background))
    assert d.valid, d.reason
    assert d.theta_rad == pytest.approx(math.radians(-44.0), abs=THETA_TOL_RAD)


@pytest.mark.parametrize("method", ["sift", "orb"])
def test_no_pad_is_invalid_with_a_reason(sift, orb, background, method):
    d = (sift if method == "sift" else orb).detect(background)
    assert not d.valid
    assert d.reason
    assert d.homography is None and d.centroid_px is None and d.theta_rad is None
    with pytest.raises(ValueError, match="invalid"):
        d.z()


def test_blank_image_reports_match_count(sift):
    d = sift.detect(np.full((IMAGE_H_PX, IMAGE_W_PX), 90, dtype=np.uint8))
    assert not d.valid and d.reason == "only 0 matches (need 8)" and d.matches == 0


def test_gray_and_bgr_inputs_agree(sift, pad, background):
    img = render(pad, pad_homography(pad.shape[1], 200, 30.0), background)
    before = img.copy()
    a = sift.detect(img)
    b = sift.detect(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    np.testing.assert_array_equal(img, before)  # input not modified
    assert a.valid and b.valid
    np.testing.assert_allclose(a.centroid_px, b.centroid_px, atol=1e-6)


def test_template_size_and_bad_inputs(pad):
    det = PadDetector(pad)
    assert det.template_size_px == (pad.shape[1], pad.shape[0])
    with pytest.raises(ValueError, match="akaze"):
        PadDetector(pad, DetectorParams(method="akaze"))
    with pytest.raises(ValueError, match="lmeds"):
        PadDetector(pad, DetectorParams(robust_method="lmeds"))
    with pytest.raises(ValueError, match="uint8"):
        det.detect(np.zeros((48, 64), dtype=np.float32))
    with pytest.raises(ValueError, match="ratio"):
        FeatureMatcher(cv2.cvtColor(pad, cv2.COLOR_BGR2GRAY), ratio=1.5)


def test_stricter_inlier_count_is_reported(pad, background):
    det = PadDetector(pad, DetectorParams(min_inliers=100_000))
    d = det.detect(render(pad, pad_homography(pad.shape[1], 150, 0.0), background))
    assert not d.valid
    assert d.reason == f"{d.inliers} inliers of {d.matches} (need 100000)"
    assert d.inliers > 8


def test_features_match_returns_correspondences(pad):
    gray = cv2.cvtColor(pad, cv2.COLOR_BGR2GRAY)
    for method in ("sift", "orb"):
        m = FeatureMatcher(gray, method=method)
        tpl, scene = m.match(gray)  # the template against itself: identity correspondences
        assert tpl.shape == scene.shape and tpl.shape[0] > 50 and tpl.shape[1] == 2
        # most pairs map a point to itself (the smaller template copies' ones less exactly)
        assert np.mean(np.hypot(*(tpl - scene).T) < 3.0) > 0.7


def test_pad_image_is_deterministic_and_matches_the_committed_asset(pad):
    a = make_pad()
    np.testing.assert_array_equal(a, make_pad())
    assert a.shape == (512, 512, 3) and a.dtype == np.uint8
    # the committed PNG is make_pad() (lossless); allow tiny anti-aliasing drift across OpenCVs
    assert np.mean(np.abs(a.astype(int) - pad.astype(int))) < 1.0
    assert not np.array_equal(make_pad(seed=1), a)
    # not symmetric under any quarter turn or mirror (the homography's orientation is unique)
    for variant in (np.rot90(a, 1), np.rot90(a, 2), np.rot90(a, 3), a[:, ::-1], a[::-1]):
        assert np.mean(np.abs(variant.astype(int) - a.astype(int))) > 20.0
    # a thick dark border
    assert a[:30].max(axis=2).max() < 60 or np.median(a[:30]) < 40


def test_load_pad_errors_name_the_path(tmp_path):
    missing = tmp_path / "nope.png"
    with pytest.raises(FileNotFoundError, match="nope.png"):
        load_pad(missing)
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"not an image")
    with pytest.raises(ValueError, match="garbage.png"):
        load_pad(garbage)
