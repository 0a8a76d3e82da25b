"""Observation geometry (eq. 2, Z = [x_c, y_c, O_w, O_h, theta]) against hand-checked values."""

import math

import numpy as np
import pytest

from schemas.angles import fold_angle
from services.detector.geometry import (
    PlausibilityLimits,
    observation_from_corners,
    plausibility,
    project,
    template_points,
    wrap_angle_diff,
)

DEG = math.pi / 180.0


def rotation_scale(angle_deg, scale, tx=0.0, ty=0.0):
    c, s = math.cos(angle_deg * DEG), math.sin(angle_deg * DEG)
    return np.array([[scale * c, -scale * s, tx], [scale * s, scale * c, ty], [0.0, 0.0, 1.0]])


def observe(H, w, h):
    pts = project(H, template_points(w, h))
    return observation_from_corners(pts[:4], pts[4])


def test_template_points_order_pixel_centre_convention():
    # Texel (0, 0) covers [-0.5, 0.5]^2: the outer corners are half a texel outside the
    # first and last texel centres, the centre is the mean of the extreme texel centres.
    np.testing.assert_array_equal(
        template_points(200, 100),
        [[-0.5, -0.5], [199.5, -0.5], [199.5, 99.5], [-0.5, 99.5], [99.5, 49.5]],
    )


def test_identity_homography():
    pts = project(np.eye(3), template_points(512, 512))
    np.testing.assert_allclose(pts, template_points(512, 512))
    centroid, w, h, theta = observation_from_corners(pts[:4], pts[4])
    np.testing.assert_allclose(centroid, [255.5, 255.5])
    assert (w, h) == (512.0, 512.0)
    assert theta == pytest.approx(0.0, abs=1e-12)


def test_pure_translation():
    H = np.array([[1.0, 0.0, 10.0], [0.0, 1.0, -5.0], [0.0, 0.0, 1.0]])
    centroid, w, h, theta = observe(H, 512, 512)
    np.testing.assert_allclose(centroid, [265.5, 250.5])
    assert w == pytest.approx(512.0) and h == pytest.approx(512.0)
    assert theta == pytest.approx(0.0, abs=1e-12)


def test_rotation_30_and_scale_half_on_a_200x100_template():
    # By hand: x' = 0.5 (cos30 x - sin30 y) + 300, y' = 0.5 (sin30 x + cos30 y) + 200.
    # Centre (99.5, 49.5): x' = 0.5 (86.16953 - 24.75) + 300 = 330.709765,
    #                      y' = 0.5 (49.75 + 42.86826) + 200 = 246.30913.
    # Edges scale by 0.5: O_w = 100, O_h = 50; the template x-axis turns by +30 deg.
    centroid, w, h, theta = observe(rotation_scale(30.0, 0.5, 300.0, 200.0), 200, 100)
    np.testing.assert_allclose(centroid, [330.709765, 246.30913], atol=1e-5)
    assert w == pytest.approx(100.0) and h == pytest.approx(50.0)
    assert theta == pytest.approx(30.0 * DEG)


def test_centroid_from_diagonals_equals_projected_centre_under_perspective():
    H = np.array([[0.9, 0.1, 40.0], [-0.05, 1.1, 30.0], [4e-4, -3e-4, 1.0]])
    pts = project(H, template_points(512, 512))
    from_diagonals, *_ = observation_from_corners(pts[:4])
    np.testing.assert_allclose(from_diagonals, pts[4], atol=1e-9)
    # and a plain corner mean would be wrong under perspective
    assert np.linalg.norm(pts[:4].mean(axis=0) - pts[4]) > 1.0


def test_project_matches_homogeneous_division():
    H = np.array([[1.2, 0.3, 5.0], [0.1, 0.8, -7.0], [1e-3, 2e-3, 1.0]])
    pts = np.array([[10.0, 20.0], [300.0, 7.0]])
    for p, q in zip(pts, project(H, pts), strict=True):
        v = H @ np.array([p[0], p[1], 1.0])
        np.testing.assert_allclose(q, v[:2] / v[2])


def test_fold_angle_range_and_values():
    assert fold_angle(math.pi / 4) == pytest.approx(-math.pi / 4)
    assert fold_angle(-math.pi / 4) == pytest.approx(-math.pi / 4)
    assert fold_angle(46 * DEG) == pytest.approx(-44 * DEG)
    assert fold_angle(100 * DEG) == pytest.approx(10 * DEG)
    a = np.linspace(-10, 10, 2001)
    f = fold_angle(a)
    assert np.all(f >= -math.pi / 4) and np.all(f < math.pi / 4)
    k = (a - f) / (math.pi / 2)  # whole quarter turns removed
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    assert wrap_angle_diff(44 * DEG, -44 * DEG) == pytest.approx(-2 * DEG)
    assert wrap_angle_diff(-44 * DEG, 44 * DEG) == pytest.approx(2 * DEG)


def test_44_and_46_degrees_are_the_same_square_pose():
    _, _, _, t44 = observe(rotation_scale(44.0, 0.5, 320, 240), 512, 512)
    _, _, _, t46 = observe(rotation_scale(46.0, 0.5, 320, 240), 512, 512)
    assert t44 == pytest.approx(44 * DEG)
    assert t46 == pytest.approx(-44 * DEG)


