"""Sim camera model: projection by hand, rendered pad where the truth says, theta convention."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from schemas.angles import fold_angle
from services.sim.camera_model import (
    Mounting,
    Renderer,
    corners_theta_rad,
    make_ground_tile,
    make_intrinsics,
    pad_corners_px,
    project,
)

K = make_intrinsics()  # 640x480, hfov 2.0 rad
RED = (0, 0, 255)


def _solid_pad(side_px: int = 256) -> np.ndarray:
    return np.full((side_px, side_px, 3), RED, np.uint8)


def _red_mask(img: np.ndarray) -> np.ndarray:
    """Pixels at least half covered by the red pad (the pad edge is anti-aliased)."""
    return (img[..., 2].astype(int) - img[..., 1] > 130).astype(np.uint8)


def _coverage_mask(corners_px: np.ndarray, shape: tuple[int, int], ss: int = 8) -> np.ndarray:
    """Pixels whose area the polygon covers at least half (fillConvexPoly on an ss x canvas).

    OpenCV pixel i spans [i - 0.5, i + 0.5]; canvas sub-pixel j spans [j, j + 1) / ss - 0.5.
    """
    canvas = np.zeros((shape[0] * ss, shape[1] * ss), np.uint8)
    pts = np.round(((corners_px + 0.5) * ss - 0.5) * 16).astype(np.int32)  # 4 fractional bits
    cv2.fillConvexPoly(canvas, pts, 255, lineType=cv2.LINE_8, shift=4)
    cover = cv2.resize(canvas, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    return (cover >= 128).astype(np.uint8)


def test_point_straight_below_is_the_image_centre() -> None:
    uv = project(np.array([[3.0, -2.0, 0.0]]), np.array([3.0, -2.0, -5.0]), 1.234)
    assert uv[0] == pytest.approx([K.cx_px, K.cy_px])


def test_one_metre_forward_from_two_metres_is_half_fx_up() -> None:
    uv = project(np.array([[1.0, 0.0, 0.0]]), np.array([0.0, 0.0, -2.0]), 0.0)
    assert uv[0] == pytest.approx([K.cx_px, K.cy_px - K.fx_px / 2])
    # Facing east, a point 1 m east is forward; a point 1 m south is to the right.
    uv = project(np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), np.zeros(3) + [0, 0, -2],
                 math.pi / 2)
    assert uv[0] == pytest.approx([K.cx_px, K.cy_px - K.fx_px / 2])
    assert uv[1] == pytest.approx([K.cx_px + K.fx_px / 2, K.cy_px])


def test_other_mounting_follows_the_axis_fields() -> None:
    mounting = Mounting(image_x_axis="forward", image_y_axis="right")
    uv = project(np.array([[1.0, 0.5, 0.0]]), np.array([0.0, 0.0, -2.0]), 0.0, mounting, K)
    assert uv[0] == pytest.approx([K.cx_px + K.fx_px / 2, K.cy_px + K.fy_px / 4])
    with pytest.raises(ValueError, match="perpendicular"):
        Mounting("right", "left")
    with pytest.raises(ValueError, match="up"):
        Mounting("up", "back")


@pytest.mark.parametrize("pose", [
    ((0.0, 0.0, -2.0), 0.0, (0.0, 0.0, 0.0), 0.0),
    ((0.4, -0.3, -3.0), 0.7, (0.0, 0.0, 0.0), 2.1),
    ((1.0, 1.0, -6.0), -2.5, (0.5, 1.4, 0.0), 4.0),
    ((0.0, 0.0, -1.2), 3.0, (0.2, 0.1, 0.0), 0.3),
])
def test_rendered_pad_covers_the_projected_corners(pose) -> None:
    vehicle, yaw, pad, pad_yaw = (np.array(pose[0]), pose[1], np.array(pose[2]), pose[3])
    renderer = Renderer(_solid_pad(), 1.0, ground_seed=3)
    img = renderer.render(vehicle, yaw, pad, pad_yaw)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    corners = pad_corners_px(vehicle, yaw, pad, pad_yaw, 1.0)
    assert corners is not None
    expected = _coverage_mask(corners, (480, 640))
    got = _red_mask(img)
    iou = (got & expected).sum() / max((got | expected).sum(), 1)
    assert expected.sum() > 500
    assert iou > 0.97


def test_render_reuses_its_buffer_and_ground_is_low_contrast() -> None:
    renderer = Renderer(_solid_pad(), 1.0, ground_seed=5)
    a = renderer.render(np.array([20.0, 20.0, -3.0]), 0.0, np.zeros(3), 0.0)  # pad out of view
    b = renderer.render(np.array([20.0, 20.0, -3.0]), 0.5, np.zeros(3), 0.0)
    assert a is b
    assert _red_mask(b).sum() == 0
    assert 3.0 < float(b.std()) < 60.0


def test_texture_is_rotated_not_mirrored() -> None:
    # A pad that is red in its top-left texture quadrant only: with the vehicle facing north and
    # the pad's x axis pointing north, texture x (columns) runs image-up, texture y (rows) runs
    # image-right (bearing +90 deg = east = right), so the TL quadrant is at the image bottom-left.
    pad = np.zeros((200, 200, 3), np.uint8)
    pad[:100, :100] = RED
    renderer = Renderer(pad, 1.0, ground_seed=1)
    img = renderer.render(np.array([0.0, 0.0, -2.0]), 0.0, np.zeros(3), 0.0)
    ys, xs = np.nonzero(_red_mask(img))
    assert xs.mean() < K.cx_px and ys.mean() > K.cy_px


def test_ground_truth_theta_is_folded_relative_yaw() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        yaw, pad_yaw = rng.uniform(-math.pi, math.pi, size=2)
        vehicle = np.array([*rng.uniform(-0.5, 0.5, size=2), -rng.uniform(1.0, 10.0)])
        corners = pad_corners_px(vehicle, yaw, np.zeros(3), pad_yaw, 1.0)
        assert corners is not None
        want = fold_angle(pad_yaw - yaw)
        diff = fold_angle(corners_theta_rad(corners) - want)
        assert abs(diff) < 1e-9


def test_on_the_ground_still_renders_and_below_the_plane_has_no_corners() -> None:
    renderer = Renderer(_solid_pad(), 1.0, ground_seed=2)
    img = renderer.render(np.array([0.0, 0.0, 0.0]), 0.0, np.zeros(3), 0.0)
    assert _red_mask(img).mean() > 0.99  # 5 cm above a 1 m pad: it fills the view
    assert pad_corners_px(np.zeros(3), 0.0, np.zeros(3), 0.0, 1.0) is not None
    assert pad_corners_px(np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(3), 0.0, 1.0) is None


def test_ground_texture_is_seeded() -> None:
    a, b, c = make_ground_tile(4, 128), make_ground_tile(4, 128), make_ground_tile(5, 128)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_ground_keeps_its_scale_across_texture_levels() -> None:
    # From twice the height, the centre half of the view is the whole view from the lower height.
    renderer = Renderer(_solid_pad(), 1.0, ground_seed=9)
    far_pad = np.array([50.0, 50.0, 0.0])
    low = renderer.render(np.array([5.0, 5.0, -4.0]), 0.3, far_pad, 0.0).mean(axis=2)
    high = renderer.render(np.array([5.0, 5.0, -8.0]), 0.3, far_pad, 0.0).mean(axis=2)
    crop = cv2.resize(high[120:360, 160:480], (640, 480))
    blur = [cv2.GaussianBlur(x.astype(np.float32), (0, 0), 4).ravel() for x in (low, crop)]
    assert np.corrcoef(*blur)[0, 1] > 0.95