def test_theta_sweep_0_to_90_has_one_wrap_and_no_flips():
    thetas = np.array([
        observe(rotation_scale(float(a), 0.4, 320, 240), 512, 512)[3] for a in range(91)
    ])
    steps_deg = np.diff(thetas) / DEG
    wraps = np.flatnonzero(np.abs(steps_deg - 1.0) > 1e-6)
    assert len(wraps) == 1, steps_deg
    assert wraps[0] in (44, 45)  # between 44->45 or 45->46 deg (45 sits on the boundary)
    assert steps_deg[wraps[0]] == pytest.approx(-89.0, abs=1e-6)
    # modulo the symmetry every step is +1 deg
    np.testing.assert_allclose(np.asarray(wrap_angle_diff(thetas[1:], thetas[:-1])) / DEG, 1.0)
    assert np.all(thetas >= -math.pi / 4) and np.all(thetas < math.pi / 4)


def test_theta_uses_all_four_edges_under_perspective():
    # A trapezoid symmetric about the vertical axis: top and bottom edges horizontal, the side
    # edges lean by +-a; the 4-phi average of all four edges is exactly 0.
    corners = np.array([[100.0, 100.0], [300.0, 100.0], [340.0, 300.0], [60.0, 300.0]])
    _, w, h, theta = observation_from_corners(corners)
    assert theta == pytest.approx(0.0, abs=1e-12)
    assert w == pytest.approx(240.0)
    assert h == pytest.approx(math.hypot(40.0, 200.0))


SQUARE = np.array([[100.0, 100.0], [200.0, 100.0], [200.0, 200.0], [100.0, 200.0]])


@pytest.mark.parametrize(
    ("corners", "expected"),
    [
        (SQUARE, ""),
        (SQUARE[[0, 1, 3, 2]], "self-crossing quad"),  # bowtie
        (np.array([[100.0, 100.0], [200.0, 100.0], [130.0, 130.0], [100.0, 200.0]]),
         "non-convex quad"),
        (SQUARE[[1, 0, 3, 2]], "mirrored quad"),
        (SQUARE[::-1], "mirrored quad"),
        (np.array([[100.0, 100.0], [105.0, 100.0], [105.0, 105.0], [100.0, 105.0]]),
         "tiny area"),
        (np.array([[100.0, 100.0], [600.0, 100.0], [600.0, 200.0], [100.0, 200.0]]),
         "aspect ratio 5.0"),
        (np.array([[100.0, np.nan], [200.0, 100.0], [200.0, 200.0], [100.0, 200.0]]),
         "non-finite corners"),
        (SQUARE * 40.0, "huge area"),
    ],
    ids=["square", "bowtie", "concave", "mirrored", "reversed", "tiny", "aspect5", "nan", "huge"],
)
def test_plausibility(corners, expected):
    reason = plausibility(corners, 640, 480)
    if expected:
        assert reason.startswith(expected), reason
    else:
        assert reason == ""


def test_plausibility_allows_a_pad_overflowing_the_frame_and_limits_are_configurable():
    big = SQUARE * 8.0  # 800x800 px quad on a 640x480 image: low altitude, legitimate
    assert plausibility(big, 640, 480) == ""
    assert plausibility(big, 640, 480, PlausibilityLimits(max_area_frac=1.0)).startswith("huge")
    wide = np.array([[0.0, 0.0], [250.0, 0.0], [250.0, 100.0], [0.0, 100.0]])  # 2.5:1
    assert plausibility(wide, 640, 480) == ""
    assert "aspect" in plausibility(wide, 640, 480, PlausibilityLimits(max_aspect=2.0))
    small = SQUARE * 0.15 + 50  # 15x15 px = 0.00073 of the image
    assert plausibility(small, 640, 480) == ""
    assert "tiny" in plausibility(small, 640, 480, PlausibilityLimits(min_area_frac=0.001))


def test_theta_is_the_4phi_mean_of_unequal_edges():
    # Top edge at 0 deg, bottom edge at 10 deg, both sides vertical (90 deg):
    # 4 phi = 0, 40, 360, 360 deg -> theta = atan2(sin 40, 3 + cos 40) / 4 = 2.4215 deg.
    t = math.tan(10 * DEG)
    corners = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0 + 100.0 * t], [0.0, 100.0]])
    _, _, _, theta = observation_from_corners(corners)
    expected = math.atan2(math.sin(40 * DEG), 3 + math.cos(40 * DEG)) / 4
    assert expected / DEG == pytest.approx(2.4215, abs=1e-4)
    assert theta == pytest.approx(expected, abs=1e-12)


def test_a_45_degree_sheared_rhombus_is_rejected():
    # x' = x + y on the unit square: interior angles 45 and 135 deg, aspect 1.41 (passes the
    # aspect bound), convex and turning like the template: only the angle bound catches it.
    sheared = np.array([[100.0, 100.0], [200.0, 100.0], [300.0, 200.0], [200.0, 200.0]])
    reason = plausibility(sheared, 640, 480)
    assert reason.startswith("sheared quad (interior angle 45 deg"), reason
    assert plausibility(sheared, 640, 480, PlausibilityLimits(min_interior_angle_deg=40.0)) == ""
    # a square seen 30 deg off-axis and turned 45 deg (a rhombus of 2 atan(cos 30) = 81 deg)
    # is a real view and passes
    k = math.cos(30 * DEG)
    rhombus = np.array([[0.0, -1.0], [1.0 / k, 0.0], [0.0, 1.0], [-1.0 / k, 0.0]]) * 80 + 300
    rhombus = rhombus[[3, 0, 1, 2]]
    assert plausibility(rhombus, 640, 480) == ""
